"""Designs of a recorded run re-planned in one process, their planning times on one machine.

A run's rows may have been planned on different machines (a resumed run), so their seconds do
not compare. :func:`bench_designs` re-plans the chosen designs of a run folder with the run's
own config, keys and resolved threshold after one shared set-up (the programs are compiled
before the first design is timed), and reports for each its planning seconds, its planning
effort as survival data (:mod:`atr_jax.planning.survival`) and whether its planned energies reproduce
the recorded ones; :func:`ratio_table` gives each design's wall-time ratio to the first.
``atr-jax bench designs RUN_DIR --iterations 0,K``.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from atr_jax.atr import checkpoint, config, loop
from atr_jax.runs import driver
from atr_jax.util import provenance


def parse_iterations(text: str, n_rows: int) -> tuple[int, ...]:
    """``"0,5"`` -> ``(0, 5)``: distinct design indices of a run with ``n_rows`` designs."""
    try:
        its = tuple(int(t) for t in str(text).split(","))
    except ValueError:
        raise ValueError(f"--iterations: expected design indices like 0,5, got {text!r}") from None
    bad = [i for i in its if not 0 <= i < n_rows]
    if bad or len(set(its)) != len(its) or len(its) < 1:
        raise ValueError(
            f"--iterations: {text!r}: expected distinct indices in 0..{n_rows - 1} (the run's designs)"
        )
    return its


def bench_designs(run_dir, iterations: str, repeats: int = 2, log=print) -> list[dict]:
    """Re-plan the designs ``iterations`` (``"0,K"``) of the run in ``run_dir``, ``repeats``
    rounds over all of them (interleaved, so drifts of the machine hit every design alike; the
    first call of a program carries one-time costs); one row per design: ``iteration``,
    ``planning_s`` (the least over the rounds of the planner's seconds, as a run reports them),
    ``wall_s`` (planning, grasping and ranking), ``same_energies`` (the planned energies equal
    the checkpoint's: same machine kind, planner and code), the survival statistics, and
    ``ratio`` (planning seconds over the first design's)."""
    run_dir = Path(run_dir)
    path = run_dir / checkpoint.CHECKPOINT
    if not path.is_file():
        raise ValueError(f"bench designs: no {checkpoint.CHECKPOINT} in {str(run_dir)!r}")
    saved, state = checkpoint.read(path, require_hash=False)
    cfg = checkpoint.saved_config(saved).validate()
    its = parse_iterations(iterations, state.n_done)
    if not (isinstance(repeats, int) and 1 <= repeats <= 100):
        raise ValueError(f"--repeats: expected an integer in 1..100, got {repeats!r}")
    t0 = time.perf_counter()
    setup = driver.set_up(cfg)
    setup = driver.with_threshold(setup, cfg, loop.threshold_of(state, cfg))
    log(f"set-up {time.perf_counter() - t0:.1f} s (compiled before timing)")
    base = cfg.hand_design()
    key = config.prng_key(cfg.seed)
    best: dict[int, tuple] = {}
    for round_ in range(repeats):
        for i in its:
            design = checkpoint.design_at(state.rows[i], base)
            t = time.perf_counter()
            results = driver.plan_and_rank(jax.random.fold_in(key, i), design, setup, cfg)
            wall = time.perf_counter() - t
            plan_s = float(sum(r.timings["plan"] for r in results))
            if i not in best or plan_s < best[i][0]:
                best[i] = (plan_s, wall, results)
            log(f"round {round_ + 1}, design {i}: planning {plan_s:.1f} s")
    rows = []
    for i in its:
        plan_s, wall, results = best[i]
        energies = np.concatenate([r.energies for r in results]).astype(np.float32)
        recorded = np.asarray(state.energies[str(i)], np.float32)
        surv = loop.survival_of(loop.chain_records(results), max(cfg.n_iterations, 1))
        rows.append(
            {
                "iteration": i,
                "planning_s": plan_s,
                "wall_s": wall,
                "same_energies": bool(np.array_equal(energies, recorded)),
                "recorded_planning_s": float(state.rows[i]["planning_seconds"]),
                "recorded_machine": state.rows[i].get("machine"),
                **{
                    k: surv[k]
                    for k in ("reached_share", "median_steps", "draws_per_legal_iteration")
                },
            }
        )
    for r in rows:
        r["ratio"] = r["planning_s"] / rows[0]["planning_s"] if rows[0]["planning_s"] > 0 else None
        r["machine"] = provenance.machine_label()
        r["planner"] = setup.eval_config.plan.planner
        r["repeats"] = repeats
    return rows


def ratio_table(rows: list[dict]) -> str:
    """The rows of :func:`bench_designs` as a markdown table."""
    lines = [
        f"Re-planned on {rows[0]['machine']} with the {rows[0]['planner']} planner "
        f"(least of {rows[0]['repeats']} interleaved rounds).",
        "",
        "| design | planning (s) | ratio to design "
        f"{rows[0]['iteration']} | reached % | median steps (KM) | draws per legal iteration "
        "| energies as recorded | recorded planning (s) on |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        med = "n/a" if r["median_steps"] is None else f"{r['median_steps']:.0f}"
        draws = r["draws_per_legal_iteration"]
        lines.append(
            f"| {r['iteration']} | {r['planning_s']:.2f} | {r['ratio']:.3f} "
            f"| {100 * r['reached_share']:.1f} | {med} | {'n/a' if draws is None else f'{draws:.2f}'} "
            f"| {'yes' if r['same_energies'] else 'no'} "
            f"| {r['recorded_planning_s']:.2f} on {r['recorded_machine'] or 'not recorded'} |"
        )
    return "\n".join(lines)


__all__ = ["bench_designs", "parse_iterations", "ratio_table"]
