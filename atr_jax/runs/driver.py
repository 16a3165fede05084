"""The ATR loop's driver (paper Sec. II, IV, V): plan -> evaluate -> pool -> utility -> demote.

:func:`run` iterates over hand designs. Each iteration evaluates the current design on every
object (:func:`atr_jax.grasp.evaluate.evaluate_object`: N planned grasps, top k kept), pools the kept
grasps (paper: 10 x 8 = 80), records the metrics of Table III and Figs. 8-9, and demotes the
``n_demote`` least-utilised DOFs with the pure step :func:`atr_jax.atr.demotion.demote`. It stops
when fewer than ``min_fraction`` of the iteration's planned grasps reach contact energy below
``energy_threshold`` (Sec. IV-D); the *minimum-complexity design* is the last design that still
met the criterion. Every completed iteration is checkpointed atomically, so a killed run
resumes (``resume=True``) and ends with the same report as an uninterrupted one.

:func:`drive` is the one loop: a run is one :class:`Replica` of it, the sweep's batched
replicates (:mod:`atr_jax.runs.replicates`) are many with their own planning of a turn. The state
and its pure transitions live in :mod:`atr_jax.atr.loop`, the pure array steps in
:mod:`atr_jax.atr.demotion` (re-exported here).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from atr_jax.atr import checkpoint, demotion, loop
from atr_jax.atr import config as config_lib
from atr_jax.atr.config import RunConfig
from atr_jax.atr.demotion import (  # noqa: F401  (re-exported API)
    DemotionParams,
    demote,
    levels,
    quality_fraction,
    should_stop,
    utility_index,
)
from atr_jax.grasp import evaluate
from atr_jax.model import hand as hand_lib
from atr_jax.model import hand_model, objects, scene
from atr_jax.reports import mjcf, outputs
from atr_jax.util import console, fileio, provenance
from atr_jax.util.fileio import json_default as _json_default

# Where the running :func:`run` is (read by the CLI's Ctrl-C handler, which runs on another
# thread): its output folder, its stage and how many iterations its checkpoint holds.
STATUS: dict = {"out": None, "stage": "starting", "done": 0}


_CHAIN_FIELDS = ("steps_to_threshold", "reached_threshold", "n_draws", "n_legal", "n_iterations")


def n_no_legal_state(results) -> int:
    """Chains that never found a legal state (planner energy +inf) over ``results``."""
    return int(sum(int((~np.isfinite(r.planner_energies)).sum()) for r in results))


def iteration_row(
    index: int,
    design: hand_lib.HandDesign,
    results,
    config: RunConfig,
    demoted: list[int],
    params: DemotionParams,
    threshold: float,
) -> dict:
    """The report row of one evaluated design (schema in :mod:`atr_jax.reports.report`);
    ``threshold``: the run's energy threshold (``quantile:Q`` resolved)."""
    energies = np.concatenate([r.energies for r in results])
    cat = {f: np.concatenate([getattr(r, f) for r in results]) for f in _CHAIN_FIELDS}
    budget = max(config.n_iterations, 1)
    reached = cat["steps_to_threshold"][cat["reached_threshold"]]
    draws = cat["n_draws"] / np.maximum(cat["n_iterations"], 1)
    rng = np.asarray(design.motion_range, np.float64)
    threshold = float(threshold)
    per_object = {
        name: {
            "mean_energy": loop.finite_mean(r.energies),
            "quality_fraction": loop.quality_share(r.energies, threshold),
            "n_force_closure": int(r.force_closure.sum()),
            "n_kept": int(r.kept_mask.sum()),
            "n_no_legal_state": n_no_legal_state([r]),
            "timings": r.timings,
            "survival": loop.survival_of(loop.chain_records([r]), budget),
        }
        for name, r in zip(config.object_names, results, strict=True)
    }
    return {
        "index": index,
        "levels": np.asarray(demotion.levels(design, params)).astype(int).tolist(),
        "lower": np.asarray(design.lower, np.float64).tolist(),
        "upper": np.asarray(design.upper, np.float64).tolist(),
        "init": np.asarray(design.init, np.float64).tolist(),
        "aggregate_range_rad": float(rng.sum()),
        "active_dofs": int((rng > demotion.RANGE_TOL).sum()),
        "mean_energy": loop.finite_mean(energies),
        "quality_fraction": loop.quality_share(energies, threshold),
        "planning_seconds": float(sum(r.timings["plan"] for r in results)),
        # the paper's planning time: legal iterations until a chain's best energy first fell
        # below the threshold (the budget where it never did), in seconds at the object's
        # measured seconds per iteration of the budget, summed over the objects
        "mean_steps_to_threshold": float(cat["steps_to_threshold"].mean()),
        "planning_seconds_to_threshold": float(
            sum(r.steps_to_threshold.mean() * r.timings["plan"] / budget for r in results)
        ),
        "reached_threshold_fraction": float(cat["reached_threshold"].mean()),
        "median_steps_to_threshold": float(np.median(reached)) if len(reached) else None,
        # planning time as survival data (atr_jax.planning.survival): the reached share, the
        # Kaplan-Meier median and restricted mean over all chains, draws per legal iteration
        "survival": loop.survival_of(loop.chain_records(results), budget),
        # GraspIt's budget per chain: legal iterations (the counter), iterations run (failed
        # ones too), neighbours drawn, and the chains that the draw cap ended early
        "budget": {
            "legal_iterations": int(config.n_iterations),
            "mean_legal_iterations": float(cat["n_legal"].mean()),
            "mean_iterations": float(cat["n_iterations"].mean()),
            "mean_draws": float(cat["n_draws"].mean()),
            "n_capped": int((cat["n_legal"] < config.n_iterations).sum()),
        },
        # neighbours drawn per iteration (>= 1): the mean over the chains and the largest; with
        # one try per turn the largest is the loop's turns per iteration (one program, chunk)
        "draws_per_iteration": {"mean": float(draws.mean()), "max": float(draws.max())},
        "n_planned": int(len(energies)),
        # chains whose start and every neighbour were illegal (no planned grasp)
        "n_no_legal_state": n_no_legal_state(results),
        "n_force_closure": int(sum(int(r.force_closure.sum()) for r in results)),
        "demoted": [int(i) for i in demoted],
        "objects": per_object,
    }


