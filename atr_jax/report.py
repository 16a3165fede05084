"""Tables, figures and hand models of an ATR run (Hammond et al., Sec. V, Table III, Figs. 8-9).

This module only *reads* the report dict that the ATR driver writes and turns it into files;
the loop never imports it. A report has this schema (DOF order as :data:`hand.DOF_NAMES`,
angles in radians)::

    {"config": {...},
     "iterations": [{"index": int,              # 0 = "Original", then 1, 2, ...
                     "levels": [24 ints 1..4],  # Table III levels of design i
                     "lower": [24], "upper": [24], "init": [24],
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
Optional (written by :func:`atr_jax.atr.run`, shown in ``report.md`` where present): a row's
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
ones, neighbours drawn, chains ended by the draw cap); the report's ``"setup_seconds"``
(scenes, grids, compilation) and ``"provenance"`` (:func:`atr_jax.provenance.provenance` of
the call that wrote it; ``"provenance_calls"``: of every call of a resumed run); with
``hold_check`` a row's ``"hold"``
(:func:`atr_jax.hold.check_design`): ``{"hold_fraction": float | None, "n_kept", "n_hold",
"objects": {name: {"n_kept", "n_hold", "hold_fraction", "n_checked", "holds": [bool per kept
grasp]}}, "epsilon_vs_hold":
{"fc_holds", "fc_fails", "no_fc_holds", "no_fc_fails"}, "seconds"}`` (shown in report.md and
as a third line in Fig. 9).
Table III marks the demoted cells (the paper prints them bold).

Outputs of :func:`write_all` (each written atomically: temp file in the same folder, then
``os.replace``): ``table3.csv``, ``table3.md``, ``table3_heatmap.png``, ``fig8_planning.png``,
``fig9_energy_quality.png``, ``report.md``, ``report.json`` and ``hand_iter{NN}.xml``.

CSV convention: one header row ``iteration,left/abduction,...,opposing/distal_twist`` (the
DOF names; theta_1..theta_6 = abduction, base_rotation, proximal_flexion, proximal_twist,
distal_flexion, distal_twist). The iteration cell is ``Original``, ``1``, ``2``, ... with a
trailing ``*`` on the minimum-complexity design (the paper's ``6*``); a level cell has a
trailing ``*`` when that DOF was demoted to produce this design (``"3*"``).

Regenerate everything from a saved run: ``python -m atr_jax.report report.json OUT_DIR``.
"""

from __future__ import annotations

import io
import json
import math
import numbers
import sys
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from atr_jax import hand
from atr_jax import provenance as provenance_lib
from atr_jax.fileio import atomic_write as _atomic_write

FINGER_LABELS = ("LEFT", "MIDDLE", "RIGHT", "OPPOSING")
THETA_LABELS = tuple(f"θ{k}" for k in range(1, 7))  # theta_1..theta_6 = hand.JOINTS
N_DOF = hand.N_DOF
LIMIT_TOL = 1e-6  # radians; as HandDesign.validate (float32 limits that round past each other)

# ---------------------------------------------------------------------------------------------
# The paper's published numbers (Sec. V, Table III, Figs. 8-9)
# ---------------------------------------------------------------------------------------------

_PAPER_TABLE3 = (
    ("Original", "444444 144444 444444 444444"),
    ("1", "424444 124444 424444 424444"),
    ("2", "424441 124441 424441 424441"),
    ("3", "423441 124441 423441 423441"),
    ("4", "423431 123431 423441 423441"),
    ("5", "422431 123421 423441 423441"),
    ("6*", "421431 123421 422431 423431"),
    ("7", "421421 123421 422421 422331"),
    ("Final", "421421 123421 422421 422331"),
)

PAPER = MappingProxyType(
    {
        "iterations_run": 7,  # "The ATR algorithm ran for seven iterations"
        "min_complexity_iteration": 6,  # "The sixth design iteration yielded the minimum..."
        "dofs_removed": 5,  # "five fewer DOFs than the original hand"
        "active_dofs_original": 23,  # Table III: middle abduction is locked from the start
        "active_dofs_min_complexity": 18,
        "aggregate_range_original_rad": 44.87,
        "aggregate_range_min_complexity_rad": 19.39,
        "energy_change_rel": 0.11,  # "Contact energy increased by 11%"
        # "the percentage of solutions with sufficiently low contact energy dropped by 12%":
        # the paper does not say whether relative or in percentage points.
        "quality_change_pct": -12.0,
        "planning_time_change_rel": -0.82,  # "decreased by 82% after ATR"
        "energy_threshold": 15.0,  # Sec. IV-D
        "min_fraction": 0.6,
        "elimination_iterations": (2, 6),  # Figs. 8-9: vertical lines
        # Table III as (row label, 24 levels); the bold (demoted) marks are lost in the text.
        "table3": tuple(
            (label, tuple(int(c) for c in cells.replace(" ", ""))) for label, cells in _PAPER_TABLE3
        ),
    }
)


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------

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


