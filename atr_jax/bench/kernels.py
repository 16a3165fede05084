"""Kernel benchmarks: ``atr-jax bench energy|anneal|quality|autograsp|hold|all``.

Compilation is timed apart (``jit(...).lower(...).compile()``), then the compiled call is run
until at least ``min_seconds`` have passed (``block_until_ready``). Each row is a dict with at
least ``name``, ``batch``, the rate (``evals_per_s``, ``iterations_per_s`` or ``grasps_per_s``)
and ``device``; ``--json`` prints one JSON object per line.
"""

from __future__ import annotations

import functools
import json
import math
import time

import jax
import numpy as np

from atr_jax.grasp import quality
from atr_jax.util import provenance


def _time(compiled, args, min_seconds: float = 1.0, max_reps: int = 1000) -> float:
    jax.block_until_ready(compiled(*args))
    reps, t0 = 0, time.perf_counter()
    while True:
        jax.block_until_ready(compiled(*args))
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= min_seconds or reps >= max_reps:
            return dt / reps


def scene_of(object_name: str):
    """The collision scene of one object and the paper's hand (no MJX model)."""
    from atr_jax.model import objects, scene

    return scene.compile_scene(None, objects.load(object_name)).scene


def _states(design, n: int, seed: int = 0):
    from atr_jax.planning import anneal

    space = anneal.search_space(design)
    keys = jax.random.split(jax.random.key(seed), n)
    return jax.vmap(lambda k: anneal.initial_state(k, space, "random"))(keys)


ENERGY_KERNELS = ("xla", "native-full", "native")


def _energy_kernel(kernel: str):
    """``state_energy(scene, lower, upper, x)`` of a kernel name: ``xla`` (the JAX kernel),
    ``native-full`` (the native kernel computing every state's energy, XLA's work) or
    ``native`` (tests in order of cost, the energy of legal states only: the planner's use)."""
    from atr_jax.grasp import evaluate
    from atr_jax.planning import native

    if kernel == "xla":
        return evaluate.state_energy
    if kernel == "native-full":
        return functools.partial(native.state_energy, always=True)
    if kernel == "native":
        return native.state_energy
    raise ValueError(f"bench: kernel must be one of {ENERGY_KERNELS}, got {kernel!r}")


def _kernels(kernels, name: str) -> tuple[list[str], list[dict]]:
    """The kernels that can run here, and an error row (bench ``name``) for each native one
    that cannot."""
    from atr_jax.planning import native

    why = None if all(k == "xla" for k in kernels) else native.why_unavailable()
    ok = [k for k in kernels if k == "xla" or why is None]
    skipped = [
        {"name": name, "kernel": k, "error": why, "device": provenance.device_name()}
        for k in kernels
        if k not in ok
    ]
    return ok, skipped


def bench_energy(
    batches=(256, 4096, 65536),
    object_name="two_liter_bottle",
    min_seconds=1.0,
    kernels=ENERGY_KERNELS,
):
    """Contact energy + legality evaluations per second of each kernel on the same random
    states (the paper hand), with the native kernels' agreement with XLA's (legality
    mismatches, largest relative energy difference)."""
    from atr_jax.model import hand

    sc, design = scene_of(object_name), hand.paper_hand()
    run_kernels, rows = _kernels(kernels, "energy")
    for b in batches:
        x = _states(design, b)
        ref = None
        for k in run_kernels:
            fn = jax.jit(jax.vmap(_energy_kernel(k), in_axes=(None, None, None, 0)))
            t0 = time.perf_counter()
            compiled = fn.lower(sc, design.lower, design.upper, x).compile()
            compile_s = time.perf_counter() - t0
            args = (sc, design.lower, design.upper, x)
            dt = _time(compiled, args, min_seconds)
            row = {
                "name": "energy",
                "kernel": k,
                "batch": b,
                "evals_per_s": b / dt,
                "seconds": dt,
                "compile_s": compile_s,
                "device": provenance.device_name(),
                "object": object_name,
            }
            e, legal = (np.asarray(a) for a in compiled(*args))
            if k == "xla":
                ref = (e, legal)
                row["legal_share"] = float(legal.mean())
            elif ref is not None:
                row["legal_mismatches"] = int((legal != ref[1]).sum())
                both = ref[1] & legal
                rel = np.abs(e[both] - ref[0][both]) / np.maximum(np.abs(ref[0][both]), 1.0)
                row["max_rel_energy_diff"] = float(rel.max()) if rel.size else 0.0
            rows.append(row)
    return rows


def _plan(key, fn, space, n_chains, n_steps, planner_name="xla"):
    """``n_chains`` chains of ``n_steps`` from random legal starts (:func:`atr_jax.planning.planner.plan`)."""
    from atr_jax.planning import anneal, planner

    chain = anneal.ChainSettings(
        n_steps=n_steps, init="random_legal", tries_per_turn=planner.auto_tries_per_turn()
    )
    settings = planner.PlanSettings(n_chains, chain, planner=planner_name)
    return planner.plan(key, fn, space, settings)


