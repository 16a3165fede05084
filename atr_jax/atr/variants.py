"""Modelling variants of the first demotion, judged on recorded runs without re-planning.

The first ATR step demotes the DOFs whose kept solutions vary least (eq. (1), Table II). Which
ones those are depends on modelling choices that do not change the planning itself: which joint
values a kept grasp contributes (``solution``: the closed grasp, or the planned preshape, both
recorded in the checkpoint) and how the spread is normalised (``utility_variant``: the DOF's
motion range, as the paper's text says, or the samples' own spread, eq. (1) literally). For the
Original design of each recorded run, :func:`original_design` gives per DOF and per joint type
(the part of a DOF name after ``/``, e.g. ``base_rotation``; locked DOFs left out of the
types): the solutions' standard deviation,
the share of values within 2 degrees of a joint limit, the utility index and its rank, and the
``n_demote`` DOFs the step would demote, for each (solution, utility) pair. :func:`study`
pools several runs (seeds), and :func:`markdown` writes the table the fidelity page shows.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from atr_jax.atr import checkpoint, demotion, loop
from atr_jax.util.fileio import atomic_write, json_default

SOLUTIONS = ("grasp", "preshape")
LIMIT_DEG = 2.0  # a value this close to a joint limit counts as "at the limit"


def _type(name: str) -> str:
    return name.split("/")[-1]


def design_statistics(kept, design, variant: str, n_demote: int) -> dict:
    """Per DOF of ``design``: ``sigma_deg`` (std of the kept values ``kept (m, n)``),
    ``at_limit`` (share within :data:`LIMIT_DEG` of a limit), ``utility`` (eq. (1) with
    ``variant``) and ``rank`` (0 = demoted first); ``demoted``: the DOFs
    :func:`atr_jax.atr.demotion.demote` picks."""
    lo, hi = np.asarray(design.lower, np.float64), np.asarray(design.upper, np.float64)
    x = np.asarray(kept, np.float64).reshape(-1, lo.size)
    if len(x) == 0:
        raise ValueError("variants: the Original design kept no grasp (no force closure)")
    tol = math.radians(LIMIT_DEG)
    at_limit = (
        np.mean((x - lo <= tol) | (hi - x <= tol), axis=0) if len(x) else np.full(lo.size, np.nan)
    )
    util = np.asarray(
        demotion.utility_index(jnp.asarray(x, jnp.float32), design.lower, design.upper, variant),
        np.float64,
    )
    _, demoted = demotion.demote(
        design, jnp.asarray(x, jnp.float32), n_demote=n_demote, variant=variant
    )
    order = np.argsort(util, kind="stable")
    rank = np.empty(lo.size, int)
    rank[order] = np.arange(lo.size)
    return {
        "sigma_deg": np.degrees(x.std(axis=0)).tolist(),
        "at_limit": at_limit.tolist(),
        "utility": util.tolist(),
        "rank": rank.tolist(),
        "demoted": list(demotion.demoted_indices(demoted)),
    }


def original_design(run_dir) -> dict:
    """The Original design's variants of one recorded run (its verified checkpoint): for each
    ``solution`` recorded and each utility variant, :func:`design_statistics`; plus the run's
    seed, the share of planned grasps below its threshold and the DOF names."""
    run_dir = Path(run_dir)
    saved, state = checkpoint.read(run_dir / checkpoint.CHECKPOINT, require_hash=False)
    cfg = checkpoint.saved_config(saved)
    if not state.rows:
        raise ValueError(f"variants: {str(run_dir)!r} has no completed iteration")
    base = cfg.hand_design()
    design = checkpoint.design_at(state.rows[0], base)
    pools = {"grasp": state.solutions["0"], "preshape": state.preshapes.get("0")}
    recorded = cfg.solution  # the checkpoint's "solutions" are the run's own solution setting
    if recorded == "preshape":
        pools = {"preshape": state.solutions["0"], "grasp": None}
    out = {
        "run": run_dir.name,
        "seed": cfg.seed,
        "dof_names": list(design.names),
        "quality_fraction": float(state.rows[0]["quality_fraction"]),
        "locked": [
            int(i) for i in np.flatnonzero(np.asarray(design.motion_range) <= demotion.RANGE_TOL)
        ],
        "energy_threshold": loop.threshold_of(state, cfg),
        "variants": {},
    }
    for solution, kept in pools.items():
        if kept is None:
            continue
        for variant in demotion.UTILITY_VARIANTS:
            out["variants"][f"{solution}/{variant}"] = design_statistics(
                kept, design, variant, cfg.n_demote
            )
    return out


def study(run_dirs) -> dict:
    """:func:`original_design` of every run, pooled per variant and joint type: the mean over
    runs of each type's mean ``sigma_deg``, ``at_limit`` and ``rank``, and how often each DOF is
    among the first demoted."""
    runs = [original_design(d) for d in run_dirs]
    if not runs:
        raise ValueError("variants: no run folder given")
    names = runs[0]["dof_names"]
    locked = set(runs[0]["locked"])
    types = list(dict.fromkeys(_type(n) for n in names))
    pooled = {}
    for key in runs[0]["variants"]:
        per = [r["variants"][key] for r in runs if key in r["variants"]]
        row = {}
        for t in types:  # locked DOFs (e.g. the middle finger's abduction) are left out
            idx = [i for i, n in enumerate(names) if _type(n) == t and i not in locked]
            row[t] = {
                f: float(np.mean([np.mean([p[f][i] for i in idx]) for p in per])) if idx else None
                for f in ("sigma_deg", "at_limit", "rank")
            }
            row[t]["first_demoted"] = float(
                np.mean([sum(i in p["demoted"] for i in idx) for p in per])
            )
        counts = np.zeros(len(names))
        for p in per:
            counts[p["demoted"]] += 1
        pooled[key] = {
            "n_runs": len(per),
            "types": row,
            "demoted_share": (counts / len(per)).tolist(),
        }
    return {
        "runs": runs,
        "types": types,
        "dof_names": names,
        "quality_fraction": [r["quality_fraction"] for r in runs],
        "pooled": pooled,
    }


def markdown(s: dict) -> str:
    """The study as markdown: per variant, a row per joint type."""
    q = np.asarray(s["quality_fraction"])
    lines = [
        f"Original design, {len(s['runs'])} runs (seeds "
        + ", ".join(str(r["seed"]) for r in s["runs"])
        + f"); planned grasps below the threshold: {100 * q.mean():.1f} % "
        f"({100 * q.min():.1f}-{100 * q.max():.1f} %).",
        "",
    ]
    for key, p in s["pooled"].items():
        solution, variant = key.split("/")
        lines += [
            f"### solution = {solution}, utility = {variant}",
            "",
            "| joint type | sigma (deg) | at a limit (%) | utility rank (0 = first) "
            "| DOFs among the first demoted (of 4 per run) |",
            "|---|---|---|---|---|",
        ]
        for t in s["types"]:
            r = p["types"][t]
            if r["sigma_deg"] is None:
                continue
            lines.append(
                f"| {t} | {r['sigma_deg']:.1f} | {100 * r['at_limit']:.1f} | {r['rank']:.1f} "
                f"| {r['first_demoted']:.1f} |"
            )
        first = sorted(
            (i for i, v in enumerate(p["demoted_share"]) if v > 0),
            key=lambda i: -p["demoted_share"][i],
        )
        lines += [
            "",
            "First demoted (share of runs): "
            + ", ".join(f"{s['dof_names'][i]} {100 * p['demoted_share'][i]:.0f} %" for i in first),
            "",
        ]
    return "\n".join(lines)


def write(s: dict, out_dir) -> tuple[Path, Path]:
    """``variants.md`` and ``variants.json`` (the study, with every run's per-DOF values)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / "variants.md", out / "variants.json"
    atomic_write(md, "# The first demotion under modelling variants\n\n" + markdown(s))
    atomic_write(js, json.dumps(s, indent=1, default=json_default))
    return md, js


__all__ = [
    "LIMIT_DEG",
    "SOLUTIONS",
    "design_statistics",
    "markdown",
    "original_design",
    "study",
    "write",
]
