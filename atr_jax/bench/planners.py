"""The three searches at equal budgets: ``atr-jax bench planners`` (table, ``--json``, a PNG).

For each hand (the paper's and a user MJCF hand, by default the example three-finger
gripper), each search (``anneal``, ``anneal+refine``, ``refine``: :data:`atr_jax.planning.planner.SEARCHES`)
and each budget of steps per chain, :func:`bench_planners` plans ``n_chains`` chains on one
object with the same keys and reports the best contact energy reached (the lowest and the
median over the chains, the planner's grid field, GraspIt's mm units), the share of chains
below the hand's threshold, the mean energy evaluations per chain (every annealing try and
gradient step, each descent's start draws and re-check) and the wall time of the planning
call, compiled beforehand (a first call of the same program). Annealing runs on the fused
planner where the native kernel builds (what ``planner = "auto"`` takes on a CPU; also on the
XLA one with ``xla_anneal``); the gradient steps are XLA programs. :func:`write_figure` draws best energy
against wall time and against evaluations.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from atr_jax.grasp import evaluate
from atr_jax.planning import anneal, native, planner, refine
from atr_jax.util import provenance

ROOT = Path(__file__).resolve().parents[2]
GRIPPER = ROOT / "examples" / "gripper" / "gripper.toml"
# the hands' thresholds: the cpu preset's for the paper hand, the example's for the gripper
THRESHOLDS = {"paper": 38.0, "gripper": 45.0}


def hand_scene(hand: str, object_name: str):
    """``(design, scene)`` of ``hand`` (``"paper"`` or ``"gripper"``) around a built-in object."""
    from atr_jax.atr import config
    from atr_jax.model import hand_model, objects, scene

    spec = None if hand == "paper" else config.load(GRIPPER).hand
    if hand not in THRESHOLDS:
        raise ValueError(f"bench planners: hand must be one of {tuple(THRESHOLDS)}, got {hand!r}")
    model = hand_model.load(spec)
    sc = scene.compile_scene(model.design, objects.load(object_name), model).scene
    return model.design, sc


def _variants(xla_anneal: bool) -> list[tuple[str, str]]:
    """``(search, planner)`` pairs to run here: annealing on the fused planner where it builds
    (and on the XLA one with ``xla_anneal`` or where it does not)."""
    anneal_planners = ["fused"] if native.available() else []
    if xla_anneal or not anneal_planners:
        anneal_planners.append("xla")
    return [
        *[("anneal", p) for p in anneal_planners],
        ("anneal+refine", anneal_planners[0]),
        ("refine", "xla"),
    ]


def bench_planners(
    budgets=(400, 1600),
    n_chains: int = 16,
    object_name: str = "two_liter_bottle",
    hands=("paper", "gripper"),
    refine_steps: int = 100,
    seed: int = 0,
    xla_anneal: bool = False,
    log=print,
) -> list[dict]:
    """One row per (hand, search, planner, budget); see the module docstring."""
    rows = []
    for hand in hands:
        design, sc = hand_scene(hand, object_name)
        space = anneal.search_space(design)
        fn = evaluate.energy_fn(sc, design.lower, design.upper)
        ofn = refine.objective_fn(sc, design.lower, design.upper)
        threshold = THRESHOLDS[hand]
        for budget in budgets:
            for search, kind in _variants(xla_anneal):
                settings = planner.PlanSettings(
                    n_chains=n_chains,
                    chain=anneal.ChainSettings(n_steps=int(budget), init="random_legal"),
                    threshold=threshold,
                    planner=kind,
                    search=search,
                    refine=refine.RefineSettings(n_steps=min(refine_steps, int(budget) // 2)),
                )
                key = jax.random.key(seed)
                t0 = time.perf_counter()
                jax.block_until_ready(
                    planner.plan(jax.random.fold_in(key, 1), fn, space, settings, objective_fn=ofn)
                )
                first = time.perf_counter() - t0
                t0 = time.perf_counter()
                res = planner.plan(key, fn, space, settings, objective_fn=ofn)
                jax.block_until_ready(res.best_energy)
                wall = time.perf_counter() - t0
                e = np.asarray(res.best_energy, np.float64)
                row = {
                    "hand": hand,
                    "search": search,
                    "planner": kind,
                    "budget": int(budget),
                    "chains": n_chains,
                    "best_energy": float(e.min()),
                    "median_best_energy": float(np.median(e)),
                    "below_threshold": float(np.mean(e < threshold)),
                    "threshold": threshold,
                    "evaluations": float(np.mean(np.asarray(res.n_draws))),
                    "wall_s": wall,
                    "compile_s": max(first - wall, 0.0),
                    "device": provenance.device_name(),
                }
                log(
                    f"{hand} {search} ({kind}) {budget}: best {row['best_energy']:.1f}, "
                    f"median {row['median_best_energy']:.1f}, {wall:.2f} s"
                )
                rows.append(row)
    return rows


COLUMNS = (
    ("hand", "hand", "s"),
    ("search", "search", "s"),
    ("planner", "planner", "s"),
    ("budget", "steps", "d"),
    ("best_energy", "best energy", ".1f"),
    ("median_best_energy", "median best", ".1f"),
    ("below_threshold", "share < threshold", ".0%"),
    ("evaluations", "evaluations / chain", ".0f"),
    ("wall_s", "wall s", ".2f"),
)


def planners_table(rows: list[dict]) -> str:
    """The rows of :func:`bench_planners` as a markdown table."""
    head = "| " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "| " + " | ".join("---" for _ in COLUMNS) + " |"
    body = [
        "| " + " | ".join(format(r[k], f) for k, _, f in COLUMNS) + " |"
        for r in rows
        if "error" not in r
    ]
    return "\n".join([head, sep, *body])


def write_figure(rows: list[dict], path) -> Path:
    """Median best energy against wall time and against evaluations per chain, one line per
    (hand, search, planner), to a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=False)
    styles = {"paper": "-", "gripper": "--"}
    colours = {"anneal": "C0", "anneal+refine": "C2", "refine": "C3"}
    keys = sorted({(r["hand"], r["search"], r["planner"]) for r in rows})
    for hand, search, kind in keys:
        pts = sorted(
            (r for r in rows if (r["hand"], r["search"], r["planner"]) == (hand, search, kind)),
            key=lambda r: r["budget"],
        )
        label = f"{hand}: {search} ({kind})"
        marker = "o" if kind == "fused" or search == "refine" else "s"
        style = dict(ls=styles.get(hand, "-"), color=colours[search], marker=marker, ms=4)
        y = [r["median_best_energy"] for r in pts]
        axes[0].plot([r["wall_s"] for r in pts], y, label=label, **style)
        axes[1].plot([r["evaluations"] for r in pts], y, label=label, **style)
    axes[0].set_xlabel("wall time of the planning call (s)")
    axes[1].set_xlabel("energy evaluations per chain")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_ylabel("median best contact energy")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


__all__ = ["THRESHOLDS", "bench_planners", "hand_scene", "planners_table", "write_figure"]