def bench_anneal(
    batches=(64, 1024),
    steps=1000,
    object_name="two_liter_bottle",
    kernels=("xla", "native", "fused"),
):
    """GraspIt-schedule annealing iterations per second (all chains together and per chain):
    ``xla`` (the XLA planner and energy), ``native`` (the XLA planner's loop with the native
    energy kernel, :func:`atr_jax.planning.native.energy_fn`) and ``fused`` (the fused planner: each
    chain's whole loop native, ``planner="fused"``). The same chains and keys, so the same
    draws where the kernels agree."""
    from atr_jax.grasp import evaluate
    from atr_jax.model import hand
    from atr_jax.planning import anneal, native

    sc, design = scene_of(object_name), hand.paper_hand()
    space = anneal.search_space(design)
    run_kernels, rows = _kernels(kernels, "anneal")
    for b in batches:
        for k in run_kernels:
            make = native.energy_fn if k == "native" else evaluate.energy_fn
            fn = make(sc, design.lower, design.upper)
            pl = "fused" if k == "fused" else "xla"
            t0 = time.perf_counter()
            jax.block_until_ready(_plan(jax.random.key(0), fn, space, b, steps, pl).best_energy)
            first = time.perf_counter() - t0
            t0 = time.perf_counter()
            res = _plan(jax.random.key(1), fn, space, b, steps, pl)
            jax.block_until_ready(res.best_energy)
            dt = time.perf_counter() - t0
            rows.append(
                {
                    "name": "anneal",
                    "kernel": k,
                    "batch": b,
                    "steps": steps,
                    "iterations_per_s": b * steps / dt,
                    "legal_rate": float(np.mean(np.asarray(res.legal_rate))),
                    "seconds": dt,
                    "compile_s": max(first - dt, 0.0),
                    "device": provenance.device_name(),
                    "median_best_energy": float(np.median(np.asarray(res.best_energy))),
                    "mean_draws": float(np.mean(np.asarray(res.n_draws))),
                }
            )
    return rows


def bench_autograsp(batches=(64, 512), object_name="two_liter_bottle", steps=300):
    """Autograsp + epsilon of planned preshapes, grasps per second."""
    from atr_jax.grasp import autograsp, evaluate
    from atr_jax.model import hand
    from atr_jax.planning import anneal

    sc, design = scene_of(object_name), hand.paper_hand()
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    space = anneal.search_space(design)
    plan = _plan(jax.random.key(0), fn, space, max(batches), steps)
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
                "device": provenance.device_name(),
            }
        )
    return rows


def bench_hold(batches=(16,), object_name="two_liter_bottle", steps=None, c_backend=True):
    """MJX hold check (:mod:`atr_jax.grasp.hold`) of autograsped preshapes, grasps per second (each
    grasp = settle + 6 gravity directions; ``steps`` overrides the shake steps), then (with
    ``c_backend``) the MuJoCo C backend on the same grasps, with the verdicts' agreement."""
    from atr_jax.grasp import autograsp, evaluate, hold
    from atr_jax.model import hand, objects
    from atr_jax.planning import anneal

    sc, design = scene_of(object_name), hand.paper_hand()
    obj = objects.load(object_name)
    params = hold.HoldParams() if steps is None else hold.HoldParams(shake_steps=int(steps))
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    plan = _plan(jax.random.key(0), fn, anneal.search_space(design), max(batches), 50)
    g, _ = evaluate.grasp_and_score(
        sc, plan.best_x, design.lower, design.upper, autograsp.AutograspParams()
    )
    wrist = np.concatenate([np.asarray(g.wrist_rot), np.asarray(g.wrist_pos)[:, :, None]], axis=2)
    hm = hold.hold_model(design, obj, params=params)
    sim = hold.simulator(hm, params)
    rows = []
    for b in batches:
        qpos, ctrl = hold.initial_state(hm, np.asarray(g.q)[:b], wrist[:b])
        t0 = time.perf_counter()
        jax.block_until_ready(sim(qpos, ctrl))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = jax.block_until_ready(sim(qpos, ctrl))
        dt = time.perf_counter() - t0
        rows.append(
            {
                "name": "hold",
                "backend": "mjx",
                "batch": b,
                "object": object_name,
                "grasps_per_s": b / dt,
                "sim_steps_per_s": b * 6 * (params.settle_steps + params.shake_steps) / dt,
                "seconds": dt,
                "compile_s": max(first - dt, 0.0),
                "hold_fraction": float(np.mean(np.asarray(res.holds))),
                "device": provenance.device_name(),
            }
        )
        if c_backend:  # the MuJoCo C reference on the host, same grasps and protocol
            t0 = time.perf_counter()
            ref = hold.check(
                design, obj, np.asarray(g.q)[:b], wrist[:b], params=params, backend="c"
            )
            dt = time.perf_counter() - t0
            rows.append(
                {
                    "name": "hold",
                    "backend": "c",
                    "batch": b,
                    "object": object_name,
                    "grasps_per_s": b / dt,
                    "sim_steps_per_s": b * 6 * (params.settle_steps + params.shake_steps) / dt,
                    "seconds": dt,
                    "compile_s": 0.0,
                    "hold_fraction": float(np.mean(ref["holds"])),
                    "agreement_with_mjx": float(np.mean(ref["holds"] == np.asarray(res.holds))),
                    "device": "cpu (MuJoCo C, one thread)",
                }
            )
    return rows


