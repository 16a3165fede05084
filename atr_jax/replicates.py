"""A sweep's replicates as ONE batched ATR loop.

Every replicate (a seed and settings, a whole :func:`atr_jax.atr.run`) has its own design and
its own checkpoint state. Each turn of :func:`run` is one ATR iteration of every replicate:

1. **Plan** every (replicate, object) *entry* in one program
   (:func:`atr_jax.evaluate.evaluate_entries`: the replicate axis folded into the object-batched
   mode's object axis). Entry (r, o) has object o's scene, replicate r's joint limits (its
   current design) and threshold, and the key :func:`atr_jax.atr.run` would use:
   ``fold_in(fold_in(prng_key(seed_r), i_r), stream_index(o))`` with ``i_r`` the replicate's
   own iteration. A chain's result depends only on its key, space and scene, so every entry
   gets the chains of the single run.
2. **Grasp, score, rank** each live entry (the same per-object stage as a single run).
3. **Record, stop, demote** per replicate on the host with the single run's own step
   (:func:`atr_jax.atr._advance`: the report row, the hold check, :func:`~atr_jax.checkpoint.record`,
   the stopping rule, :func:`~atr_jax.checkpoint.next_design`), with the replicate's own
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

from atr_jax import atr, checkpoint, evaluate, fileio, objects, outputs
from atr_jax import config as config_lib

# Config fields that may differ between the replicates of one batched loop: the seed, and
# settings applied on the host per replicate (or traced per entry: the energy threshold).
PER_REPLICATE = (
    "seed",
    "energy_threshold",
    "min_fraction",
    "n_demote",
    "utility_variant",
    "max_iterations",
    "solution",
    "hold_check",
    "hold_settle_steps",
    "hold_shake_steps",
    "hold_max_displacement",
    "hold_max_rotation_deg",
    "hold_prune",
    "hold_backend",
)


def batch_reason(configs: list[config_lib.RunConfig]) -> str | None:
    """Why these replicates' configs cannot run as one batched loop (None: they can)."""
    if not configs:
        return "no replicate"
    if jax.process_count() > 1:
        return "a multi-process run (the batched loop keeps every replicate's state on one process)"
    first = configs[0].to_dict()
    differ = sorted(
        {
            k
            for c in configs[1:]
            for k, v in c.to_dict().items()
            if k not in PER_REPLICATE and v != first.get(k)
        }
    )
    if differ:
        return (
            f"the replicates differ in {', '.join(differ)} (one planning program needs them equal)"
        )
    if any(c.threshold_quantile is not None for c in configs):
        return "a quantile energy threshold (it plans iteration 0 twice: once to resolve it)"
    c = configs[0]
    n = len(configs) * len(c.objects) * c.n_chains
    if n > config_lib.MAX_CHAINS:
        return f"{n} chains in one planning program, more than {config_lib.MAX_CHAINS}"
    return None


class _Slot:
    """One replicate of the batched loop: its folder, config, per-replicate set-up, state and
    current design."""

    def __init__(self, rep, sub: Path, setup, state: dict):
        self.name, self.config, self.sub = rep.name, rep.config, sub
        self.setup, self.state = setup, state
        self.design = checkpoint.state_design(state, setup.design.names)

    @property
    def live(self) -> bool:
        return self.state["stopped_because"] is None

    def keys(self) -> list:
        """The keys of this replicate's objects in its next iteration (as :func:`atr.run`)."""
        key = jax.random.fold_in(config_lib.prng_key(self.config.seed), len(self.state["rows"]))
        return [jax.random.fold_in(key, objects.stream_index(o)) for o in self.config.objects]


def _started(sub: Path) -> bool:
    return sub.is_dir() and any(not fileio.is_scratch(p.name) for p in sub.iterdir())


def run(reps: list, out_dir, options, on_done: Callable | None = None) -> dict:
    """Run the replicates ``reps`` (each with ``name`` and ``config``, e.g.
    :class:`atr_jax.sweep.Replicate`) as one batched ATR loop into ``out_dir/<name>`` (see the
    module docstring). ``options``: ``progress``, ``mesh``, ``log`` and ``time_limit`` as
    :class:`atr_jax.sweep.SweepOptions` (a replicate folder that holds anything is resumed).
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


def _options(options, name: str, time_limit=None) -> atr._Options:
    def log(msg, name=name):
        options.log(f"{name}: {msg}")

    return atr._Options(True, False, True, options.mesh, log, time_limit)


def _set_up(reps: list, options) -> list:
    """One set-up for all replicates (the scenes, and the memory pre-check of the batched
    program over every entry); each replicate's :class:`atr.SetUp` with its own settings."""
    cfg0 = reps[0].config
    hand, objs, scenes = atr._scenes(cfg0)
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
        setup = atr.SetUp(hand, design, objs, scenes, eval_cfg, None)
        setups.append(atr.with_threshold(setup, r.config, float(r.config.energy_threshold)))
    return setups