def _from_process_0(fn):
    """``fn()`` on process 0, its JSON value (or its ``ValueError``) given to every process.

    Multi-process runs (``jax.distributed``): only process 0 reads and writes ``out_dir``, and
    every process continues from process 0's state, so all of them plan the same designs and
    stop together. A single process just calls ``fn``.
    """
    if jax.process_count() == 1:
        return fn()
    from jax.experimental import multihost_utils

    payload = b""
    if jax.process_index() == 0:
        try:
            payload = json.dumps({"value": fn()}, default=_json_default).encode()
        except (ValueError, OSError) as e:  # bad input: every process raises it
            payload = json.dumps({"error": str(e)}).encode()
    n = int(multihost_utils.broadcast_one_to_all(np.int32(len(payload))))
    buf = np.zeros(n, np.uint8)
    buf[: len(payload)] = np.frombuffer(payload, np.uint8)
    msg = json.loads(bytes(np.asarray(multihost_utils.broadcast_one_to_all(buf))).decode())
    if "error" in msg:
        raise ValueError(msg["error"])
    return msg["value"]


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How a run goes (not what it computes): resume its folder, show progress bars, write the
    final outputs, the device ``mesh``, ``log`` for messages and the ``time_limit`` (s)."""

    resume: bool = False
    progress: bool = True
    write_outputs: bool = True
    mesh: Any = None
    log: Callable = print
    time_limit: float | None = None


def run(
    config: RunConfig,
    out_dir,
    *,
    resume: bool = False,
    progress: bool = True,
    write_outputs: bool = True,
    mesh=None,
    log=print,
    time_limit: float | None = None,
) -> dict:
    """Run the ATR loop and write its outputs into ``out_dir`` (see the module docstring).

    ``time_limit`` (seconds): pause at the first iteration boundary where the next iteration,
    estimated by the last one, would end past the limit (at least one iteration runs per
    call); the checkpoint is written, ``report["paused"]`` is True and no final outputs are
    written - ``resume=True`` continues (e.g. on clusters or machines with time limits).

    Returns the report dict (schema: :func:`atr_jax.reports.report.validate_report`). In a
    multi-process run (``mesh`` over several processes) every process computes and returns
    the report; only process 0 touches ``out_dir``.

    Process 0 owns ``out_dir`` while it runs (:func:`atr_jax.atr.checkpoint.claim_out_dir`: a
    second run into it fails naming this one's pid). A resumed checkpoint is verified first
    (:func:`atr_jax.atr.checkpoint.load`); ``resume=True`` on a folder with no checkpoint yet (a
    run killed in iteration 0) starts the run.
    """
    config = config.validate()
    objects.check_entries(config.objects)  # a mesh that cannot work stops the run here
    mjcf.no_log_file()
    out_dir = Path(out_dir)
    locks: list[fileio.DirLock] = []
    _from_process_0(lambda: locks.append(checkpoint.claim_out_dir(out_dir, resume)))
    STATUS.update(out=str(out_dir), stage="checking the output folder", done=0)
    try:
        opts = RunOptions(resume, progress, write_outputs, mesh, log, time_limit)
        return _run_one(config, out_dir, opts)
    finally:
        for lock in locks:
            lock.release()


def _run_one(config: RunConfig, out_dir: Path, opts: RunOptions) -> dict:
    """One run: the loop (:func:`drive`) over one :class:`Replica`."""
    t_start = time.perf_counter()
    # a resumed checkpoint is verified before the set-up: a bad one stops the run at once
    saved = _from_process_0(
        lambda: _json_of(checkpoint.resume_state(out_dir, config, opts.resume, opts.log))
    )
    saved = None if saved is None else checkpoint.state_from_json(saved)
    STATUS.update(stage="set-up (objects, distance grids, compiling the programs)")
    with console.Stage("done", prefix="set-up"):
        setup = set_up(config, opts.mesh)
    replica = start(config, out_dir, setup, saved, time.perf_counter() - t_start, opts.log)
    reports, paused = drive([replica], plan_replicas, opts, t_start)
    return reports[replica.name]


def _json_of(state: loop.LoopState | None):
    return None if state is None else checkpoint.state_to_json(state)


def _shared(state: loop.LoopState) -> loop.LoopState:
    """Process 0's ``state`` on every process (all of them plan the same designs)."""
    if jax.process_count() == 1:
        return state
    return checkpoint.state_from_json(_from_process_0(lambda: _json_of(state)))


@dataclasses.dataclass
class Replica:
    """One run inside the loop (:func:`drive`): its name, config, output folder, set-up, log,
    the loop state and the design its next iteration plans with. The state is replaced, never
    changed, by the loop's transitions (:mod:`atr_jax.atr.loop`)."""

    name: str
    config: RunConfig
    out_dir: Path
    setup: SetUp
    state: loop.LoopState
    design: hand_lib.HandDesign
    log: Callable = print

    @property
    def live(self) -> bool:
        return self.state.live

    def key(self):
        """The key of this replica's next iteration (its objects' streams fold into it)."""
        return jax.random.fold_in(config_lib.prng_key(self.config.seed), self.state.n_done)


def start(config: RunConfig, out_dir: Path, setup: SetUp, saved, setup_seconds: float, log=print):
    """A :class:`Replica` that resumes the verified state ``saved`` or starts a new run (its
    ``config.json`` written), this call's ``setup_seconds`` and provenance recorded; a
    resolved threshold applies to its set-up."""
    state = saved or loop.new_state(setup.design, checkpoint.run_digests(config))
    state = loop.begin_call(state, setup_seconds, provenance.provenance())
    primary = jax.process_index() == 0  # the only process that reads or writes out_dir
    if primary:  # before iteration 0: an output folder that cannot take the outputs
        out_dir.mkdir(parents=True, exist_ok=True)
        fileio.check_free_space(out_dir)
        if not checkpoint.has_marker(out_dir):
            checkpoint.write_marker(out_dir)
    if primary and saved is None:
        fileio.atomic_json(
            out_dir / "config.json",
            {"config": config.to_dict(), "provenance": state.provenance[-1]},
        )
    threshold = loop.threshold_of(state, config)  # None: "quantile:Q" before iteration 0
    if threshold is not None:
        setup = with_threshold(setup, config, threshold)
    design = loop.state_design(state, setup.design)
    return Replica(str(out_dir.name), config, out_dir, setup, state, design, log)


def plan_replicas(replicas: list[Replica], opts: RunOptions) -> list:
    """One turn's planning of each live replica, one after another (:func:`plan_and_rank`):
    per replica ``(results, seconds)``, None for a stopped one."""
    out = []
    for r in replicas:
        if not r.live:
            out.append(None)
            continue
        t0 = time.perf_counter()
        res = plan_and_rank(r.key(), r.design, r.setup, r.config, opts.mesh, opts.progress)
        out.append((res, time.perf_counter() - t0))
    return out


def drive(
    replicas: list[Replica], plan: Callable, opts: RunOptions, t_start: float, on_done=None
) -> tuple:
    """THE ATR loop, over one or many replicas: each turn plans every live replica
    (``plan(replicas, opts)``: per replica ``(results, seconds)`` or None), then records,
    stops or demotes each (:func:`advance`), saves its checkpoint and, once it stops, writes
    its final outputs (then ``on_done(name, report)``). ``opts.time_limit`` pauses before a
    turn that, estimated by the last one, would end past it (one turn at least). Returns
    ``({name: report}, paused)``: a paused replica's report says ``"paused"``."""
    reports: dict[str, dict] = {}

    def done(r: Replica) -> None:
        reports[r.name] = finish(r, opts, False, t_start)
        if on_done is not None:
            on_done(r.name, reports[r.name])

    for r in replicas:
        if not r.live:  # resumed after it stopped: only its final outputs were missing
            done(r)
    bar = _progress_bar(replicas, opts.progress)
    paused, last = False, None
    while any(r.live for r in replicas):
        if opts.time_limit is not None and last is not None:
            if time.perf_counter() - t_start + last > opts.time_limit:
                paused = True
                break
        _report_stage(replicas)
        t_turn = time.perf_counter()
        for r in replicas:
            if r.live and loop.threshold_of(r.state, r.config) is None:
                _calibrate(r, opts)
        for r, planned in zip(replicas, plan(replicas, opts), strict=True):
            if planned is None:
                continue
            primary = jax.process_index() == 0
            on_grasps = outputs.grasps_writer(r.out_dir, r.setup.objects, r.setup.hand)
            r.state, r.design = advance(
                r.state, r.design, *planned, r.setup, r.config, on_grasps if primary else None
            )
            r.state = _shared(r.state)
            if primary:  # after the iteration's grasps file (outputs.grasps_writer)
                checkpoint.save(r.out_dir / checkpoint.CHECKPOINT, r.config, r.state)
            STATUS.update(done=r.state.n_done)
            if not r.live:
                done(r)
        last = time.perf_counter() - t_turn
        _update_bar(bar, replicas)
    bar.close()
    for r in replicas:
        if paused and r.live:
            reports[r.name] = finish(r, opts, True, t_start)
    return reports, paused


def _report_stage(replicas: list[Replica]) -> None:
    """:data:`STATUS` at the start of a turn: the live replica furthest behind."""
    live = [r for r in replicas if r.live]
    first = min(live, key=lambda r: r.state.n_done)
    i = first.state.n_done
    stage = (
        f"iteration {i}"
        if len(replicas) == 1
        else f"batched iteration ({len(live)} of {len(replicas)} replicates live)"
    )
    STATUS.update(out=str(first.out_dir), stage=stage, done=i)


def with_threshold(setup: SetUp, config: RunConfig, threshold: float) -> SetUp:
    """``setup`` with the resolved energy threshold: the chains are timed against it and the
    stopping rule applies it (a traced value: no recompilation)."""
    plan = setup.eval_config.plan.replace(threshold=float(threshold))
    return setup._replace(
        eval_config=setup.eval_config.replace(plan=plan),
        params=loop.demotion_params(config, threshold),
    )


def _calibrate(r: Replica, opts: RunOptions) -> None:
    """Resolve ``energy_threshold = "quantile:Q"`` from the original design's planned energies:
    plan iteration 0 once, take the quantile (recorded in the state) and plan with it. The
    turn plans iteration 0 again with the same keys, which gives the same states (planning
    does not read the threshold; only the chains' steps to it change); its time counts as
    this call's set-up."""
    t0 = time.perf_counter()
    setting = r.config.energy_threshold
    r.log(f"energy_threshold = {setting!r}: planning iteration 0 to resolve it")
    results = plan_and_rank(r.key(), r.design, r.setup, r.config, opts.mesh, opts.progress)
    threshold = r.config.resolve_threshold(np.concatenate([x.energies for x in results]))
    r.state = loop.with_resolved_threshold(r.state, threshold, time.perf_counter() - t0)
    r.setup = with_threshold(r.setup, r.config, threshold)
    r.log(f"energy_threshold = {setting} resolves to {threshold:.4g}")


def advance(
    state: loop.LoopState, design, results, seconds: float, setup: SetUp, config, on_grasps=None
):
    """Everything an iteration does after planning (``results``: one per object; ``seconds``
    spent on them): measure (:func:`measure`: the report row, the hold check), then the
    loop's transitions :func:`atr_jax.atr.loop.record` and :func:`atr_jax.atr.loop.conclude` (stop,
    or demote). Returns ``(state, the next iteration's design)``. ``on_grasps(index, design,
    results, holds)``, when given, receives the evaluated design's planned grasps (``holds``:
    per object the physics check's ``(top_k,)`` mask of the kept grasps, or ``None``)."""
    t_measure = time.perf_counter()
    threshold = loop.threshold_of(state, config)
    row, use, holds = measure(
        state.n_done, design, results, setup, config, state.pending_demoted, threshold
    )
    if on_grasps is not None:
        on_grasps(state.n_done, design, results, holds)
    row["seconds"] = seconds + time.perf_counter() - t_measure
    row["device"] = provenance.device_label()  # provenance: a resumed run may change machines
    row["machine"] = provenance.machine_label()  # seconds compare only on the same machine
    row["planner"] = setup.eval_config.plan.planner  # "auto" resolved
    state, kept = loop.record(state, row, results, use, config.object_names)
    rule = loop.Rule(config, setup.params, threshold)
    return loop.conclude(state, row, kept, design, rule)


class SetUp(NamedTuple):
    """What every iteration of a run shares (:func:`set_up`): the hand, the objects and their
    compiled scenes, the evaluation settings and the stopping rule's parameters."""

    hand: hand_model.HandModel  # the hand being designed
    design: hand_lib.HandDesign  # its original design (the paper hand: Table I)
    objects: list  # GraspObject per config object
    scenes: list  # their compiled scenes
    eval_config: evaluate.EvalConfig
    params: DemotionParams  # the stopping rule's threshold and fraction


def set_up(config: RunConfig, mesh=None) -> SetUp:
    """Objects, scenes (distance grids) and the evaluation settings; the memory pre-check
    compiles the programs (cached for the run) before anything is written."""
    hand, objs, scenes = load_scenes(config)
    design = hand.design
    eval_cfg = evaluate.EvalConfig(
        config.plan_settings(mesh), top_k=config.top_k, solution=config.solution
    )
    with console.Stage("planning and autograsp programs compiled, device memory checked"):
        eval_cfg = evaluate.check_memory(
            scenes, design.lower, design.upper, eval_cfg, mesh, config.batch_objects
        )
    return SetUp(hand, design, objs, scenes, eval_cfg, loop.demotion_params(config))


def load_scenes(config: RunConfig) -> tuple:
    """The hand, the objects and their compiled scenes (distance grids) of ``config``."""
    objs = []
    for o in config.objects:
        with console.Stage(f"object {objects.entry_name(o)!r} loaded (mesh, distance grid)"):
            objs.append(objects.load_entry(o, friction=config.friction or None))
    with console.Stage(f"hand loaded ({config.hand.mjcf if config.hand else 'the paper hand'})"):
        hand = hand_model.load(config.hand)
    scenes = []
    for o in objs:
        with console.Stage(f"scene of {o.name!r} compiled"):
            scenes.append(scene.compile_scene(hand.design, o, hand).scene)
    return hand, objs, scenes


def plan_and_rank(
    key, design, setup: SetUp, config: RunConfig, mesh=None, progress: bool = False
) -> list:
    """Plan every object's grasps with ``design``, close them (autograsp), score and rank
    them (:func:`atr_jax.grasp.evaluate.evaluate_object`); one result per object."""
    # a built-in object's stream is its index in objects.NAMES; a mesh object's is its own
    keys = [jax.random.fold_in(key, objects.stream_index(o)) for o in config.objects]
    lo, hi, cfg = design.lower, design.upper, setup.eval_config
    if config.batch_objects:
        return evaluate.evaluate(keys, setup.scenes, lo, hi, cfg, mesh=mesh)
    pairs = list(zip(keys, setup.scenes, strict=True))
    bar = console.progress(len(pairs), "objects", progress, leave=False)
    out = []
    for k, sc in pairs:
        out.append(evaluate.evaluate_object(k, sc, lo, hi, cfg, mesh=mesh))
        bar.update(1)
    bar.close()
    return out


def measure(i, design, results, setup: SetUp, config: RunConfig, demoted, threshold) -> tuple:
    """The iteration's report row (:func:`iteration_row`), per object the kept grasps that
    enter the utility index (all kept ones; with ``hold.prune`` only those that hold), and the
    physics check's masks of the kept grasps (``None`` without ``hold.check``)."""
    row = iteration_row(i, design, results, config, demoted, setup.params, threshold)
    use, holds = [r.kept_mask for r in results], None
    if config.hold.check:  # physics check of the kept grasps (atr_jax.grasp.hold)
        from atr_jax.grasp import hold

        row["hold"], holds = hold.check_design(
            design, setup.objects, results, config, hand=setup.hand
        )
        if config.hold.prune:
            use = [m & h for m, h in zip(use, holds, strict=True)]
    return row, use, holds


def _progress_bar(replicas: list[Replica], progress: bool):
    return console.progress(
        max(r.config.max_iterations + 1 for r in replicas),
        "ATR iterations",
        progress,
        initial=min(r.state.n_done for r in replicas),
    )


def _update_bar(bar, replicas: list[Replica]) -> None:
    bar.update(1)
    if len(replicas) > 1:
        bar.set_postfix(live=sum(r.live for r in replicas))
        return
    row = replicas[0].state.rows[-1]
    bar.set_postfix(
        q=f"{row['quality_fraction']:.2f}", E=f"{row['mean_energy']:.1f}", dofs=row["active_dofs"]
    )


def finish(r: Replica, opts: RunOptions, paused: bool, t_start: float) -> dict:
    """The report of replica ``r``; with its run complete, its final outputs
    (:func:`atr_jax.reports.outputs.write`, unless ``opts.write_outputs`` is False)."""
    report = build_report(r.config, r.state)
    report["wall_seconds_this_process"] = time.perf_counter() - t_start
    report["paused"] = paused
    if paused:
        r.log(
            f"paused after iteration {r.state.n_done - 1} (time limit {opts.time_limit:g} s); "
            f"continue with --resume"
        )
    elif opts.write_outputs and jax.process_index() == 0:
        STATUS["stage"] = "writing the final outputs"
        outputs.write(report, r.state, r.out_dir)
    return report


def report_devices(rows: list[dict], current: str) -> str:
    """The report's ``device``: ``current`` when every row ran there (or there are no rows),
    else each consecutive stretch of iterations with its device, e.g. ``"gpu:NVIDIA H100 x1
    (iterations 0-6); cpu:cpu x1 (iteration 7)"`` - a run resumed on another machine says so.
    Rows written before rows recorded their device say ``"not recorded"``."""
    labels = [r.get("device") or "not recorded" for r in rows]
    if all(lab == current for lab in labels):
        return current
    parts, start = [], 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            a, b = rows[start]["index"], rows[i - 1]["index"]
            span = f"iteration {a}" if a == b else f"iterations {a}-{b}"
            parts.append(f"{labels[start]} ({span})")
            start = i
    return "; ".join(parts)


def build_report(config: RunConfig, state: loop.LoopState) -> dict:
    """The report dict from a run's loop state (a partial run reports what it has)."""
    stopped = state.stopped_because or f"interrupted after iteration {state.n_done - 1} (partial)"
    hand = hand_model.load(config.hand).describe()
    calls = list(state.provenance)
    return {
        "config": config.to_dict(),
        "dof_names": hand["dof_names"],
        "hand": hand,
        "iterations": list(state.rows),
        "minimum_complexity_iteration": int(state.min_complexity or 0),
        # the stopping rule's energy threshold: the setting and the value in force
        "energy_threshold": {
            "setting": config.energy_threshold,
            "value": loop.threshold_of(state, config),
        },
        "stopped_because": stopped
        + ("" if state.min_complexity is not None else "; the original design already failed"),
        "device": report_devices(list(state.rows), provenance.device_label()),
        "jax_version": jax.__version__,
        # the code and machine of the call that wrote this report, and of every call
        "provenance": (calls or [provenance.provenance()])[-1],
        "provenance_calls": calls,
        "seconds_total": float(state.seconds),
        # set-up of every call that ran (scenes, distance grids, compiling the programs)
        "setup_seconds": float(sum(state.setup_seconds)),
    }


__all__ = [
    "RunOptions",
    "Replica",
    "STATUS",
    "SetUp",
    "advance",
    "build_report",
    "drive",
    "finish",
    "iteration_row",
    "load_scenes",
    "measure",
    "n_no_legal_state",
    "plan_and_rank",
    "plan_replicas",
    "run",
    "set_up",
    "start",
    "with_threshold",
    "DemotionParams",
    "demote",
    "levels",
    "quality_fraction",
    "should_stop",
    "utility_index",
]