def bench_quality(
    batch_sizes: tuple[int, ...] = (1024, 4096),
    k: int = 64,
    kind: str = "cylinder",
    n_qhull: int = 100,
    repeats: int = 3,
    seed: int = 0,
    **eps_kwargs,
) -> list[dict]:
    """Time epsilon (:func:`atr_jax.grasp.evaluate.epsilons`, the batch of
    :func:`atr_jax.grasp.quality.epsilon`) against scipy's qhull on the same wrench sets.

    Compilation is timed apart (``lower().compile()``), execution is the best of ``repeats``
    runs with ``block_until_ready``. qhull runs on the first ``n_qhull`` sets of each batch only (one
    set at a time on the host, far slower than a batch), which also gives the accuracy
    columns.

    Args:
      batch_sizes: batches to time.
      k: wrenches per set.
      kind: wrench sets, see :func:`atr_jax.grasp.quality.random_wrench_sets`.
      n_qhull: sets per batch timed with qhull (0 to skip).
      repeats: timed executions per batch.
      seed: PRNG seed.
      **eps_kwargs: static options forwarded to :func:`atr_jax.grasp.evaluate.epsilons` (``chunk``)
        and :func:`atr_jax.grasp.quality.epsilon`.

    Returns:
      One dict per (method, batch): ``name`` ("epsilon" or "qhull"), ``batch``, ``k``,
      ``kind``, ``grasps_per_s``, ``compile_s`` (epsilon), ``max_rel_err_inside`` (epsilon,
      against qhull), ``device``.
    """
    from atr_jax.grasp import evaluate

    device = str(jax.devices()[0].device_kind)
    rows = []
    for batch in batch_sizes:
        w, m = quality.random_wrench_sets(jax.random.key(seed), batch, k, kind)
        fn = jax.jit(functools.partial(evaluate.epsilons, **eps_kwargs))
        t0 = time.perf_counter()
        compiled = fn.lower(w, m).compile()
        compile_s = time.perf_counter() - t0
        eps = compiled(w, m).block_until_ready()
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            compiled(w, m).block_until_ready()
            best = min(best, time.perf_counter() - t0)
        row = dict(
            name="epsilon",
            batch=batch,
            k=k,
            kind=kind,
            grasps_per_s=batch / best,
            compile_s=compile_s,
            device=device,
        )
        if n_qhull:
            wn, mn, en = np.asarray(w, np.float64), np.asarray(m), np.asarray(eps, np.float64)
            n = min(n_qhull, batch)
            t0 = time.perf_counter()
            ref = np.array([quality.qhull_epsilon(wn[i][mn[i]]) for i in range(n)])
            dt = time.perf_counter() - t0
            inside = np.isfinite(ref) & (ref > 1e-3)
            rel = np.abs(en[:n] - ref) / np.abs(ref)
            row["max_rel_err_inside"] = float(np.max(rel[inside])) if inside.any() else math.nan
            rows.append(row)
            rows.append(
                dict(
                    name="qhull", batch=n, k=k, kind=kind, grasps_per_s=n / dt, device="cpu (scipy)"
                )
            )
        else:
            rows.append(row)
    return rows


def bench_quality_rows(batches=(1024, 4096)):
    return bench_quality(batch_sizes=batches)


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
    if what == "hold":  # not in "all": MJX compiles for minutes on a CPU
        rows += _emit(bench_hold(object_name=object_name, steps=steps, **kw), json_lines)
    return rows


def _emit(rows, json_lines):
    if json_lines:
        for r in rows:
            print(json.dumps(r), flush=True)
    return rows


def error_row(name: str, exc: BaseException, **fields) -> dict:
    msg = str(exc).strip().splitlines()
    return {
        "name": name,
        **fields,
        "error": f"{type(exc).__name__}: {msg[0][:300] if msg else ''}".strip(),
        "device": provenance.device_name(),
    }


def per_batch(name: str, fn, batches, **kw) -> list[dict]:
    """``fn(batches=(b,), **kw)`` for each batch; a failing batch becomes an error row."""
    rows = []
    for b in batches:
        try:
            rows += fn(batches=(b,), **kw)
        except Exception as e:  # noqa: BLE001 - recorded, the suite goes on
            rows.append(error_row(name, e, batch=int(b)))
    return rows


__all__ = [
    "bench_anneal",
    "bench_autograsp",
    "bench_energy",
    "bench_hold",
    "bench_quality",
    "bench_quality_rows",
    "error_row",
    "per_batch",
    "run",
    "scene_of",
]
