"""Replicates and sweeps of whole ATR runs: seeds x settings, statistics over seeds.

One ATR run is one noisy sample: its demotions and stopping point depend on the seed. A sweep
is the Cartesian product of ``seeds`` and ``--set name=v1,v2`` values over
:class:`~atr_jax.atr.config.RunConfig` fields; each combination is a *replicate*, a complete
``atr-jax run`` into its own subfolder of the sweep folder (:func:`run`).

By default the replicates run as ONE batched ATR loop (:mod:`atr_jax.runs.replicates`): each
iteration plans every replicate x object x chain in one program, and each replicate records,
demotes and stops on its own. Where that cannot apply (:func:`atr_jax.runs.replicates.batch_reason`:
the replicates differ in a setting of the planning program, such as ``n_chains``, or a
multi-process run) or with ``SweepOptions(batched=False)`` (``--sequential``) they run one
after another in one process through :func:`atr_jax.runs.driver.run`, sharing the compiled programs
(seeds and the energy threshold are traced values, ``n_demote`` and ``utility_variant`` only
re-trace the small demotion step). Either way replicate (seed s, settings x) gives exactly the
report of ``atr-jax run --seed s`` with settings x alone.

The sweep folder holds ``sweep.json`` (the manifest of the replicates, written first, then the
finished ones and the statistics), ``sweep.md`` (each paper-comparison quantity as mean, std,
min and max over seeds per settings combination beside the paper's value, and how often each
DOF is demoted in iterations 1 and 2 and locked by the minimum-complexity design),
``fig8_sweep.png`` and ``fig9_sweep.png`` (Figs. 8-9 with bands over seeds), and one folder per
replicate with exactly what ``run`` writes. ``resume=True`` skips finished replicates and
resumes a partial one from its checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from atr_jax.atr import config as config_lib
from atr_jax.atr.config import RunConfig, parse_set
from atr_jax.model import hand
from atr_jax.planning import survival
from atr_jax.reports import paper, table3
from atr_jax.runs import driver
from atr_jax.util import fileio

MANIFEST = "sweep.json"
FORMAT = "atr-jax sweep"
VERSION = 1
# ----------------------------------------------------------------------------- parsing


MAX_SEEDS = 10_000  # replicates of one sweep


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0-4"`` -> (0, 1, 2, 3, 4); ``"0,2,5"``; mixed ``"0-2,7"``. Seeds are 64-bit
    (``0 <= seed < 2**64``); an empty list, a reversed range or a repeated seed is an error
    (``ValueError`` naming ``--seeds``)."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                if b - a + 1 + len(seeds) > MAX_SEEDS:
                    raise OverflowError
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
        except OverflowError:
            raise ValueError(f"--seeds: {text!r}: more than {MAX_SEEDS} seeds") from None
        except ValueError:
            raise ValueError(
                f"--seeds: bad seed or range {part!r} in {text!r} (e.g. 0-4 or 0,2,5)"
            ) from None
    for s in seeds:
        if not 0 <= s < config_lib.SEED_LIMIT:
            raise ValueError(f"--seeds: seed {s} out of range (0 <= seed < 2**64)")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: a seed is repeated in {text!r}")
    if len(seeds) > MAX_SEEDS:
        raise ValueError(f"--seeds: {len(seeds)} seeds; at most {MAX_SEEDS}")
    return tuple(seeds)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What a sweep computes: the base config, the seeds and the swept settings (each a field
    name and its values, in the order given)."""

    base: RunConfig
    seeds: tuple[int, ...]
    settings: tuple[tuple[str, tuple], ...] = ()

    @classmethod
    def parse(cls, base: RunConfig, seeds: str, sets=()) -> SweepSpec:
        """From the command line's ``--seeds`` text and ``--set`` texts."""
        settings = [parse_set(s) for s in sets]
        names = [n for n, _ in settings]
        for n in names:
            if names.count(n) > 1:
                raise ValueError(f"--set {n}: given more than once")
        return cls(base.validate(), parse_seeds(seeds), tuple(settings))


class Replicate(NamedTuple):
    """One run of a sweep: its folder name, seed, swept settings and complete config."""

    name: str
    seed: int
    settings: dict
    config: RunConfig


def _label(name: str, value) -> str:
    text = repr(value) if isinstance(value, float) else str(value).lower()
    text = "".join(c if c.isalnum() or c in "._-" else "_" for c in text)
    return f"{name}={text}"