def _slots(reps: list, out_dir: Path, options, resume: dict, t_start: float) -> list[_Slot]:
    """Every replicate's verified resumed state (or a new one) after the shared set-up."""
    saved = {
        r.name: checkpoint.resume_state(
            out_dir / r.name, r.config, resume[r.name], _options(options, r.name).log
        )
        for r in reps
    }
    atr.STATUS.update(stage="set-up (objects, distance grids, compiling the batched programs)")
    setups = _set_up(reps, options)
    share = (time.perf_counter() - t_start) / len(reps)  # the set-up, split evenly
    slots = []
    for r, setup in zip(reps, setups, strict=True):
        sub = out_dir / r.name
        state = saved[r.name] or checkpoint.new_state(
            setup.design, checkpoint.run_digests(r.config)
        )
        state = checkpoint.begin_call(state, share)
        if saved[r.name] is None:
            sub.mkdir(parents=True, exist_ok=True)
            fileio.atomic_json(
                sub / "config.json",
                {"config": r.config.to_dict(), "provenance": state["provenance"][-1]},
            )
        slots.append(_Slot(r, sub, setup, state))
    return slots


def _plan_all(slots: list[_Slot], options) -> list:
    """One batched planning program over every (replicate, object) entry; the grasp stage of
    the live ones. Returns, per slot, its objects' results (None for a masked slot)."""
    keys, scenes, lowers, uppers, cfgs = [], [], [], [], []
    for s in slots:
        n_obj = len(s.setup.scenes)
        keys += s.keys()
        scenes += s.setup.scenes
        lowers += [s.design.lower] * n_obj
        uppers += [s.design.upper] * n_obj
        cfgs += [s.setup.eval_config if s.live else None] * n_obj
    flat = evaluate.evaluate_entries(keys, scenes, lowers, uppers, cfgs, mesh=options.mesh)
    out, start = [], 0
    for s in slots:
        n_obj = len(s.setup.scenes)
        out.append(flat[start : start + n_obj] if s.live else None)
        start += n_obj
    return out


def _loop(reps: list, out_dir: Path, options, resume: dict, on_done: Callable) -> dict:
    t_start = time.perf_counter()
    atr.STATUS.update(out=str(out_dir), stage="checking the replicates' folders", done=0)
    slots = _slots(reps, out_dir, options, resume, t_start)
    reports: dict[str, dict] = {}

    def finish(s: _Slot, paused: bool):
        opts = _options(options, s.name, options.time_limit)
        report = atr._finish(s.config, s.state, s.sub, opts, paused, t_start)
        if not paused:
            reports[s.name] = report
            on_done(s.name, report)

    for s in slots:
        if not s.live:  # resumed after it stopped: only its final outputs were missing
            finish(s, False)
    bar = _progress_bar(slots, options.progress)
    paused, last, turn = False, None, 0
    while any(s.live for s in slots):
        elapsed = time.perf_counter() - t_start
        if options.time_limit is not None and last is not None:
            if elapsed + last > options.time_limit:
                paused = True
                break
        live = [s for s in slots if s.live]
        first = min(live, key=lambda s: len(s.state["rows"]))
        atr.STATUS.update(
            out=str(first.sub),
            stage=f"batched iteration {turn} ({len(live)} of {len(slots)} replicates live)",
            done=len(first.state["rows"]),
        )
        t_iter = time.perf_counter()
        results = _plan_all(slots, options)
        for s, res in zip(slots, results, strict=True):
            if res is None:
                continue
            seconds = sum(sum(r.timings.values()) for r in res)  # its share of the turn
            on_grasps = outputs.grasps_writer(s.sub, s.setup.objects, s.setup.hand)  # as `run`
            s.design = atr._advance(s.state, s.design, res, s.setup, s.config, seconds, on_grasps)
            checkpoint.save(s.sub / checkpoint.CHECKPOINT, s.config, s.state)
            if not s.live:
                finish(s, False)
        last = time.perf_counter() - t_iter
        turn += 1
        bar.update(1)
        bar.set_postfix(live=sum(s.live for s in slots))
    bar.close()
    if paused:
        for s in slots:
            if s.live:
                finish(s, True)
    return {"reports": reports, "paused": paused}


def _progress_bar(slots: list[_Slot], progress: bool):
    from atr_jax import console

    total = max(s.config.max_iterations + 1 - len(s.state["rows"]) for s in slots)
    return console.progress(total, "batched ATR iterations", progress)


__all__ = ["PER_REPLICATE", "batch_reason", "run"]
