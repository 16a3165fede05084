"""The report of an ATR run: its schema, :func:`validate_report` and :func:`write_all`.

The report of an ATR run: its schema, :func:`validate_report`, and :func:`write_all`, which
turns a report into its files (Hammond et al., Sec. V, Table III, Figs. 8-9).

The loop writes the report dict and never imports this module. A report has this schema
(``n`` DOFs in the order of ``dof_names``, angles in radians)::

    {"config": {...},                           # config["hand"]: None = the paper hand
     "dof_names": [n str],                      # optional: default hand.DOF_NAMES (n = 24)
     "hand": {"name", "mjcf", "dof_names", "groups", "max_sag_m",    # optional
              "self_collision"},                # MJCF hands: self_collision.Matrix.to_dict
     "iterations": [{"index": int,              # 0 = "Original", then 1, 2, ...
                     "levels": [n ints 1..4],   # Table III levels of design i
                     "lower": [n], "upper": [n], "init": [n],
                     "aggregate_range_rad": float, "active_dofs": int,
                     "mean_energy": float, "quality_fraction": float,
                     "planning_seconds": float,
                     "median_steps_to_threshold": float | None,
                     "n_planned": int, "n_force_closure": int,
                     "demoted": [DOF indices]}, # demotions that turned design i-1 into i
                    ...],
     "minimum_complexity_iteration": int, "stopped_because": str,
     "device": str, "jax_version": str, "seconds_total": float}

Row ``i`` describes design ``i`` and its evaluation; ``demoted`` is empty for the Original.
``dof_names`` and ``hand`` (:meth:`atr_jax.model.hand_model.HandModel.describe`: the hand's name, its
MJCF file or ``None`` for the paper hand, DOF names, finger groups and sag) are written for
every hand (any MJCF hand); a report without them is the paper hand's (24 DOFs,
:data:`hand.DOF_NAMES`). ``config["hand"]`` is the run's ``[hand]`` table
(:func:`atr_jax.atr.config.parse_hand` reads it back; :func:`hand_of` builds the hand).
Optional (written by :func:`atr_jax.runs.driver.run`, shown in ``report.md`` where present): a row's
``"seconds"`` (the whole iteration), ``"device"`` (where it ran),
``"draws_per_iteration": {"mean": float, "max": float}`` (annealing neighbours drawn per
iteration, mean and largest over the chains: with one try per loop turn the largest is the
planning loop's turns per iteration) and
``"objects": {name: {"timings": {"plan", "grasp", "rank"}, ...}}``; the paper's planning
time, ``"mean_steps_to_threshold"`` (legal iterations until a chain's best energy first fell
below the threshold, the budget where it never did, mean over all chains),
``"planning_seconds_to_threshold"`` (that count per object times the object's measured seconds
per iteration of the budget, summed over the objects) and ``"reached_threshold_fraction"``;
``"budget": {"legal_iterations", "mean_legal_iterations", "mean_iterations", "mean_draws",
"n_capped"}`` (GraspIt's budget per chain: legal iterations, iterations run including failed
ones, neighbours drawn, chains ended by the draw cap); ``"n_no_legal_state"`` (chains, of
``n_planned``, that never found a legal state: no planned grasp; per object too); the report's ``"setup_seconds"``
(scenes, grids, compilation) and ``"provenance"`` (:func:`atr_jax.util.provenance.provenance` of
the call that wrote it; ``"provenance_calls"``: of every call of a resumed run); with
``hold.check`` a row's ``"hold"``
(:func:`atr_jax.grasp.hold.check_design`): ``{"hold_fraction": float | None, "n_kept", "n_hold",
"objects": {name: {"n_kept", "n_hold", "hold_fraction", "n_checked", "holds": [bool per kept
grasp]}}, "epsilon_vs_hold":
{"fc_holds", "fc_fails", "no_fc_holds", "no_fc_fails"}, "seconds"}`` (shown in report.md and
as a third line in Fig. 9).

Outputs of :func:`write_all` (each written atomically: temp file in the same folder, then
``os.replace``): ``report.json``; Table III as ``table3.csv``, ``table3.md`` and
``table3_heatmap.png`` (:mod:`atr_jax.reports.table3`, demoted cells marked); ``fig8_planning.png`` and
``fig9_energy_quality.png`` (:mod:`atr_jax.reports.figures`); ``report.md`` (:mod:`atr_jax.reports.report_md`);
for an MJCF hand ``self_collision.csv`` (its self-collision matrix, :mod:`atr_jax.model.self_collision`);
and ``hand_iter{NN}.xml`` (:mod:`atr_jax.reports.mjcf`: the paper hand's MJCF, or the user's MJCF
with the design's ranges). ``atr-jax analyse DIR`` rebuilds them from a run.
"""