def settings_label(settings: dict) -> str:
    """``"energy_threshold=12.0+n_demote=2"`` (``"base"`` with no swept setting)."""
    return "+".join(_label(k, v) for k, v in settings.items()) or "base"


def replicates(spec: SweepSpec) -> list[Replicate]:
    """The Cartesian product of the settings' values (first ``--set`` slowest) and the seeds
    (fastest); each config is ``spec.base`` with them replaced and validated (a bad value
    raises ``ValueError`` naming the ``--set``)."""
    import itertools

    names = [n for n, _ in spec.settings]
    out = []
    for combo in itertools.product(*(v for _, v in spec.settings)):
        settings = dict(zip(names, combo, strict=True))
        try:
            cfg = spec.base.replace(**settings).validate()
        except ValueError as e:
            raise ValueError(f"--set {settings_label(settings)}: {e}") from None
        for seed in spec.seeds:
            label = "+".join([settings_label(settings)] * bool(settings) + [f"seed={seed}"])
            out.append(Replicate(label, seed, settings, cfg.replace(seed=seed).validate()))
    return out


# ----------------------------------------------------------------------------- the runner


def manifest(spec: SweepSpec, reps: list[Replicate]) -> dict:
    """The sweep's ``sweep.json`` before any replicate ran."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "base": spec.base.to_dict(),
        "seeds": list(spec.seeds),
        "settings": [[n, list(v)] for n, v in spec.settings],
        "replicates": [
            {"name": r.name, "seed": r.seed, "settings": r.settings, "config": r.config.to_dict()}
            for r in reps
        ],
        "done": [],
        "execution": SEQUENTIAL,
    }


def check_same_sweep(saved, reps: list[Replicate], where: str) -> None:
    """Raise ``ValueError`` unless the saved manifest (``sweep.json``'s content) is of the
    sweep of ``reps``: the same replicates, with configs of the same results (the settings
    that change only speed and memory, :data:`atr_jax.atr.config.SPEED_ONLY`, may differ)."""
    if not isinstance(saved, dict) or saved.get("format") != FORMAT:
        raise ValueError(f"resume: {where} is not an atr-jax sweep manifest")
    reps_saved = saved.get("replicates")
    if not (
        isinstance(reps_saved, list)
        and all(
            isinstance(r, dict)
            and isinstance(r.get("name"), str)
            and isinstance(r.get("config"), dict)
            for r in reps_saved
        )
        and isinstance(saved.get("done", []), list)
        and all(isinstance(n, str) for n in saved.get("done", []))
    ):
        raise ValueError(
            f"resume: {where}: malformed manifest (replicates or done of the wrong type)"
        )
    old = [r.get("name") for r in saved.get("replicates", [])]
    now = [r.name for r in reps]
    if old != now:
        raise ValueError(f"resume: {where} holds another sweep (replicates {old} != {now})")
    for a, b in zip(saved["replicates"], reps, strict=True):
        diff = config_lib.result_differences(a["config"], b.config)
        if diff:
            raise ValueError(f"resume: {where}: replicate {b.name} differs ({'; '.join(diff)})")


def _claim(out_dir: Path, resume: bool) -> fileio.DirLock:
    """Lock the sweep folder (creating it); refuse a non-empty one unless resuming, and a
    resume without a manifest."""
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"out: {str(out_dir)!r} exists and is not a directory")
    if resume and not (out_dir / MANIFEST).is_file():
        raise ValueError(f"resume: no {MANIFEST} in {str(out_dir)!r}")
    try:
        lock = fileio.lock_dir(out_dir)
    except OSError as e:
        raise ValueError(f"out: cannot write to {str(out_dir)!r} ({e.strerror or e})") from None
    names = [p.name for p in out_dir.iterdir() if not fileio.is_scratch(p.name)]
    if names and not resume:
        lock.release()
        raise ValueError(f"out: {str(out_dir)!r} is not empty (use --resume to continue a sweep)")
    return lock


@dataclasses.dataclass(frozen=True)
class SweepOptions:
    """How :func:`run` runs (not what it computes): as :func:`atr_jax.runs.driver.run`'s options;
    ``time_limit`` (seconds) is for the whole sweep."""

    resume: bool = False
    progress: bool = True
    mesh: Any = None
    log: Callable = print
    time_limit: float | None = None
    # one batched ATR loop over the replicates (atr_jax.runs.replicates) where it applies
    # (replicates.batch_reason), else one after another
    batched: bool = True


def run(spec: SweepSpec, out_dir, options: SweepOptions = SweepOptions()) -> dict:
    """Run every replicate of ``spec`` into ``out_dir/<replicate name>`` (one batched ATR loop,
    or with ``options.batched`` False or where it cannot apply one after another sharing the
    compiled programs; see the module docstring), then write ``sweep.json``, ``sweep.md`` and
    the banded figures. Returns ``{"manifest", "reports", "statistics", "paused"}``.

    Everything is checked before anything is written (bad settings raise ``ValueError``). The
    sweep folder is locked while it runs; each replicate folder is locked by the loop that
    runs it. With ``options.resume`` a finished replicate is skipped and a
    partial one resumed from its checkpoint; the manifest must be of the same sweep. With
    ``options.time_limit`` the sweep pauses (``paused`` True, resumable) at the first
    iteration boundary past the limit."""
    reps = replicates(spec)
    out_dir = Path(out_dir)
    new = manifest(spec, reps)
    lock = _claim(out_dir, options.resume)
    try:
        doc = new
        if options.resume:
            try:
                saved = json.loads((out_dir / MANIFEST).read_text())
            except (ValueError, RecursionError, UnicodeDecodeError) as e:
                raise ValueError(f"resume: {out_dir / MANIFEST}: not valid JSON ({e})") from None
            check_same_sweep(saved, reps, str(out_dir / MANIFEST))
            names = {r.name for r in reps}
            doc = {**new, "done": [n for n in saved.get("done", []) if n in names]}
        fileio.atomic_json(out_dir / MANIFEST, doc)
        try:
            return _run_replicates(reps, out_dir, doc, options)
        except ValueError:  # e.g. the memory pre-check: a fresh sweep that wrote nothing else
            if not options.resume and not any((out_dir / r.name).exists() for r in reps):
                (out_dir / MANIFEST).unlink(missing_ok=True)
            raise
    finally:
        lock.release()


SEQUENTIAL = "sequential (one process; the replicates share the compiled programs)"
BATCHED = (
    "batched (one ATR loop: each iteration plans every replicate x object x chain in one "
    "program; atr_jax.runs.replicates)"
)


def _finished(reps: list[Replicate], out_dir: Path, doc: dict) -> dict[str, dict]:
    """The reports of the replicates that the manifest lists as done (with their report)."""
    return {
        r.name: json.loads((out_dir / r.name / "report.json").read_text())
        for r in reps
        if r.name in doc["done"] and (out_dir / r.name / "report.json").is_file()
    }


def _run_batched(reps: list[Replicate], out_dir: Path, doc: dict, options, reports) -> bool:
    """The unfinished replicates as one batched loop (:func:`atr_jax.runs.replicates.run`); the
    manifest is updated as each finishes. Returns whether the sweep paused."""
    from atr_jax.runs import replicates

    def on_done(name, report):
        reports[name] = json.loads((out_dir / name / "report.json").read_text())
        doc["done"] = [r.name for r in reps if r.name in reports]
        fileio.atomic_json(out_dir / MANIFEST, doc)

    pending = [r for r in reps if r.name not in reports]
    return replicates.run(pending, out_dir, options, on_done)["paused"]


def _batch_reason(reps: list[Replicate], options, reports) -> str | None:
    """Why the unfinished replicates run one after another (None: as one batched loop)."""
    from atr_jax.runs import replicates

    if not options.batched:
        return "batched=False"
    pending = [r.config for r in reps if r.name not in reports]
    return replicates.batch_reason(pending) if pending else None


def _run_replicates(reps: list[Replicate], out_dir: Path, doc: dict, options) -> dict:
    t0 = time.perf_counter()
    reports: dict[str, dict] = _finished(reps, out_dir, doc)
    paused = False
    reason = _batch_reason(reps, options, reports)
    doc["execution"] = SEQUENTIAL if reason else BATCHED
    if reason is None and len(reports) < len(reps):
        paused = _run_batched(reps, out_dir, doc, options, reports)
    elif reason is not None and options.batched:
        options.log(f"the replicates run one after another: {reason}")
    for k, rep in enumerate(reps if reason else []):
        sub = out_dir / rep.name
        if rep.name in reports:
            continue
        left = None
        if options.time_limit is not None:
            left = options.time_limit - (time.perf_counter() - t0)
            if left <= 0 and k > 0:
                paused = True
                break
        options.log(f"replicate {k + 1}/{len(reps)}: {rep.name}")
        started = sub.is_dir() and any(not fileio.is_scratch(p.name) for p in sub.iterdir())
        report = driver.run(
            rep.config,
            sub,
            resume=started,
            progress=options.progress,
            mesh=options.mesh,
            log=options.log,
            time_limit=left if left is None else max(left, 1e-3),
        )
        if report.get("paused"):
            paused = True
            break
        reports[rep.name] = json.loads((sub / "report.json").read_text())
        doc["done"] = [r.name for r in reps if r.name in reports]
        fileio.atomic_json(out_dir / MANIFEST, doc)
    stats = statistics(reps, reports)
    doc["statistics"] = stats
    doc["paused"] = paused
    fileio.atomic_json(out_dir / MANIFEST, doc)
    if reports:
        write_summary(stats, reps, reports, out_dir)
    return {"manifest": doc, "reports": reports, "statistics": stats, "paused": paused}


# ----------------------------------------------------------------------------- statistics

# (paper.summary key, label, the paper's value, format: "int" | "rel" | "pp")
_P = paper.PAPER
QUANTITIES = (
    ("iterations_run", "iterations run (after Original)", _P["iterations_run"], "int"),
    (
        "min_complexity_iteration",
        "minimum-complexity iteration",
        _P["min_complexity_iteration"],
        "int",
    ),
    ("dofs_removed", "DOFs removed", _P["dofs_removed"], "int"),
    (
        "aggregate_range_change_rel",
        "aggregate motion range change",
        _P["aggregate_range_min_complexity_rad"] / _P["aggregate_range_original_rad"] - 1.0,
        "rel",
    ),
    ("energy_change_rel", "mean contact energy change", _P["energy_change_rel"], "rel"),
    (
        "quality_change_pp",
        "quality-solution share change (pp; paper: relative or points not stated)",
        _P["quality_change_pct"],
        "pp",
    ),
    (
        "quality_change_rel",
        "quality-solution share change (relative)",
        _P["quality_change_pct"] / 100.0,
        "rel",
    ),
    (
        "median_steps_change_rel",
        "median legal iterations to threshold, all chains (Kaplan-Meier; paper: planning time)",
        _P["planning_time_change_rel"],
        "rel",
    ),
    (
        "median_steps_reached_change_rel",
        "median legal iterations to threshold, chains that reach it",
        None,
        "rel",
    ),
    (
        "draws_per_legal_iteration_change_rel",
        "neighbours drawn per legal iteration",
        None,
        "rel",
    ),
    (
        "censored_mean_steps_change_rel",
        "mean steps to threshold, unreached chains at the budget (censored)",
        None,
        "rel",
    ),
    (
        "planning_wall_time_change_rel",
        "planning wall time change (the fixed budget)",
        None,
        "rel",
    ),
)


def spread(values) -> dict:
    """``{n, mean, std, min, max, values}`` of the non-None values; ``std`` is the sample
    standard deviation (ddof 1; None for fewer than two values), all None for no values."""
    v = np.asarray([x for x in values if x is not None], np.float64)
    if not len(v):
        return {"n": 0, "mean": None, "std": None, "min": None, "max": None, "values": []}
    return {
        "n": int(len(v)),
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if len(v) > 1 else None,
        "min": float(v.min()),
        "max": float(v.max()),
        "values": v.tolist(),
    }


def _dof_names(reports: list[dict]) -> tuple[str, ...]:
    """The DOF names the ``reports`` share (:func:`atr_jax.reports.table3.dof_names`; the paper hand's
    for none); ``ValueError`` where two reports name different DOFs."""
    names = [table3.dof_names(r) for r in reports]
    for k, other in enumerate(names[1:], 1):
        if other != names[0]:
            raise ValueError(
                f"sweep: report {k} has DOFs {list(other)}, report 0 {list(names[0])} "
                "(one settings combination plans one hand)"
            )
    return names[0] if names else hand.DOF_NAMES


def demotion_frequency(reports: list[dict]) -> dict:
    """Per DOF (the reports' ``dof_names``; :data:`hand.DOF_NAMES` for reports without), the
    share of ``reports`` that demote it in iteration 1, in iteration 2 (0 where a run has no
    such iteration) and that lock it (Table III level 1) in the minimum-complexity design;
    ``n`` reports."""
    n = len(reports)
    names = _dof_names(reports)
    it1, it2, locked = np.zeros(len(names)), np.zeros(len(names)), np.zeros(len(names))
    for rep in reports:
        its = rep["iterations"]
        for counts, i in ((it1, 1), (it2, 2)):
            if len(its) > i:
                counts[list(its[i]["demoted"])] += 1
        levels = np.asarray(its[int(rep["minimum_complexity_iteration"])]["levels"])
        locked += levels == 1
    share = (lambda c: (c / n).tolist()) if n else (lambda c: c.tolist())
    return {
        "dofs": list(names),
        "n": n,
        "iteration_1": share(it1),
        "iteration_2": share(it2),
        "locked_at_min_complexity": share(locked),
    }


def combination_statistics(reports: list[dict]) -> dict:
    """The statistics over seeds of one settings combination's reports: each
    :data:`QUANTITIES` entry of :func:`atr_jax.reports.paper.summary` as :func:`spread`, the first
    demoted DOF sets with their counts, and :func:`demotion_frequency`."""
    summaries = [paper.summary(r) for r in reports]
    names = _dof_names(reports)
    first: dict[str, int] = {}
    for r in reports:
        its = r["iterations"]
        dofs = its[1]["demoted"] if len(its) > 1 else []
        key = ", ".join(names[i] for i in sorted(dofs)) or "none"
        first[key] = first.get(key, 0) + 1
    return {
        "n_seeds": len(reports),
        "quantities": {q: spread([s[q] for s in summaries]) for q, *_ in QUANTITIES},
        "first_dofs_demoted": dict(sorted(first.items(), key=lambda kv: -kv[1])),
        "demotion_frequency": demotion_frequency(reports),
    }


def _groups(reps: list[Replicate]) -> dict[str, list[Replicate]]:
    out: dict[str, list[Replicate]] = {}
    for r in reps:
        out.setdefault(settings_label(r.settings), []).append(r)
    return out


def statistics(reps: list[Replicate], reports: dict[str, dict]) -> dict:
    """``{settings label: {"settings", "seeds", **combination_statistics}}`` over the finished
    replicates (``reports`` by replicate name), with the paper's values under ``"paper"``."""
    out = {}
    for label, group in _groups(reps).items():
        done = [r for r in group if r.name in reports]
        out[label] = {
            "settings": group[0].settings,
            "seeds": [r.seed for r in done],
            **combination_statistics([reports[r.name] for r in done]),
        }
    return {"paper": {q: p for q, _, p, _ in QUANTITIES}, "combinations": out}


# ----------------------------------------------------------------------------- sweep.md


def _fmt(x, kind: str) -> str:
    if x is None:
        return "n/a"
    if kind == "rel":
        return f"{100.0 * x:+.1f} %"
    if kind == "pp":
        return f"{x:+.1f}"
    return f"{x:.3g}" if isinstance(x, float) and not float(x).is_integer() else f"{x:g}"


def _sd(x, kind: str) -> str:
    if x is None:
        return "n/a"
    return f"{100.0 * x:.1f} %" if kind == "rel" else f"{x:.2f}"


def markdown(stats: dict) -> str:
    """``sweep.md``: per settings combination, every :data:`QUANTITIES` entry as mean, std,
    min and max over seeds beside the paper's value, the first demoted DOF sets, and the DOF
    demotion frequency table."""
    lines = ["# ATR sweep: statistics over seeds", ""]
    lines += [
        "Each quantity compares the Original design with the minimum-complexity design of one "
        "run (as in `report.md`); mean, sample standard deviation (ddof 1), min and max over "
        "the seeds of each settings combination.",
        "",
    ]
    for label, comb in stats["combinations"].items():
        lines += [f"## {label}", "", f"seeds: {', '.join(map(str, comb['seeds'])) or 'none'}", ""]
        lines += [
            "| quantity | paper | mean | std | min | max | n |",
            "|---|---|---|---|---|---|---|",
        ]
        for q, text, p, kind in QUANTITIES:
            s = comb["quantities"][q]
            lines.append(
                f"| {text} | {'not reported' if p is None else _fmt(p, kind)} | "
                f"{_fmt(s['mean'], kind)} | {_sd(s['std'], kind)} | {_fmt(s['min'], kind)} | "
                f"{_fmt(s['max'], kind)} | {s['n']} |"
            )
        lines += ["", "First DOFs demoted (iteration 1), runs:", ""]
        lines += [f"* {k}: {v}" for k, v in comb["first_dofs_demoted"].items()] or ["* none"]
        f = comb["demotion_frequency"]
        lines += [
            "",
            f"How often each DOF is demoted (share of {f['n']} runs):",
            "",
            "| DOF | demoted in iteration 1 | demoted in iteration 2 | locked at min. complexity |",
            "|---|---|---|---|",
        ]
        for j, name in enumerate(f["dofs"]):
            a, b, c = (f[k][j] for k in ("iteration_1", "iteration_2", "locked_at_min_complexity"))
            lines.append(f"| {name} | {a:.2f} | {b:.2f} | {c:.2f} |")
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- figures


def _bands(reports: list[dict], column: Callable) -> tuple:
    """Per iteration index: mean, std, min, max of ``column(row)`` over the reports that
    have that iteration."""
    n = max(len(r["iterations"]) for r in reports)
    cols = [
        [column(r["iterations"][i]) for r in reports if len(r["iterations"]) > i] for i in range(n)
    ]
    vals = [np.asarray([v for v in c if v is not None], np.float64) for c in cols]

    def stat(fn):
        return np.array([fn(v) if len(v) else np.nan for v in vals])

    return (
        np.arange(n),
        stat(np.mean),
        stat(lambda v: v.std(ddof=1) if len(v) > 1 else 0.0),
        stat(np.min),
        stat(np.max),
    )


def _plot_panel(ax, groups: dict, column: Callable, ylabel: str) -> None:
    for k, (label, reports) in enumerate(groups.items()):
        color = f"C{k}"
        x, mean, std, lo, hi = _bands(reports, column)
        ax.plot(x, mean, "o-", color=color, label=f"{label} (n={len(reports)})")
        ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.25, lw=0)
        ax.fill_between(x, lo, hi, color=color, alpha=0.1, lw=0)
    ax.set_xlabel("design iteration (0 = Original)")
    ax.set_ylabel(ylabel)
    ax.xaxis.get_major_locator().set_params(integer=True)


def plot_bands(groups: dict[str, list[dict]], path, which: int) -> Path:
    """Fig. 8 (``which=8``: the median legal iterations to the threshold among the chains that
    reach it, :func:`atr_jax.planning.survival.median_steps_reached`; aggregate motion range) or Fig. 9
    (``which=9``: mean contact energy, quality-solution share %) per design iteration over a
    sweep: the mean over seeds per settings combination (``groups``: label -> reports), a
    band of +-1 std and a lighter band of min..max (over the runs that reached the
    iteration)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4), layout="constrained")
    a, b = fig.subplots(1, 2)
    if which == 8:
        _plot_panel(
            a,
            groups,
            survival.median_steps_reached,
            "median legal iterations to threshold\n(chains that reach it)",
        )
        _plot_panel(b, groups, lambda it: it["aggregate_range_rad"], "aggregate motion range (rad)")
        fig.suptitle("Planning time and aggregate motion range over seeds (cf. paper Fig. 8)")
    else:
        _plot_panel(a, groups, lambda it: it["mean_energy"], "mean hand contact energy")
        _plot_panel(
            b, groups, lambda it: 100.0 * it["quality_fraction"], "quality-solution share (%)"
        )
        b.set_ylim(0, 105)
        fig.suptitle("Contact energy and quality-solution share over seeds (cf. paper Fig. 9)")
    a.legend(fontsize=7)
    return fileio.atomic_png(path, fig)


def write_summary(stats: dict, reps: list[Replicate], reports: dict, out_dir: Path) -> None:
    """``sweep.md`` and the banded Figs. 8-9 (``fig8_sweep.png``, ``fig9_sweep.png``)."""
    out_dir = Path(out_dir)
    fileio.atomic_write(out_dir / "sweep.md", markdown(stats))
    groups = {
        label: [reports[r.name] for r in group if r.name in reports]
        for label, group in _groups(reps).items()
    }
    groups = {k: v for k, v in groups.items() if v}
    plot_bands(groups, out_dir / "fig8_sweep.png", 8)
    plot_bands(groups, out_dir / "fig9_sweep.png", 9)


__all__ = [
    "MANIFEST",
    "QUANTITIES",
    "Replicate",
    "SweepOptions",
    "SweepSpec",
    "check_same_sweep",
    "combination_statistics",
    "demotion_frequency",
    "manifest",
    "markdown",
    "parse_seeds",
    "parse_set",
    "plot_bands",
    "replicates",
    "run",
    "settings_label",
    "spread",
    "statistics",
    "write_summary",
]