def _check_iteration(it, i: int) -> None:
    w = f"report.iterations[{i}]"
    if not isinstance(it, Mapping):
        raise ValueError(f"{w}: expected a dict, got {type(it).__name__}")
    for key in _ITER_KEYS:
        if key not in it:
            raise ValueError(f"{w}.{key}: missing")
    index = _check_int(it["index"], f"{w}.index", 0)
    if index != i:
        raise ValueError(f"{w}.index: expected {i} (rows in iteration order), got {index}")
    for k, lv in enumerate(_as_list(it["levels"], f"{w}.levels", N_DOF)):
        _check_int(lv, f"{w}.levels[{k}]", 1, 4)
    arrays = {}
    for key in ("lower", "upper", "init"):
        vals = _as_list(it[key], f"{w}.{key}", N_DOF)
        arrays[key] = [_check_real(v, f"{w}.{key}[{k}]") for k, v in enumerate(vals)]
    for k in range(N_DOF):
        lo, hi, q0 = arrays["lower"][k], arrays["upper"][k], arrays["init"][k]
        name = hand.DOF_NAMES[k]
        if lo > hi + LIMIT_TOL:
            raise ValueError(f"{w}.lower[{k}] ({name}): {lo} > upper {hi} (inverted limits)")
        if not lo - LIMIT_TOL <= q0 <= hi + LIMIT_TOL:
            raise ValueError(f"{w}.init[{k}] ({name}): {q0} outside [{lo}, {hi}]")
    _check_real(it["aggregate_range_rad"], f"{w}.aggregate_range_rad", lo=0.0)
    _check_int(it["active_dofs"], f"{w}.active_dofs", 0, N_DOF)
    # NaN/inf allowed: an iteration whose grasps all failed has no finite mean energy.
    _check_real(it["mean_energy"], f"{w}.mean_energy", finite=False)
    _check_real(it["quality_fraction"], f"{w}.quality_fraction", 0.0, 1.0)
    _check_real(it["planning_seconds"], f"{w}.planning_seconds", lo=0.0)
    if it["median_steps_to_threshold"] is not None:
        _check_real(it["median_steps_to_threshold"], f"{w}.median_steps_to_threshold", lo=0.0)
    n_planned = _check_int(it["n_planned"], f"{w}.n_planned", 0)
    _check_int(it["n_force_closure"], f"{w}.n_force_closure", 0, n_planned)
    demoted = _as_list(it["demoted"], f"{w}.demoted")
    for k, d in enumerate(demoted):
        _check_int(d, f"{w}.demoted[{k}]", 0, N_DOF - 1)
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


def hold_markdown(report) -> str:
    """The hold-check section of report.md ("" when no row has a ``"hold"`` entry): hold
    fractions of the kept grasps per design (overall and per object) and the agreement of
    ``epsilon > 0`` with holding over every simulated grasp."""
    rows = [(r, it) for r, it in zip(table3_rows(report), report["iterations"], strict=True)]
    rows = [(r, it) for r, it in rows if it.get("hold") is not None]
    if not rows:
        return ""
    entries = report.get("config", {}).get("objects", [])  # names and mesh-object tables
    names = [o if isinstance(o, str) else o["name"] for o in entries] or sorted(
        {n for _, it in rows for n in it["hold"]["objects"]}
    )
    lines = [
        "| iteration | kept | hold % | " + " | ".join(names) + " | check (s) |",
        "|---|---|---|" + "---|" * len(names) + "---|",
    ]
    table = {"fc_holds": 0, "fc_fails": 0, "no_fc_holds": 0, "no_fc_fails": 0}
    for r, it in rows:
        h = it["hold"]
        cells = []
        for n in names:
            o = h["objects"].get(n)
            cells.append("-" if o is None else f"{o['n_hold']}/{o['n_kept']}")
        frac = h["hold_fraction"]
        lines.append(
            f"| {r.label} | {h['n_kept']} | {_fmt(None if frac is None else 100 * frac, '.1f')} "
            f"| {' | '.join(cells)} | {_fmt(h.get('seconds'), '.1f')} |"
        )
        for k in table:
            table[k] += int(h["epsilon_vs_hold"][k])
    n = sum(table.values())
    agree = table["fc_holds"] + table["no_fc_fails"]
    cfg = report.get("config", {})
    backends = sorted({str(it["hold"].get("backend", "mjx")) for _, it in rows})
    return f"""## Physics check: does the grasp hold?

Each kept grasp simulated with the design's hand (position actuators squeezing) and the
object as a free body, gravity along +-x, +-y, +-z of the palm frame; it holds when the object
moves < {100 * float(cfg.get("hold_max_displacement", 0.02)):g} cm and turns
< {float(cfg.get("hold_max_rotation_deg", 30.0)):g} deg in all six (atr_jax/hold.py;
simulator: {", ".join("MuJoCo C" if b == "c" else "MJX" for b in backends)}).

{chr(10).join(lines)}

Epsilon > 0 vs holding, every simulated grasp of every design (kept grasps plus as many
planned grasps without force closure): agreement {_fmt(100 * agree / n if n else None, ".1f")} %
of {n}.

| | holds | does not hold |
|---|---|---|
| epsilon > 0 | {table["fc_holds"]} | {table["fc_fails"]} |
| epsilon <= 0 | {table["no_fc_holds"]} | {table["no_fc_fails"]} |

"""