from __future__ import annotations

import json
import math
import numbers
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from atr_jax.atr import config
from atr_jax.model import hand, hand_model
from atr_jax.reports import figures, mjcf, report_md, table3
from atr_jax.util.fileio import atomic_write, json_default

N_DOF = hand.N_DOF  # the paper hand's; a report's own count is len(table3.dof_names(report))
LIMIT_TOL = 1e-6  # radians; as HandDesign.validate (float32 limits that round past each other)

_TOP_KEYS = (
    "config",
    "iterations",
    "minimum_complexity_iteration",
    "stopped_because",
    "device",
    "jax_version",
    "seconds_total",
)
_ITER_KEYS = (
    "index",
    "levels",
    "lower",
    "upper",
    "init",
    "aggregate_range_rad",
    "active_dofs",
    "mean_energy",
    "quality_fraction",
    "planning_seconds",
    "median_steps_to_threshold",
    "n_planned",
    "n_force_closure",
    "demoted",
)


_BUDGET_KEYS = (
    "legal_iterations",
    "mean_legal_iterations",
    "mean_iterations",
    "mean_draws",
    "n_capped",
)


def _is_int(x) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool | np.bool_)


def _is_real(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool | np.bool_)


def _as_list(value, where: str, n: int | None = None) -> list:
    if isinstance(value, np.ndarray):
        if value.ndim != 1:
            raise ValueError(f"{where}: expected a flat list, got an array of shape {value.shape}")
        value = value.tolist()
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise ValueError(f"{where}: expected a list, got {type(value).__name__}")
    if n is not None and len(value) != n:
        raise ValueError(f"{where}: expected {n} entries, got {len(value)}")
    return list(value)


def _check_int(x, where: str, lo: int | None = None, hi: int | None = None) -> int:
    if not _is_int(x) or (lo is not None and x < lo) or (hi is not None and x > hi):
        span = f" in {lo}..{hi}" if hi is not None else (f" >= {lo}" if lo is not None else "")
        raise ValueError(f"{where}: expected an int{span}, got {x!r}")
    return int(x)


