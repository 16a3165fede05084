"""The stopping rule re-applied to a recorded run at another energy threshold, without planning.

Planning, grasping, ranking and demotion never read the energy threshold (it only times the
chains and decides when to stop), so a run's sequence of designs and their planned energies
(the checkpoint's ``energies``) are the same at any threshold. Re-applying the rule is exact:
design ``i`` meets the criterion at threshold ``t`` when at least ``min_fraction`` of its
planned energies are below ``t``; the run stops at the first design that misses it, and the
minimum-complexity design is the one before. :func:`reapply` does this for a number or a
``"quantile:Q"`` setting (resolved from the Original design's energies, as a run would), and
:func:`write` puts its tables beside the run's own (``rethreshold_<setting>.md``/``.json``).

If the recorded run stopped before the re-applied rule fires (a looser threshold), the designs
after its last one were never planned: the result says so (``complete`` is False) and its
minimum-complexity design is a lower bound.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import numpy as np

from atr_jax.atr import config, loop
from atr_jax.reports import paper, table3
from atr_jax.util.fileio import atomic_write, json_default


def _energies(state, i: int) -> np.ndarray:
    e = (state.energies or {}).get(str(i))
    if e is None:
        raise ValueError(
            f"--threshold: the checkpoint has no planned energies for iteration {i} (written "
            "before they were recorded); the rule cannot be re-applied"
        )
    return np.asarray(e, np.float32)


def reapply(report: dict, state, setting) -> dict:
    """The run of ``report`` (its rows) and checkpoint ``state`` (its
    :class:`~atr_jax.atr.loop.LoopState`: its energies) judged, by the loop's own quality rule, at
    energy threshold ``setting`` (a number or ``"quantile:Q"``; ``ValueError`` naming
    ``--threshold`` otherwise). Returns ``{"setting", "threshold", "original_threshold",
    "quality_fractions": [per row], "minimum_complexity_iteration" (None: the Original already
    fails), "stop_iteration" (the first row that misses; None when none of the recorded rows
    does), "complete" (the rule fired within the recorded rows, or the recorded run stopped for
    another reason at the same place), "report"}``: ``report`` is the run's report cut after the
    stopping row, with quality fractions at the new threshold (for Table III and the paper
    comparison)."""
    canonical = config.threshold_setting(setting, "--threshold", text_numbers=True)
    cfg = report["config"]
    min_fraction = float(cfg.get("min_fraction", 0.6))
    rows = report["iterations"]
    if not rows:
        raise ValueError("--threshold: the run has no completed iteration")
    threshold = config.resolve_threshold(canonical, _energies(state, 0), "--threshold")
    n_chains = int(cfg["n_chains"])
    fracs, per_object = [], []
    for i in range(len(rows)):
        e = _energies(state, i)
        fracs.append(loop.quality_share(e, threshold))
        per_object.append(
            [loop.quality_share(e[j : j + n_chains], threshold) for j in range(0, len(e), n_chains)]
        )
    misses = [i for i, f in enumerate(fracs) if not loop.quality_met(f, min_fraction)]
    stop = misses[0] if misses else None
    last = stop if stop is not None else len(rows) - 1
    quality_stop = str(report.get("stopped_because", "")).startswith("quality fraction")
    complete = stop is not None or not quality_stop
    cut = copy.deepcopy({k: v for k, v in report.items() if k != "iterations"})
    cut["iterations"] = copy.deepcopy(rows[: last + 1])
    for it, f, po in zip(cut["iterations"], fracs, per_object, strict=False):
        it["quality_fraction"] = f
        for name, q in zip(it.get("objects", {}), po, strict=False):
            it["objects"][name]["quality_fraction"] = q
    mc = (stop - 1 if stop is not None else last) if stop != 0 else None
    cut["minimum_complexity_iteration"] = 0 if mc is None else mc
    cut["energy_threshold"] = {"setting": canonical, "value": threshold}
    cut["stopped_because"] = (
        f"quality fraction {fracs[stop]:.3f} < {min_fraction} (energy < {threshold:.4g}) at "
        f"iteration {stop}"
        if stop is not None
        else (
            f"not within the recorded iterations: the run stopped at iteration {last} by its "
            f"own rule ({report.get('stopped_because')}); the designs after it were not planned"
            if not complete
            else str(report.get("stopped_because"))
        )
    )
    return {
        "setting": canonical,
        "threshold": threshold,
        "original_threshold": paper.run_threshold(report),
        "min_fraction": min_fraction,
        "quality_fractions": fracs,
        "original_quality_fractions": [float(it["quality_fraction"]) for it in rows],
        "minimum_complexity_iteration": mc,
        "stop_iteration": stop,
        "complete": complete,
        "report": cut,
    }


def slug(setting: str | float) -> str:
    """A file-name form of a threshold setting: ``quantile-0.72``, ``10.2``."""
    return re.sub(r"[^A-Za-z0-9._-]", "-", str(setting).replace(":", "-"))


def markdown(result: dict) -> str:
    """The re-applied rule's page: what was re-applied, the per-design quality fractions at
    both thresholds, the paper comparison and Table III of the cut run."""
    rep = result["report"]
    mc = result["minimum_complexity_iteration"]
    lines = [
        f"# The stopping rule at energy threshold {result['setting']}",
        "",
        f"- threshold: {result['setting']} = {result['threshold']:.4g} (the run's own: "
        f"{result['original_threshold']:.4g}); minimum fraction {result['min_fraction']}",
        "- re-applied to the recorded planned energies (no re-planning: the designs and their "
        "energies do not depend on the threshold); the planning-time rows below count the "
        "chains' steps to the run's own threshold, the only one the planner timed",
        f"- stops: {rep['stopped_because']}",
        "- minimum-complexity design: "
        + ("none (the Original already fails)" if mc is None else str(mc))
        + ("" if result["complete"] else " (a lower bound: the recorded run ends there)"),
        "",
        "| design (* = minimum complexity) | quality % at the run's threshold "
        "| quality % at this threshold |",
        "|---|---|---|",
    ]
    pairs = zip(result["original_quality_fractions"], result["quality_fractions"], strict=True)
    for i, (f0, f) in enumerate(pairs):
        mark = " (stops)" if i == result["stop_iteration"] else ""
        mark = " *" + mark if i == mc else mark
        lines.append(f"| {i}{mark} | {100 * f0:.1f} | {100 * f:.1f} |")
    lines += [
        "",
        "## Paper (Hammond et al., Sec. V) vs this run at this threshold",
        "",
        paper.comparison_markdown(rep) if mc is not None else "(no minimum-complexity design)\n",
        "## Table III at this threshold",
        "",
        table3.markdown(rep),
    ]
    return "\n".join(lines)


def write(result: dict, out_dir) -> tuple[Path, Path]:
    """Write ``rethreshold_<setting>.md`` and ``.json`` into the run folder ``out_dir``."""
    out = Path(out_dir)
    name = f"rethreshold_{slug(result['setting'])}"
    doc = {k: v for k, v in result.items() if k != "report"}
    doc["summary"] = (
        paper.summary(result["report"])
        if result["minimum_complexity_iteration"] is not None
        else None
    )
    md, js = out / f"{name}.md", out / f"{name}.json"
    atomic_write(md, markdown(result))
    atomic_write(js, json.dumps(doc, indent=1, default=json_default))
    return md, js


__all__ = ["markdown", "reapply", "slug", "write"]