def validate_report(report) -> None:
    """Check a report dict against the schema in the module docstring.

    Extra keys are allowed (forward compatibility). Python/numpy ints and floats and
    list/tuple/1-D array fields are all accepted.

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
    iterations = _as_list(report["iterations"], "report.iterations")
    if not iterations:
        raise ValueError("report.iterations: expected at least the Original design, got none")
    for i, it in enumerate(iterations):
        _check_iteration(it, i)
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


# ---------------------------------------------------------------------------------------------
# Table III and the paper comparison
# ---------------------------------------------------------------------------------------------


class Table3Row(NamedTuple):
    """One Table III row: ``label`` ("Original", "1", ..., "6*"), the design's ``index``,
    ``levels`` (24 ints), ``demoted`` (24 bools: demoted to produce this design) and whether it
    is the minimum-complexity design."""

    label: str
    index: int
    levels: tuple[int, ...]
    demoted: tuple[bool, ...]
    min_complexity: bool


def table3_rows(report) -> list[Table3Row]:
    """Table III of a run: one :class:`Table3Row` per iteration, Original first."""
    m = int(report["minimum_complexity_iteration"])
    rows = []
    for it in report["iterations"]:
        i = int(it["index"])
        label = ("Original" if i == 0 else str(i)) + ("*" if i == m else "")
        marked = {int(d) for d in it["demoted"]}
        rows.append(
            Table3Row(
                label,
                i,
                tuple(int(x) for x in it["levels"]),
                tuple(k in marked for k in range(N_DOF)),
                i == m,
            )
        )
    return rows


def elimination_iterations(report) -> tuple[int, ...]:
    """Iterations whose design eliminated a DOF: some level went to 1 from > 1 (Fig. 8 lines)."""
    its = report["iterations"]
    out = []
    for prev, cur in zip(its[:-1], its[1:], strict=True):
        if any(a > 1 and b == 1 for a, b in zip(prev["levels"], cur["levels"], strict=True)):
            out.append(int(cur["index"]))
    return tuple(out)


def _md_header() -> list[str]:
    cols = ["Iteration"]
    for finger in FINGER_LABELS:
        cols += [f"{finger} {THETA_LABELS[0]}", *THETA_LABELS[1:]]
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]


def _md_table(labelled_rows, bold) -> str:
    """``labelled_rows``: (label, levels); ``bold``: per row, 24 bools."""
    lines = _md_header()
    for (label, levels), marks in zip(labelled_rows, bold, strict=True):
        cells = [f"**{v}**" if b else str(v) for v, b in zip(levels, marks, strict=True)]
        lines.append("| " + " | ".join([label, *cells]) + " |")
    return "\n".join(lines)


_THETA_LEGEND = (
    "θ1..θ6 = abduction, base rotation, proximal flexion, proximal twist, distal flexion, "
    "distal twist. Levels: 4 = 90°, 3 = 60°, 2 = 30°, 1 = 0° (locked) (Table II)."
)


def table3_markdown(report) -> str:
    """Table III of a run as a markdown table (demoted cells bold) plus a legend."""
    rows = table3_rows(report)
    table = _md_table([(r.label, r.levels) for r in rows], [r.demoted for r in rows])
    return (
        f"{table}\n\n**Bold** = DOF demoted to produce that design; `*` = minimum-complexity "
        f"design. {_THETA_LEGEND}\n"
    )


def paper_table3_markdown() -> str:
    """The paper's Table III; bold marks cells whose level changed from the row above (the
    paper's own bold marks are lost in its text; demotions that kept the level are invisible)."""
    rows = PAPER["table3"]
    bold = [(False,) * N_DOF] + [
        tuple(a != b for a, b in zip(p[1], c[1], strict=True))
        for p, c in zip(rows[:-1], rows[1:], strict=True)
    ]
    return f"{_md_table(rows, bold)}\n\n**Bold** = level changed from the row above.\n"


def table3_csv(report) -> str:
    """Table III as CSV text (see the module docstring for the ``*`` convention)."""
    buf = io.StringIO()
    buf.write(",".join(["iteration", *hand.DOF_NAMES]) + "\n")
    for r in table3_rows(report):
        cells = [f"{v}*" if b else str(v) for v, b in zip(r.levels, r.demoted, strict=True)]
        buf.write(",".join([r.label, *cells]) + "\n")
    return buf.getvalue()