def _check_real(x, where: str, lo=None, hi=None, finite: bool = True) -> float:
    if not _is_real(x):
        raise ValueError(f"{where}: expected a number, got {x!r}")
    v = float(x)
    if finite and not math.isfinite(v):
        raise ValueError(f"{where}: expected a finite number, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        if lo is not None and hi is not None:
            span = f"in [{lo}, {hi}]"
        else:
            span = f">= {lo}" if lo is not None else f"<= {hi}"
        raise ValueError(f"{where}: expected a number {span}, got {v!r}")
    return v


def _check_iteration(it, i: int, names: tuple[str, ...]) -> None:
    w = f"report.iterations[{i}]"
    n_dof = len(names)
    if not isinstance(it, Mapping):
        raise ValueError(f"{w}: expected a dict, got {type(it).__name__}")
    for key in _ITER_KEYS:
        if key not in it:
            raise ValueError(f"{w}.{key}: missing")
    index = _check_int(it["index"], f"{w}.index", 0)
    if index != i:
        raise ValueError(f"{w}.index: expected {i} (rows in iteration order), got {index}")
    for k, lv in enumerate(_as_list(it["levels"], f"{w}.levels", n_dof)):
        _check_int(lv, f"{w}.levels[{k}]", 1, 4)
    arrays = {}
    for key in ("lower", "upper", "init"):
        vals = _as_list(it[key], f"{w}.{key}", n_dof)
        arrays[key] = [_check_real(v, f"{w}.{key}[{k}]") for k, v in enumerate(vals)]
    for k in range(n_dof):
        lo, hi, q0 = arrays["lower"][k], arrays["upper"][k], arrays["init"][k]
        name = names[k]
        if lo > hi + LIMIT_TOL:
            raise ValueError(f"{w}.lower[{k}] ({name}): {lo} > upper {hi} (inverted limits)")
        if not lo - LIMIT_TOL <= q0 <= hi + LIMIT_TOL:
            raise ValueError(f"{w}.init[{k}] ({name}): {q0} outside [{lo}, {hi}]")
    _check_real(it["aggregate_range_rad"], f"{w}.aggregate_range_rad", lo=0.0)
    _check_int(it["active_dofs"], f"{w}.active_dofs", 0, n_dof)
    # NaN/inf allowed: an iteration whose grasps all failed has no finite mean energy.
    _check_real(it["mean_energy"], f"{w}.mean_energy", finite=False)
    _check_real(it["quality_fraction"], f"{w}.quality_fraction", 0.0, 1.0)
    _check_real(it["planning_seconds"], f"{w}.planning_seconds", lo=0.0)
    if it["median_steps_to_threshold"] is not None:
        _check_real(it["median_steps_to_threshold"], f"{w}.median_steps_to_threshold", lo=0.0)
    n_planned = _check_int(it["n_planned"], f"{w}.n_planned", 0)
    _check_int(it["n_force_closure"], f"{w}.n_force_closure", 0, n_planned)
    if it.get("n_no_legal_state") is not None:
        _check_int(it["n_no_legal_state"], f"{w}.n_no_legal_state", 0, n_planned)
    demoted = _as_list(it["demoted"], f"{w}.demoted")
    for k, d in enumerate(demoted):
        _check_int(d, f"{w}.demoted[{k}]", 0, n_dof - 1)
    if len(set(int(d) for d in demoted)) != len(demoted):
        raise ValueError(f"{w}.demoted: repeated DOF index in {list(demoted)}")
    if i == 0 and demoted:
        raise ValueError(f"{w}.demoted: the Original design has no demotions, got {demoted}")
    if it.get("device") is not None and not isinstance(it["device"], str):
        raise ValueError(f"{w}.device: expected a str, got {it['device']!r}")
    for key, hi in (
        ("mean_steps_to_threshold", None),
        ("planning_seconds_to_threshold", None),
        ("reached_threshold_fraction", 1.0),
    ):
        if it.get(key) is not None:
            _check_real(it[key], f"{w}.{key}", lo=0.0, hi=hi)
    budget = it.get("budget")
    if budget is not None:
        if not isinstance(budget, Mapping):
            raise ValueError(f"{w}.budget: expected a dict, got {budget!r}")
        for key in _BUDGET_KEYS:
            if key not in budget:
                raise ValueError(f"{w}.budget.{key}: missing")
            _check_real(budget[key], f"{w}.budget.{key}", lo=0.0)
        if float(budget["mean_legal_iterations"]) > float(budget["mean_iterations"]):
            raise ValueError(f"{w}.budget: mean_legal_iterations > mean_iterations ({budget})")
        if float(budget["mean_legal_iterations"]) > float(budget["legal_iterations"]):
            raise ValueError(f"{w}.budget: mean_legal_iterations > legal_iterations ({budget})")
    hold = it.get("hold")
    if hold is not None:
        _check_hold(hold, f"{w}.hold")
    draws = it.get("draws_per_iteration")
    if draws is not None:
        if not isinstance(draws, Mapping):
            raise ValueError(f"{w}.draws_per_iteration: expected a dict, got {draws!r}")
        for key in ("mean", "max"):
            if key not in draws:
                raise ValueError(f"{w}.draws_per_iteration.{key}: missing")
            _check_real(draws[key], f"{w}.draws_per_iteration.{key}", lo=1.0)
        if float(draws["mean"]) > float(draws["max"]):
            raise ValueError(
                f"{w}.draws_per_iteration: mean {draws['mean']!r} > max {draws['max']!r}"
            )


def _check_hold(hold, w: str) -> None:
    """An iteration's optional ``"hold"`` entry (see the module docstring)."""
    if not isinstance(hold, Mapping):
        raise ValueError(f"{w}: expected a dict, got {hold!r}")
    for key in ("hold_fraction", "n_kept", "n_hold", "objects", "epsilon_vs_hold"):
        if key not in hold:
            raise ValueError(f"{w}.{key}: missing")
    n_kept = _check_int(hold["n_kept"], f"{w}.n_kept", 0)
    _check_int(hold["n_hold"], f"{w}.n_hold", 0, n_kept)
    if hold["hold_fraction"] is not None:
        _check_real(hold["hold_fraction"], f"{w}.hold_fraction", 0.0, 1.0)
    for key in ("fc_holds", "fc_fails", "no_fc_holds", "no_fc_fails"):
        if key not in hold["epsilon_vs_hold"]:
            raise ValueError(f"{w}.epsilon_vs_hold.{key}: missing")
        _check_int(hold["epsilon_vs_hold"][key], f"{w}.epsilon_vs_hold.{key}", 0)


def _check_dof_names(report) -> tuple[str, ...]:
    """The report's DOF names (``dof_names``; the paper hand's without it), checked, and its
    optional ``hand`` entry against them."""
    h = report.get("hand")
    if h is not None and not isinstance(h, Mapping):
        raise ValueError(f"report.hand: expected a dict, got {type(h).__name__}")
    field, raw = "report.dof_names", report.get("dof_names")
    if raw is None and h is not None:  # as table3.dof_names: the hand's names stand in
        field, raw = "report.hand.dof_names", h.get("dof_names")
    if raw is None:
        names = hand.DOF_NAMES
    else:
        names = _as_list(raw, field)
        if not names:
            raise ValueError(f"{field}: expected at least one DOF name, got none")
        for k, name in enumerate(names):
            if not isinstance(name, str) or not name:
                raise ValueError(f"{field}[{k}]: expected a non-empty str, got {name!r}")
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"{field}: repeated name(s) {', '.join(dup)}")
        names = tuple(names)
    if h is None:
        return names
    w = "report.hand"
    if h.get("mjcf") is not None and not isinstance(h["mjcf"], str):
        raise ValueError(f"{w}.mjcf: expected a str or null, got {h['mjcf']!r}")
    if (
        h.get("dof_names") is not None
        and tuple(_as_list(h["dof_names"], f"{w}.dof_names")) != names
    ):
        raise ValueError(
            f"{w}.dof_names: {list(h['dof_names'])} differ from report.dof_names {list(names)}"
        )
    seen: list[int] = []
    groups = _as_list(h.get("groups") or [], f"{w}.groups")
    for g, group in enumerate(groups):
        if not isinstance(group, Sequence) or isinstance(group, str) or len(group) != 2:
            raise ValueError(f"{w}.groups[{g}]: expected [label, [DOF indices]], got {group!r}")
        if not isinstance(group[0], str):
            raise ValueError(f"{w}.groups[{g}][0]: expected a str label, got {group[0]!r}")
        for j, k in enumerate(_as_list(group[1], f"{w}.groups[{g}][1]")):
            seen.append(_check_int(k, f"{w}.groups[{g}][1][{j}]", 0, len(names) - 1))
    if groups and sorted(seen) != list(range(len(names))):
        raise ValueError(
            f"{w}.groups: expected every DOF index 0..{len(names) - 1} once, got {seen}"
        )
    return names


