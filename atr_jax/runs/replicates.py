"""A sweep's replicates through the one ATR loop, planned as one batched program per turn.

Every replicate (a seed and settings, a whole :func:`atr_jax.runs.driver.run`) has its own design and
its own checkpoint state: it is one :class:`atr_jax.runs.driver.Replica` of the loop
:func:`atr_jax.runs.driver.drive`, whose planning of a turn is :func:`plan_batched`. Each turn is one
ATR iteration of every live replicate:

1. **Plan** every (replicate, object) *entry* in one program
   (:func:`atr_jax.grasp.evaluate.evaluate`: the replicate axis folded into the object-batched
   mode's object axis). Entry (r, o) has object o's scene, replicate r's joint limits (its
   current design) and threshold, and the key :func:`atr_jax.runs.driver.run` would use:
   ``fold_in(fold_in(prng_key(seed_r), i_r), stream_index(o))`` with ``i_r`` the replicate's
   own iteration. A chain's result depends only on its key, space and scene, so every entry
   gets the chains of the single run.
2. **Grasp, score, rank** each live entry (the same per-object stage as a single run).
3. **Record, stop, demote** per replicate on the host with the single run's own step
   (:func:`atr_jax.runs.driver.advance`: the report row, the hold check, and the loop's transitions
   :func:`~atr_jax.atr.loop.record` and :func:`~atr_jax.atr.loop.conclude`), with the replicate's own
   ``energy_threshold``, ``min_fraction``, ``n_demote``, ``utility_variant``,
   ``max_iterations``, ``solution`` and hold settings; then its checkpoint is saved.

A replicate that stops is *masked*: its final outputs are written at once (exactly what
``atr-jax run`` writes), its design is frozen, and its entries keep their slots in the
planning program (static shapes: no recompilation) with their results thrown away before the
grasp stage. So nothing of the masked work reaches its folder, and replicate (seed s,
settings x) ends with the report of ``atr-jax run --seed s`` with settings x alone
(``tests/test_replicates.py``).

Resume: each replicate resumes from its own checkpoint (they may be at different iterations);
replicates whose checkpoint says they stopped only get their final outputs written. The time
limit pauses at an iteration boundary of the batched loop, every checkpoint written.

The batched loop needs one planning program for all replicates: :func:`batch_reason` says
why it cannot apply (settings that change the program differ between replicates, several
processes, too many chains in one program); the sweep then runs them one after another.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp

from atr_jax.atr import checkpoint, config
from atr_jax.grasp import evaluate
from atr_jax.model import objects
from atr_jax.runs import driver
from atr_jax.util import fileio


def batch_reason(configs: list[config.RunConfig]) -> str | None:
    """Why these replicates' configs cannot run as one batched loop (None: they can)."""
    if not configs:
        return "no replicate"
    if jax.process_count() > 1:
        return "a multi-process run (the batched loop keeps every replicate's state on one process)"
    first = config.flat_dict(configs[0].to_dict())
    differ = sorted(
        {
            k
            for c in configs[1:]
            for k, v in config.flat_dict(c.to_dict()).items()
            if k not in config.PER_REPLICATE and v != first.get(k)
        }
    )
    if differ:
        return (
            f"the replicates differ in {', '.join(differ)} (one planning program needs them equal)"
        )
    if len({isinstance(o, str) for o in configs[0].objects}) > 1:  # fields of two kinds
        return "built-in and mesh objects (their distance fields cannot share one program)"
    if any(c.threshold_quantile is not None for c in configs):
        return "a quantile energy threshold (it plans iteration 0 twice: once to resolve it)"
    c = configs[0]
    return config.chains_problem(len(configs) * len(c.objects) * c.n_chains)


def _started(sub: Path) -> bool:
    return sub.is_dir() and any(not fileio.is_scratch(p.name) for p in sub.iterdir())


def run(reps: list, out_dir, options, on_done: Callable | None = None) -> dict:
    """Run the replicates ``reps`` (each with ``name`` and ``config``, e.g.
    :class:`atr_jax.runs.sweep.Replicate`) as one batched ATR loop into ``out_dir/<name>`` (see the
    module docstring). ``options``: ``progress``, ``mesh``, ``log`` and ``time_limit`` as
    :class:`atr_jax.runs.sweep.SweepOptions` (a replicate folder that holds anything is resumed).
    ``on_done(name, report)`` is called as each replicate finishes (its outputs written).

    Returns ``{"reports": {name: report of the finished ones}, "paused": bool}``. Raises
    ``ValueError`` when :func:`batch_reason` gives a reason, and as :func:`atr.run` does (a
    folder in use, a bad checkpoint, a mesh that cannot work, the memory pre-check)."""
    reason = batch_reason([r.config for r in reps])
    if reason is not None:
        raise ValueError(f"batched replicates: {reason}")
    for r in reps:
        objects.check_entries(r.config.objects)
    out_dir = Path(out_dir)
    locks: list[fileio.DirLock] = []
    try:
        resume = {}
        for r in reps:
            sub = out_dir / r.name
            resume[r.name] = _started(sub)
            locks.append(checkpoint.claim_out_dir(sub, resume[r.name]))
        return _loop(reps, out_dir, options, resume, on_done or (lambda name, report: None))
    finally:
        for lock in locks:
            lock.release()


