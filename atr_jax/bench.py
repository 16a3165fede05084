"""Kernel benchmarks: ``atr-jax bench energy|anneal|quality|autograsp|all``.

Compilation is timed apart (``jit(...).lower(...).compile()``), then the compiled call is run
until at least ``min_seconds`` have passed (``block_until_ready``). Each row is a dict with at
least ``name``, ``batch``, the rate (``evals_per_s``, ``iterations_per_s`` or ``grasps_per_s``)
and ``device``; ``--json`` prints one JSON object per line.
"""

from __future__ import annotations

import json
import time

import jax
import numpy as np

GRASPIT_REFERENCE = {
    "anneal iterations/s (one chain)": 1_000,
    "energy evaluations/s": "5.5-7.6e3",
    "epsilon grasps/s (qhull)": "45-82",
    "125,000-iteration plan": "122 s",
}


def device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{d.device_kind}"


def _time(compiled, args, min_seconds: float = 1.0, max_reps: int = 1000) -> float:
    jax.block_until_ready(compiled(*args))
    reps, t0 = 0, time.perf_counter()
    while True:
        jax.block_until_ready(compiled(*args))
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= min_seconds or reps >= max_reps:
            return dt / reps


def _scene(object_name: str):
    from atr_jax import objects, scene

    return scene.compile_scene(None, objects.load(object_name), mjx=False).scene


def _states(design, n: int, seed: int = 0):
    from atr_jax import anneal

    space = anneal.search_space(design)
    keys = jax.random.split(jax.random.key(seed), n)
    return jax.vmap(lambda k: anneal.initial_state(k, space, "random"))(keys)


def bench_energy(batches=(256, 4096, 65536), object_name="two_liter_bottle", min_seconds=1.0):
    """Contact energy + legality evaluations per second."""
    from atr_jax import evaluate, hand

    sc, design = _scene(object_name), hand.paper_hand()
    fn = jax.jit(jax.vmap(evaluate.state_energy, in_axes=(None, None, None, 0)))
    rows = []
    for b in batches:
        x = _states(design, b)
        t0 = time.perf_counter()
        compiled = fn.lower(sc, design.lower, design.upper, x).compile()
        compile_s = time.perf_counter() - t0
        dt = _time(compiled, (sc, design.lower, design.upper, x), min_seconds)
        rows.append(
            {
                "name": "energy",
                "batch": b,
                "evals_per_s": b / dt,
                "seconds": dt,
                "compile_s": compile_s,
                "device": device_name(),
                "object": object_name,
            }
        )
    return rows


def bench_anneal(batches=(64, 1024), steps=1000, object_name="two_liter_bottle"):
    """GraspIt-schedule annealing iterations per second (all chains together and per chain)."""
    from atr_jax import anneal, evaluate, hand

    sc, design = _scene(object_name), hand.paper_hand()
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    space = anneal.search_space(design)
    rows = []
    for b in batches:
        t0 = time.perf_counter()
        jax.block_until_ready(
            anneal.plan(jax.random.key(0), fn, space, b, steps, init="random_legal").best_energy
        )
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = anneal.plan(jax.random.key(1), fn, space, b, steps, init="random_legal")
        jax.block_until_ready(res.best_energy)
        dt = time.perf_counter() - t0
        rows.append(
            {
                "name": "anneal",
                "batch": b,
                "steps": steps,
                "iterations_per_s": b * steps / dt,
                "legal_rate": float(np.mean(np.asarray(res.legal_rate))),
                "seconds": dt,
                "compile_s": max(first - dt, 0.0),
                "device": device_name(),
                "median_best_energy": float(np.median(np.asarray(res.best_energy))),
            }
        )
    return rows


def bench_autograsp(batches=(64, 512), object_name="two_liter_bottle", steps=300):
    """Autograsp + epsilon of planned preshapes, grasps per second."""
    from atr_jax import anneal, autograsp, evaluate, hand

    sc, design = _scene(object_name), hand.paper_hand()
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    space = anneal.search_space(design)
    plan = anneal.plan(jax.random.key(0), fn, space, max(batches), steps, init="random_legal")
    rows = []
    params = autograsp.AutograspParams()
    for b in batches:
        x = plan.best_x[:b]
        t0 = time.perf_counter()
        compiled = evaluate.grasp_and_score.lower(
            sc, x, design.lower, design.upper, params
        ).compile()
        compile_s = time.perf_counter() - t0
        dt = _time(compiled, (sc, x, design.lower, design.upper, params), 0.5, 5)
        rows.append(
            {
                "name": "autograsp",
                "batch": b,
                "grasps_per_s": b / dt,
                "seconds": dt,
                "compile_s": compile_s,
                "device": device_name(),
            }
        )
    return rows


def bench_quality_rows(batches=(1024, 4096)):
    from atr_jax import quality

    return quality.bench_quality(batch_sizes=batches)


def run(
    what: str, batches=None, json_lines: bool = False, object_name="two_liter_bottle", steps=None
):
    rows = []
    kw = {} if batches is None else {"batches": tuple(batches)}
    if what in ("energy", "all"):
        rows += _emit(bench_energy(object_name=object_name, **kw), json_lines)
    if what in ("anneal", "all"):
        rows += _emit(bench_anneal(object_name=object_name, steps=steps or 1000, **kw), json_lines)
    if what in ("autograsp", "all"):
        rows += _emit(bench_autograsp(object_name=object_name, **kw), json_lines)
    if what in ("quality", "all"):
        rows += _emit(bench_quality_rows(**kw), json_lines)
    return rows


def _emit(rows, json_lines):
    if json_lines:
        for r in rows:
            print(json.dumps(r), flush=True)
    return rows


def format_table(rows) -> str:
    """A plain-text table of benchmark rows."""
    cols = [
        "name",
        "batch",
        "evals_per_s",
        "iterations_per_s",
        "grasps_per_s",
        "compile_s",
        "device",
    ]
    cols = [c for c in cols if any(c in r for r in rows)]

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    table = [cols] + [[fmt(r.get(c, "")) for c in cols] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(cols))]
    lines = ["  ".join(cell.rjust(w) for cell, w in zip(row, widths, strict=True)) for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


__all__ = ["bench_energy", "bench_anneal", "bench_autograsp", "run", "format_table"]