def write_table3(report, out_dir) -> tuple[Path, Path]:
    """Write ``table3.csv`` and ``table3.md`` into ``out_dir``; returns both paths."""
    out = Path(out_dir)
    md = f"# Table III - DOF demotion levels\n\n{table3_markdown(report)}"
    return (
        _atomic_write(out / "table3.csv", table3_csv(report)),
        _atomic_write(out / "table3.md", md),
    )


def print_table3(report, file=None) -> None:
    """Plain-text Table III for a terminal (demoted cells with a trailing ``*``); ``file``
    defaults to ``sys.stdout`` at call time."""
    file = sys.stdout if file is None else file
    rows = table3_rows(report)
    width = max(9, *(len(r.label) for r in rows))
    group = "  ".join(f"{f:<17}" for f in FINGER_LABELS)
    print(f"{'':<{width}}  {group}".rstrip(), file=file)
    theta = "  ".join(" ".join(f"{k:<2}" for k in range(1, 7)) for _ in FINGER_LABELS)
    print(f"{'iteration':<{width}}  {theta}".rstrip(), file=file)
    for r in rows:
        cells = [f"{v}*" if b else f"{v} " for v, b in zip(r.levels, r.demoted, strict=True)]
        fingers = "  ".join(" ".join(cells[6 * f : 6 * f + 6]) for f in range(4))
        print(f"{r.label:<{width}}  {fingers}".rstrip(), file=file)
    print(
        "* after a level: demoted in that iteration; after an iteration: minimum complexity",
        file=file,
    )
    print(_THETA_LEGEND, file=file)


def _rel(new: float, old: float) -> float | None:
    if old == 0 or not (math.isfinite(old) and math.isfinite(new)):
        return None
    return (new - old) / old


def summary(report) -> dict:
    """This run's counterparts of the :data:`PAPER` numbers.

    Every change compares two rows: the Original design (``iterations[0]``) and the
    minimum-complexity design (``iterations[minimum_complexity_iteration]``), like the paper's
    Sec. V ("after ATR"). Relative changes are fractions (``-0.82`` = -82 %) and ``None`` where
    the Original value is 0 or a value is not finite. ``iterations_run`` counts the designs
    after the Original (the paper's "seven iterations" are rows 1..7 of Table III).
    """
    its = report["iterations"]
    m = int(report["minimum_complexity_iteration"])
    o, r = its[0], its[m]
    f = lambda it, key: float(it[key])  # noqa: E731
    q0, q1 = f(o, "quality_fraction"), f(r, "quality_fraction")
    to_thr = all(it.get("planning_seconds_to_threshold") is not None for it in (o, r))
    plan_key = "planning_seconds_to_threshold" if to_thr else "planning_seconds"
    return {
        "iterations_run": len(its) - 1,
        "min_complexity_iteration": m,
        "active_dofs_original": int(o["active_dofs"]),
        "active_dofs_min_complexity": int(r["active_dofs"]),
        "dofs_removed": int(o["active_dofs"]) - int(r["active_dofs"]),
        "aggregate_range_original_rad": f(o, "aggregate_range_rad"),
        "aggregate_range_min_complexity_rad": f(r, "aggregate_range_rad"),
        "aggregate_range_change_rel": _rel(
            f(r, "aggregate_range_rad"), f(o, "aggregate_range_rad")
        ),
        "mean_energy_original": f(o, "mean_energy"),
        "mean_energy_min_complexity": f(r, "mean_energy"),
        "energy_change_rel": _rel(f(r, "mean_energy"), f(o, "mean_energy")),
        "quality_fraction_original": q0,
        "quality_fraction_min_complexity": q1,
        "quality_change_pp": 100.0 * (q1 - q0),
        "quality_change_rel": _rel(q1, q0),
        # the paper's planning time (to a satisfactory preshape) where both rows have it,
        # else the wall time of the fixed budget (older reports); both are reported
        "planning_time_measure": "to threshold" if to_thr else "wall time",
        "planning_seconds_original": f(o, plan_key),
        "planning_seconds_min_complexity": f(r, plan_key),
        "planning_time_change_rel": _rel(f(r, plan_key), f(o, plan_key)),
        "planning_wall_seconds_original": f(o, "planning_seconds"),
        "planning_wall_seconds_min_complexity": f(r, "planning_seconds"),
        "planning_wall_time_change_rel": _rel(f(r, "planning_seconds"), f(o, "planning_seconds")),
        "elimination_iterations": elimination_iterations(report),
    }


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100.0 * x:+.1f} %"