def _log(options, name: str) -> Callable:
    def log(msg):
        options.log(f"{name}: {msg}")

    return log


def _run_options(options) -> driver.RunOptions:
    return driver.RunOptions(
        True, options.progress, True, options.mesh, options.log, options.time_limit
    )


def _set_up(reps: list, options) -> list:
    """One set-up for all replicates (the scenes, and the memory pre-check of the batched
    program over every entry); each replicate's :class:`atr.SetUp` with its own settings."""
    cfg0 = reps[0].config
    hand, objs, scenes = driver.load_scenes(cfg0)
    design = hand.design
    n_entries = len(reps) * len(scenes)
    shared = evaluate.EvalConfig(cfg0.plan_settings(options.mesh), top_k=cfg0.top_k)
    shared = evaluate.check_memory(
        scenes * len(reps),
        jnp.broadcast_to(design.lower, (n_entries, design.lower.shape[0])),
        jnp.broadcast_to(design.upper, (n_entries, design.upper.shape[0])),
        shared,
        options.mesh,
        batch_objects=True,
    )
    setups = []
    for r in reps:
        eval_cfg = shared.replace(solution=r.config.solution)
        setup = driver.SetUp(hand, design, objs, scenes, eval_cfg, None)
        setups.append(driver.with_threshold(setup, r.config, float(r.config.energy_threshold)))
    return setups


def _replicas(reps: list, out_dir: Path, options, resume: dict, t_start: float) -> list:
    """Every replicate's :class:`atr_jax.runs.driver.Replica`: its verified resumed state (or a new
    one) after the shared set-up, whose time is split evenly."""
    saved = {
        r.name: checkpoint.resume_state(
            out_dir / r.name, r.config, resume[r.name], _log(options, r.name)
        )
        for r in reps
    }
    driver.STATUS.update(stage="set-up (objects, distance grids, compiling the batched programs)")
    setups = _set_up(reps, options)
    share = (time.perf_counter() - t_start) / len(reps)  # the set-up, split evenly
    return [
        driver.start(r.config, out_dir / r.name, setup, saved[r.name], share, _log(options, r.name))
        for r, setup in zip(reps, setups, strict=True)
    ]


def plan_batched(replicas: list, opts) -> list:
    """One batched planning program over every (replicate, object) entry; the grasp stage of
    the live ones. Per replica ``(results, seconds)`` (its share of the turn: the sum of its
    objects' stage timings), None for a masked one."""
    keys, scenes, lowers, uppers, cfgs = [], [], [], [], []
    for s in replicas:
        n_obj = len(s.setup.scenes)
        key = s.key()
        keys += [jax.random.fold_in(key, objects.stream_index(o)) for o in s.config.objects]
        scenes += s.setup.scenes
        lowers += [s.design.lower] * n_obj
        uppers += [s.design.upper] * n_obj
        cfgs += [s.setup.eval_config if s.live else None] * n_obj
    flat = evaluate.evaluate(keys, scenes, lowers, uppers, cfgs, mesh=opts.mesh)
    out, start = [], 0
    for s in replicas:
        n_obj = len(s.setup.scenes)
        res = flat[start : start + n_obj]
        out.append((res, sum(sum(r.timings.values()) for r in res)) if s.live else None)
        start += n_obj
    return out


def _loop(reps: list, out_dir: Path, options, resume: dict, on_done: Callable) -> dict:
    """The replicates through the one ATR loop (:func:`atr_jax.runs.driver.drive`), planned together."""
    t_start = time.perf_counter()
    driver.STATUS.update(out=str(out_dir), stage="checking the replicates' folders", done=0)
    replicas = _replicas(reps, out_dir, options, resume, t_start)
    opts = _run_options(options)
    reports, paused = driver.drive(replicas, plan_batched, opts, t_start, on_done)
    done = {name: rep for name, rep in reports.items() if not rep["paused"]}
    return {"reports": done, "paused": paused}


__all__ = ["batch_reason", "plan_batched", "run"]