def hand_of(report, geometry: hand.HandGeometry | None = None) -> hand_model.HandModel:
    """The :class:`~atr_jax.model.hand_model.HandModel` of a run: the user's MJCF hand of
    ``report["config"]["hand"]`` (read again from its file), or the paper hand
    (``geometry``, default the paper's dimensions) where the report has none.

    Raises:
      ValueError: the hand cannot be read (e.g. its MJCF file moved), naming the field.
    """
    table = (report.get("config") or {}).get("hand")
    if table is None:
        return hand_model.paper() if geometry is None else hand_model.paper(geometry)
    h = hand_model.load(config.parse_hand(table))
    names = table3.dof_names(report)
    if h.dof_names != names:
        raise ValueError(
            f"report.config.hand: {str(h.source.spec.mjcf) if h.source else 'the hand'} has DOFs "
            f"{list(h.dof_names)}, the report {list(names)} (the MJCF file changed since the run?)"
        )
    return h


def validate_report(report) -> None:
    """Check a report dict against the schema in the module docstring.

    Extra keys are allowed (forward compatibility). Python/numpy ints and floats and
    list/tuple/1-D array fields are all accepted.

    The DOF count is that of ``report["dof_names"]`` (24, the paper hand's, without it).

    Raises:
      ValueError: naming the first bad field, e.g.
        ``"report.iterations[2].levels: expected 24 entries, got 23"``.
    """
    if not isinstance(report, Mapping):
        raise ValueError(f"report: expected a dict, got {type(report).__name__}")
    for key in _TOP_KEYS:
        if key not in report:
            raise ValueError(f"report.{key}: missing")
    if not isinstance(report["config"], Mapping):
        raise ValueError(f"report.config: expected a dict, got {type(report['config']).__name__}")
    names = _check_dof_names(report)
    iterations = _as_list(report["iterations"], "report.iterations")
    if not iterations:
        raise ValueError("report.iterations: expected at least the Original design, got none")
    for i, it in enumerate(iterations):
        _check_iteration(it, i, names)
    _check_int(
        report["minimum_complexity_iteration"],
        "report.minimum_complexity_iteration",
        0,
        len(iterations) - 1,
    )
    for key in ("stopped_because", "device", "jax_version"):
        if not isinstance(report[key], str):
            raise ValueError(f"report.{key}: expected a str, got {report[key]!r}")
    _check_real(report["seconds_total"], "report.seconds_total", lo=0.0)
    if report.get("setup_seconds") is not None:
        _check_real(report["setup_seconds"], "report.setup_seconds", lo=0.0)