def comparison_markdown(report) -> str:
    """The paper-vs-this-run table (Original vs minimum-complexity design, see :func:`summary`)."""
    s, p = summary(report), PAPER
    rows = [
        ("iterations run (after Original)", p["iterations_run"], s["iterations_run"]),
        (
            "minimum-complexity iteration",
            p["min_complexity_iteration"],
            s["min_complexity_iteration"],
        ),
        (
            "active DOFs, Original -> min. complexity",
            f"{p['active_dofs_original']} -> {p['active_dofs_min_complexity']}",
            f"{s['active_dofs_original']} -> {s['active_dofs_min_complexity']}",
        ),
        ("DOFs removed", p["dofs_removed"], s["dofs_removed"]),
        (
            "aggregate motion range (rad)",
            f"{p['aggregate_range_original_rad']:.2f} -> "
            f"{p['aggregate_range_min_complexity_rad']:.2f}",
            f"{s['aggregate_range_original_rad']:.2f} -> "
            f"{s['aggregate_range_min_complexity_rad']:.2f}",
        ),
        ("mean contact energy change", _pct(p["energy_change_rel"]), _pct(s["energy_change_rel"])),
        (
            "quality-solution share change",
            f"{p['quality_change_pct']:+.0f} % (relative or points: not stated)",
            f"{s['quality_change_pp']:+.1f} pp ({_pct(s['quality_change_rel'])} relative)",
        ),
        (
            "planning time change (time to a satisfactory preshape)"
            if s["planning_time_measure"] == "to threshold"
            else "planning time change (wall time: not recorded to threshold)",
            _pct(p["planning_time_change_rel"]),
            _pct(s["planning_time_change_rel"]),
        ),
        (
            "planning wall time change (the fixed budget)",
            "not reported",
            _pct(s["planning_wall_time_change_rel"]),
        ),
        (
            "DOF eliminated at iterations",
            ", ".join(map(str, p["elimination_iterations"])),
            ", ".join(map(str, s["elimination_iterations"])) or "none",
        ),
    ]
    lines = ["| quantity | paper | this run |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines) + "\n"


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


STAGES = ("plan", "grasp", "rank")  # the per-object ``timings`` keys of an iteration row


def stage_seconds(iteration: dict) -> dict:
    """Wall seconds of one iteration's stages, summed over its objects: ``plan`` (annealing),
    ``grasp`` (autograsp + epsilon), ``rank`` (pruning and ranking), and ``total`` (the whole
    iteration, compilation included where it happened). A value the row does not hold (e.g. a
    report from an older version) is None."""
    objs = iteration.get("objects") or {}
    out = {}
    for k in STAGES:
        vals = [o.get("timings", {}).get(k) for o in objs.values() if isinstance(o, dict)]
        out[k] = float(sum(vals)) if vals and all(v is not None for v in vals) else None
    out["total"] = None if iteration.get("seconds") is None else float(iteration["seconds"])
    return out


def stage_seconds_markdown(report) -> str:
    """The wall time per stage and iteration as a markdown table (one row per design)."""
    # a device column only where a row recorded it (a resumed run may have changed machines),
    # a draws column where a row recorded the planner's neighbours per iteration
    dev = any(it.get("device") for it in report["iterations"])
    drw = any(it.get("draws_per_iteration") for it in report["iterations"])
    lines = [
        "| iteration | planning | autograsp + epsilon | ranking | whole iteration |"
        + (" draws / iteration (mean, max) |" if drw else "")
        + (" device |" if dev else ""),
        "|---|---:|---:|---:|---:|" + ("---:|" if drw else "") + ("---|" if dev else ""),
    ]
    cols = (*STAGES, "total")
    sums = dict.fromkeys(cols, 0.0)
    for r, it in zip(table3_rows(report), report["iterations"], strict=True):
        st = stage_seconds(it)
        for k in cols:
            sums[k] = None if sums[k] is None or st[k] is None else sums[k] + st[k]
        where = f" {it.get('device') or 'not recorded'} |" if dev else ""
        d = it.get("draws_per_iteration")
        draws = ""
        if drw:
            draws = f" {float(d['mean']):.2f}, {float(d['max']):.2f} |" if d else " not recorded |"
        lines.append(
            f"| {r.label} | " + " | ".join(_fmt(st[k], ".2f") for k in cols) + " |" + draws + where
        )
    lines.append(
        "| all | "
        + " | ".join(_fmt(sums[k], ".2f") for k in cols)
        + " |"
        + (" |" if drw else "")
        + (" |" if dev else "")
    )
    return "\n".join(lines) + "\n"


def write_report_md(report, out_dir) -> Path:
    """Write ``report.md``: run header, paper-vs-this-run table, Table III (this run and the
    paper's), per-iteration metrics, figure links and the config."""
    rows = table3_rows(report)
    metrics = [
        "| iteration | active DOFs | aggregate range (rad) | mean energy | quality % "
        "| planning to threshold (s) | mean steps to threshold | reached % "
        "| planning wall time (s) | median steps (reached) | legal / all iterations "
        "| draws per chain | planned | force closure |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r, it in zip(rows, report["iterations"], strict=True):
        b = it.get("budget")
        legal = (
            f"{float(b['mean_legal_iterations']):.0f} / {float(b['mean_iterations']):.0f}"
            if b
            else "-"
        )
        reached = it.get("reached_threshold_fraction")
        metrics.append(
            f"| {r.label} | {it['active_dofs']} | {float(it['aggregate_range_rad']):.2f} "
            f"| {float(it['mean_energy']):.3f} | {100 * float(it['quality_fraction']):.1f} "
            f"| {_fmt(it.get('planning_seconds_to_threshold'), '.2f')} "
            f"| {_fmt(it.get('mean_steps_to_threshold'), '.0f')} "
            f"| {_fmt(None if reached is None else 100 * float(reached), '.1f')} "
            f"| {float(it['planning_seconds']):.1f} "
            f"| {_fmt(it['median_steps_to_threshold'], '.0f')} | {legal} "
            f"| {_fmt(None if not b else float(b['mean_draws']), '.0f')} | {it['n_planned']} "
            f"| {it['n_force_closure']} |"
        )
    config = json.dumps(report["config"], indent=2, default=_json_default)
    setup = (
        ""
        if report.get("setup_seconds") is None
        else f"\n- set-up: {float(report['setup_seconds']):.1f} s (scenes, distance grids, "
        "compiling the programs; before the first iteration of each call)"
    )
    prov = report.get("provenance")
    prov_md = provenance_lib.markdown(prov) if prov else "- provenance: not recorded\n"
    text = f"""# ATR run report

- device: {report["device"]}
- jax: {report["jax_version"]}
- total time: {float(report["seconds_total"]):.1f} s (the iterations){setup}
- stopped because: {report["stopped_because"]}
{prov_md}
## Paper (Hammond et al., Sec. V) vs this run

Changes compare the Original design with the minimum-complexity design.

{comparison_markdown(report)}
## Table III - this run

{table3_markdown(report)}
## Table III - paper

{paper_table3_markdown()}
## Per-iteration metrics

Planning time as the paper measures it: the legal iterations until a chain's best energy
first fell below the threshold (the budget where it never did), at the object's measured
seconds per iteration, summed over the objects. The wall time is that of the whole budget.
GraspIt's budget counts legal iterations only; "legal / all iterations" and "draws per chain"
are means over the chains.

{chr(10).join(metrics)}

{hold_markdown(report)}## Wall time per stage (s)

Summed over the objects; the whole iteration also holds what is not a stage (the demotion
step, the checkpoint). The planning and autograsp programs compile in the set-up above (the
memory check); the small ones (ranking, demotion) in the first iteration of each call.

{stage_seconds_markdown(report)}
## Figures

- [Fig. 8: planning time and aggregate motion range](fig8_planning.png)
- [Fig. 9: contact energy and quality-solution share](fig9_energy_quality.png)
- [Table III heat-map](table3_heatmap.png)

![Fig. 8](fig8_planning.png)
![Fig. 9](fig9_energy_quality.png)
![Table III](table3_heatmap.png)

## Hand models

{", ".join(f"[hand_iter{r.index:02d}.xml](hand_iter{r.index:02d}.xml)" for r in rows)}

## Config

```json
{config}
```
"""
    return _atomic_write(Path(out_dir) / "report.md", text)


# ---------------------------------------------------------------------------------------------
# Figures (matplotlib Agg, no pyplot: no display and no global figure state)
# ---------------------------------------------------------------------------------------------


def _new_figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save_png(fig, path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    return _atomic_write(path, buf.getvalue())


def _iteration_axis(ax, report) -> np.ndarray:
    rows = table3_rows(report)
    x = np.array([r.index for r in rows])
    ax.set_xticks(x, [r.label for r in rows])
    ax.set_xlabel("design iteration (* = minimum complexity)")
    for k, i in enumerate(elimination_iterations(report)):
        ax.axvline(i, color="0.4", ls="--", lw=1, label="DOF eliminated" if k == 0 else None)
    return x


def _legend(fig, ax, ax2) -> None:
    # One legend for both y axes, outside the plot so it never hides data.
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    fig.legend(h1 + h2, l1 + l2, loc="outside lower center", ncols=len(h1 + h2), fontsize=8)


def _column(report, key, scale=1.0) -> np.ndarray:
    return np.array([scale * float(it[key]) for it in report["iterations"]])


def plot_fig8(report, path) -> Path:
    """Fig. 8: planning time (left axis) and aggregate motion range (right axis) per iteration;
    dashed vertical lines where a DOF was eliminated (:func:`elimination_iterations`)."""
    fig = _new_figure((7, 4))
    ax = fig.add_subplot()
    x = _iteration_axis(ax, report)
    to_thr = [it.get("planning_seconds_to_threshold") for it in report["iterations"]]
    if all(v is not None for v in to_thr):
        ax.plot(
            x, np.asarray(to_thr, float), "o-", color="tab:blue", label="planning time to threshold"
        )
        ax.plot(
            x,
            _column(report, "planning_seconds"),
            "o--",
            color="tab:blue",
            alpha=0.45,
            label="planning wall time (budget)",
        )
    else:  # an older report: the wall time of the budget only
        ax.plot(
            x, _column(report, "planning_seconds"), "o-", color="tab:blue", label="planning time"
        )
    ax.set_ylabel("grasp planning time (s)", color="tab:blue")
    ax.set_ylim(bottom=0)
    ax2 = ax.twinx()
    ax2.plot(
        x, _column(report, "aggregate_range_rad"), "s-", color="tab:red", label="aggregate range"
    )
    ax2.set_ylabel("aggregate motion range (rad)", color="tab:red")
    ax2.set_ylim(bottom=0)
    _legend(fig, ax, ax2)
    ax.set_title("Planning time and aggregate motion range (cf. paper Fig. 8)")
    return _save_png(fig, path)


def plot_fig9(report, path) -> Path:
    """Fig. 9: mean contact energy (left) and quality-solution share in % (right) per
    iteration, with the stopping thresholds (``config["energy_threshold"]``, default 15, and
    ``config["min_fraction"]``, default 0.6) as horizontal dotted lines; with a hold check,
    the share of kept grasps that hold (%, right axis) as a dashed line."""
    cfg = report.get("config", {})
    threshold = float(cfg.get("energy_threshold", PAPER["energy_threshold"]))
    min_fraction = float(cfg.get("min_fraction", PAPER["min_fraction"]))
    fig = _new_figure((7, 4))
    ax = fig.add_subplot()
    x = _iteration_axis(ax, report)
    ax.plot(x, _column(report, "mean_energy"), "o-", color="tab:purple", label="mean energy")
    ax.axhline(threshold, color="tab:purple", ls=":", lw=1, label=f"energy {threshold:g}")
    ax.set_ylabel("mean hand contact energy", color="tab:purple")
    ax2 = ax.twinx()
    ax2.plot(
        x, _column(report, "quality_fraction", 100.0), "s-", color="tab:green", label="quality %"
    )
    ax2.axhline(
        100 * min_fraction, color="tab:green", ls=":", lw=1, label=f"{100 * min_fraction:g} %"
    )
    holds = [it.get("hold") for it in report["iterations"]]
    if any(h is not None and h.get("hold_fraction") is not None for h in holds):
        share = [
            100 * h["hold_fraction"] if h and h.get("hold_fraction") is not None else np.nan
            for h in holds
        ]
        ax2.plot(x, share, "^--", color="tab:orange", label="kept that hold %")
    ax2.set_ylabel(f"solutions with energy < {threshold:g} (%)", color="tab:green")
    ax2.set_ylim(0, 105)
    _legend(fig, ax, ax2)
    ax.set_title("Contact energy and quality-solution share (cf. paper Fig. 9)")
    return _save_png(fig, path)


def plot_table3_heatmap(report, path) -> Path:
    """Table III as a heat-map (levels 1..4), demoted cells outlined in red."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Rectangle

    rows = table3_rows(report)
    lv = np.array([r.levels for r in rows])
    fig = _new_figure((10, 0.45 * len(rows) + 1.8))
    ax = fig.add_subplot()
    cmap = ListedColormap(["#f0f0f0", "#c6dbef", "#6baed6", "#2171b5"])
    im = ax.imshow(lv, cmap=cmap, norm=BoundaryNorm([0.5, 1.5, 2.5, 3.5, 4.5], 4), aspect="auto")
    for i, r in enumerate(rows):
        for k in range(N_DOF):
            color = "white" if lv[i, k] == 4 else "black"
            ax.text(k, i, str(lv[i, k]), ha="center", va="center", fontsize=8, color=color)
            if r.demoted[k]:
                box = Rectangle((k - 0.45, i - 0.45), 0.9, 0.9, fill=False, ec="#d62728", lw=2.5)
                ax.add_patch(box).set_zorder(3)
    for f in range(1, 4):  # finger separators, under the outlines
        ax.axvline(6 * f - 0.5, color="white", lw=3, zorder=2)
    ax.set_xticks(range(N_DOF), [t for _ in FINGER_LABELS for t in THETA_LABELS], fontsize=8)
    ax.set_yticks(range(len(rows)), [r.label for r in rows])
    ax.set_ylabel("design iteration")
    top = ax.secondary_xaxis("top")
    top.set_xticks([6 * f + 2.5 for f in range(4)], FINGER_LABELS)
    top.tick_params(length=0)
    fig.colorbar(im, ax=ax, ticks=[1, 2, 3, 4], label="level", shrink=0.8)
    ax.set_title("Table III - DOF levels (red outline: demoted in that iteration)")
    return _save_png(fig, path)


# ---------------------------------------------------------------------------------------------
# Hand models
# ---------------------------------------------------------------------------------------------


def design_from_iteration(it) -> hand.HandDesign:
    """The :class:`~atr_jax.hand.HandDesign` of one report row (bounds: optional
    ``bound_lower``/``bound_upper`` keys, else Table I)."""
    return hand.design_from_arrays(
        it["lower"], it["upper"], it["init"], it.get("bound_lower"), it.get("bound_upper")
    )


def _fmt_floats(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def hand_mjcf(design_arrays, geometry: hand.HandGeometry | None = None, name="atr_hand") -> str:
    """MJCF text of a design: ``hand.build_hand_spec(...).to_xml()`` with full-precision limits.

    ``MjSpec.to_xml`` prints 6 significant digits, which collapses a locked DOF's
    ``value +- LOCK_EPS`` range to ``range="v v"`` whenever ``|v| >~ 1`` (MuJoCo then refuses
    to load it). So the joint ranges and the ``init`` keyframe are rewritten with ``repr``
    floats from the float64 input values, with the same +-``hand.LOCK_EPS`` widening.

    Args:
      design_arrays: a :class:`~atr_jax.hand.HandDesign` or a mapping with ``lower``,
        ``upper``, ``init`` (24 radians each, e.g. a report row).
    """
    if isinstance(design_arrays, hand.HandDesign):
        design = design_arrays.validate()
        src = {k: getattr(design, k) for k in ("lower", "upper", "init")}
    else:
        design, src = design_from_iteration(design_arrays), design_arrays
    lo, hi, q0 = (np.asarray(src[k], np.float64) for k in ("lower", "upper", "init"))
    locked = hi - lo < 2 * hand.LOCK_EPS
    mid = 0.5 * (lo + hi)
    lo = np.where(locked, mid - hand.LOCK_EPS, lo)
    hi = np.where(locked, mid + hand.LOCK_EPS, hi)
    root = ET.fromstring(hand.build_hand_spec(design, geometry, name=name).to_xml())
    index = {n: k for k, n in enumerate(hand.DOF_NAMES)}
    seen = 0
    for joint in root.iter("joint"):
        k = index.get(joint.get("name"))
        if k is not None:
            joint.set("range", _fmt_floats([lo[k], hi[k]]))
            seen += 1
    if seen != N_DOF:
        raise RuntimeError(f"hand_mjcf: found {seen} of the 24 DOF joints in the MJCF")
    for key in root.iter("key"):
        if key.get("name") == "init":
            qpos = key.get("qpos").split()
            key.set("qpos", " ".join(qpos[: len(qpos) - N_DOF]) + " " + _fmt_floats(q0))
    return ET.tostring(root, encoding="unicode") + "\n"


def write_hand_mjcf(design_arrays, path, geometry=None, name="atr_hand") -> Path:
    """Write a design's MJCF (see :func:`hand_mjcf`) atomically; loadable by
    ``mujoco.MjModel.from_xml_path`` (``nq == 31``: free wrist + 24 hinges)."""
    return _atomic_write(path, hand_mjcf(design_arrays, geometry, name))


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if hasattr(o, "__array__"):  # numpy / jax arrays
        return np.asarray(o).tolist()
    if isinstance(o, set | frozenset | tuple):
        return list(o)
    raise TypeError(f"report: {type(o).__name__} is not JSON serialisable")


def write_all(report, out_dir, geometry: hand.HandGeometry | None = None) -> dict[str, Path]:
    """Validate ``report`` and write every artefact into ``out_dir`` (created if needed).

    ``report.json`` is written *first*, before validation, so a schema error never loses a
    run's results; everything else is written only for a valid report.

    Returns:
      ``{file name: path}`` of everything written.
    """
    out = Path(out_dir)
    paths = {
        "report.json": _atomic_write(
            out / "report.json", json.dumps(report, indent=2, default=_json_default) + "\n"
        )
    }
    validate_report(report)
    csv_path, md_path = write_table3(report, out)
    paths |= {"table3.csv": csv_path, "table3.md": md_path}
    paths["fig8_planning.png"] = plot_fig8(report, out / "fig8_planning.png")
    paths["fig9_energy_quality.png"] = plot_fig9(report, out / "fig9_energy_quality.png")
    paths["table3_heatmap.png"] = plot_table3_heatmap(report, out / "table3_heatmap.png")
    for it in report["iterations"]:
        name = f"hand_iter{int(it['index']):02d}.xml"
        paths[name] = write_hand_mjcf(it, out / name, geometry, name=name[:-4])
    paths["report.md"] = write_report_md(report, out)
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m atr_jax.report REPORT_JSON OUT_DIR``: regenerate all artefacts."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2:
        print("usage: python -m atr_jax.report REPORT_JSON OUT_DIR", file=sys.stderr)
        return 2
    report = json.loads(Path(args[0]).read_text())
    for name, path in write_all(report, args[1]).items():
        print(f"wrote {name}: {path}")
    print_table3(report)
    return 0


__all__ = [
    "PAPER",
    "Table3Row",
    "comparison_markdown",
    "design_from_iteration",
    "elimination_iterations",
    "hand_mjcf",
    "main",
    "paper_table3_markdown",
    "plot_fig8",
    "plot_fig9",
    "plot_table3_heatmap",
    "print_table3",
    "summary",
    "table3_csv",
    "table3_markdown",
    "table3_rows",
    "validate_report",
    "write_all",
    "write_hand_mjcf",
    "write_report_md",
    "write_table3",
]

if __name__ == "__main__":
    raise SystemExit(main())