def write_all(
    report,
    out_dir,
    geometry: hand.HandGeometry | None = None,
    hand: hand_model.HandModel | None = None,
    *,
    hand_mjcf: bool = True,
) -> dict[str, Path]:
    """Validate ``report`` and write every artefact into ``out_dir`` (created if needed).

    ``report.json`` is written *first*, before validation, so a schema error never loses a
    run's results; everything else is written only for a valid report.

    Args:
      report: the report (see the module docstring).
      out_dir: the folder.
      geometry: the paper hand's dimensions (default the paper's).
      hand: the run's hand (default :func:`hand_of` the report: the paper hand, or the user's
        MJCF read again; where that fails, e.g. the file moved, the ``hand_iterNN.xml`` files
        are skipped with a warning and the rest is written).
      hand_mjcf: write the ``hand_iterNN.xml`` files.

    Returns:
      ``{file name: path}`` of everything written.
    """
    out = Path(out_dir)
    paths = {
        "report.json": atomic_write(
            out / "report.json", json.dumps(report, indent=2, default=json_default) + "\n"
        )
    }
    validate_report(report)
    paths["table3.csv"], paths["table3.md"] = table3.write(report, out)
    paths["fig8_planning.png"] = figures.plot_fig8(report, out / "fig8_planning.png")
    paths["fig9_energy_quality.png"] = figures.plot_fig9(report, out / "fig9_energy_quality.png")
    paths["table3_heatmap.png"] = table3.plot_heatmap(report, out / "table3_heatmap.png")
    if hand_mjcf and hand is None and (report.get("config") or {}).get("hand") is not None:
        try:
            hand = hand_of(report, geometry)
        except (ValueError, OSError) as e:
            warnings.warn(f"hand_iterNN.xml not written: {e}", stacklevel=2)
            hand_mjcf = False
    if hand_mjcf:
        for it in report["iterations"]:
            name = f"hand_iter{int(it['index']):02d}.xml"
            paths[name] = mjcf.write_hand(it, out / name, geometry, name=name[:-4], hand=hand)
    csv = report_md.self_collision_csv(report)
    if csv:
        paths["self_collision.csv"] = atomic_write(out / "self_collision.csv", csv)
    paths["report.md"] = report_md.write(report, out)
    return paths


# A report's fields that are not results: wall times and the machine a row ran on (provenance),
# and of the whole report also its set-up time and versions. Two runs that conclude the same
# differ only in these (tests/test_identity.py, benchmarks/batched_sweep.py).
TIMING_KEYS = frozenset(
    {
        "planning_seconds",
        "planning_seconds_to_threshold",
        "seconds",
        "timings",
        "device",
        "machine",
        "planner",
        "provenance",
        "provenance_calls",
    }
)
VOLATILE_KEYS = TIMING_KEYS | {
    "seconds_total",
    "setup_seconds",
    "wall_seconds_this_process",
    "jax_version",
}


def without_keys(obj, keys):
    """``obj`` (nested dicts and lists) without the dict entries named in ``keys``."""
    if isinstance(obj, dict):
        return {k: without_keys(v, keys) for k, v in obj.items() if k not in keys}
    if isinstance(obj, list):
        return [without_keys(v, keys) for v in obj]
    return obj


def run_results(run_dir) -> dict:
    """Everything a finished run concluded, from its output folder: its report without
    :data:`VOLATILE_KEYS`, the kept grasps of every iteration, every planned energy and the
    kept solutions (compare two runs for reproducibility: equal dicts, equal conclusions)."""
    run_dir = Path(run_dir)
    report = json.loads((run_dir / "report.json").read_text())
    from atr_jax.atr import checkpoint

    doc = json.loads((run_dir / checkpoint.CHECKPOINT).read_text())["state"]
    state = checkpoint.state_from_json(doc, require_energies=False)
    return {
        "report": without_keys(report, VOLATILE_KEYS),
        "grasps": json.loads((run_dir / "grasps.json").read_text()),
        "energies": state.energies,
        "solutions": state.solutions,
    }


__all__ = [
    "LIMIT_TOL",
    "TIMING_KEYS",
    "VOLATILE_KEYS",
    "hand_of",
    "run_results",
    "validate_report",
    "without_keys",
    "write_all",
]
