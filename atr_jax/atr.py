"""The ATR loop (paper Sec. II, IV, V): plan -> evaluate -> pool -> utility -> demote -> stop?

:func:`run` iterates over hand designs. Each iteration evaluates the current design on every
object (:func:`atr_jax.evaluate.evaluate_object`: N planned grasps, top k kept), pools the kept
grasps (paper: 10 x 8 = 80), records the metrics of Table III and Figs. 8-9, and demotes the
``n_demote`` least-utilised DOFs with the pure step :func:`atr_jax.atr_step.demote`. It stops
when fewer than ``min_fraction`` of the iteration's planned grasps reach contact energy below
``energy_threshold`` (Sec. IV-D); the *minimum-complexity design* is the last design that still
met the criterion. Every completed iteration is checkpointed atomically, so a killed run
resumes (``resume=True``) and ends with the same report as an uninterrupted one.

The pure step functions live in :mod:`atr_jax.atr_step` and are re-exported here.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax import atr_step, checkpoint, evaluate, fileio, objects, outputs, provenance
from atr_jax import config as config_lib
from atr_jax import hand as hand_lib
from atr_jax import scene as scene_lib
from atr_jax.atr_step import (  # noqa: F401  (re-exported API)
    DemotionParams,
    demote,
    levels,
    quality_fraction,
    should_stop,
    utility_index,
)
from atr_jax.config import RunConfig
from atr_jax.fileio import atomic_json as _atomic_json
from atr_jax.fileio import json_default as _json_default

CHECKPOINT = "checkpoint.json"

# Where the running :func:`run` is (read by the CLI's Ctrl-C handler, which runs on another
# thread): its output folder, its stage and how many iterations its checkpoint holds.
STATUS: dict = {"out": None, "stage": "starting", "done": 0}


def _design_to_dict(d: hand_lib.HandDesign) -> dict:
    return {
        k: np.asarray(getattr(d, k), np.float64).tolist()
        for k in ("lower", "upper", "init", "bound_lower", "bound_upper")
    }


def _design_from_dict(d: dict) -> hand_lib.HandDesign:
    return hand_lib.design_from_arrays(
        d["lower"], d["upper"], d["init"], d["bound_lower"], d["bound_upper"]
    )


_CHAIN_FIELDS = ("steps_to_threshold", "reached_threshold", "n_draws", "n_legal", "n_iterations")


def iteration_row(
    index: int,
    design: hand_lib.HandDesign,
    results,
    config: RunConfig,
    demoted: list[int],
    params: DemotionParams,
) -> dict:
    """The report row of one evaluated design (schema in :mod:`atr_jax.report`)."""
    energies = np.concatenate([r.energies for r in results])
    cat = {f: np.concatenate([getattr(r, f) for r in results]) for f in _CHAIN_FIELDS}
    budget = max(config.n_iterations, 1)
    reached = cat["steps_to_threshold"][cat["reached_threshold"]]
    draws = cat["n_draws"] / np.maximum(cat["n_iterations"], 1)
    rng = np.asarray(design.motion_range, np.float64)
    per_object = {
        name: {
            "mean_energy": checkpoint.finite_mean(r.energies),
            "quality_fraction": float(np.mean(r.energies < config.energy_threshold)),
            "n_force_closure": int(r.force_closure.sum()),
            "n_kept": int(r.kept_mask.sum()),
            "timings": r.timings,
        }
        for name, r in zip(config.objects, results, strict=True)
    }
    return {
        "index": index,
        "levels": np.asarray(atr_step.levels(design, params)).astype(int).tolist(),
        "lower": np.asarray(design.lower, np.float64).tolist(),
        "upper": np.asarray(design.upper, np.float64).tolist(),
        "init": np.asarray(design.init, np.float64).tolist(),
        "aggregate_range_rad": float(rng.sum()),
        "active_dofs": int((rng > atr_step.RANGE_TOL).sum()),
        "mean_energy": checkpoint.finite_mean(energies),
        "quality_fraction": float(np.mean(energies < config.energy_threshold)),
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
        "n_force_closure": int(sum(int(r.force_closure.sum()) for r in results)),
        "demoted": [int(i) for i in demoted],
        "objects": per_object,
    }


def _only_config_json(out_dir: Path, names: list[str]) -> bool:
    """True when ``out_dir`` holds just a run's ``config.json``: a run stopped before its first
    checkpoint (killed in iteration 0), which left no results."""
    if names != ["config.json"]:
        return False
    try:
        d = json.loads((out_dir / "config.json").read_text())
    except (OSError, ValueError):
        return False
    if isinstance(d, dict) and set(d) == {"config", "provenance"}:
        d = d["config"]  # this version's config.json; older ones held the config alone
    return isinstance(d, dict) and set(d) <= set(RunConfig().to_dict())


def check_out_dir(out_dir: Path, resume: bool) -> None:
    """Refuse an output directory that another run holds (its lock), or a non-empty one
    unless resuming (nothing is written on error). A folder holding only a run's
    ``config.json`` (killed before its first checkpoint), the lock file or temp files of cut
    writes holds no results: a fresh run and ``resume`` both start the run there."""
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"out: {str(out_dir)!r} exists and is not a directory")
    if not out_dir.is_dir():
        if resume:
            raise ValueError(f"resume: no {CHECKPOINT} in {str(out_dir)!r} (no such folder)")
        return
    holder = fileio.lock_holder(out_dir)
    if holder is not None:
        raise ValueError(
            f"out: {str(out_dir)!r} is in use by another atr-jax run ({holder}); wait for it "
            "to end or choose another --out"
        )
    names = sorted(p.name for p in out_dir.iterdir() if not fileio.is_scratch(p.name))
    if not names or _only_config_json(out_dir, names):
        return
    if resume:
        if CHECKPOINT not in names:
            raise ValueError(f"resume: no {CHECKPOINT} in {str(out_dir)!r}")
    else:
        raise ValueError(f"out: {str(out_dir)!r} is not empty (use --resume to continue a run)")


def claim_out_dir(out_dir: Path, resume: bool) -> fileio.DirLock:
    """:func:`check_out_dir`, then lock ``out_dir`` for this process (creating it) and check
    again under the lock. ``release()`` the returned lock when the run ends; a folder the run
    wrote nothing into is removed again. Raises ``ValueError`` (another run holds it, it
    cannot be written, ...)."""
    check_out_dir(out_dir, resume)
    try:
        lock = fileio.lock_dir(out_dir)
    except OSError as e:
        raise ValueError(f"out: cannot write to {str(out_dir)!r} ({e.strerror or e})") from None
    try:
        check_out_dir(out_dir, resume)
    except BaseException:
        lock.release()
        raise
    return lock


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

    Returns the report dict (schema: :func:`atr_jax.report.validate_report`). In a
    multi-process run (``mesh`` over several processes) every process computes and returns
    the report; only process 0 touches ``out_dir``.

    Process 0 owns ``out_dir`` while it runs (:func:`claim_out_dir`: a second run into it
    fails naming this one's pid). A resumed checkpoint is verified first
    (:func:`atr_jax.checkpoint.load`); ``resume=True`` on a folder with no checkpoint yet (a
    run killed in iteration 0) starts the run.
    """
    config = config.validate()
    out_dir = Path(out_dir)
    locks: list[fileio.DirLock] = []
    _from_process_0(lambda: locks.append(claim_out_dir(out_dir, resume)))
    STATUS.update(out=str(out_dir), stage="checking the output folder", done=0)
    try:
        return _run(
            config,
            out_dir,
            resume=resume,
            progress=progress,
            write_outputs=write_outputs,
            mesh=mesh,
            log=log,
            time_limit=time_limit,
        )
    finally:
        for lock in locks:
            lock.release()


def _run(config, out_dir, *, resume, progress, write_outputs, mesh, log, time_limit) -> dict:
    from tqdm.auto import tqdm

    primary = jax.process_index() == 0  # the only process that reads or writes out_dir
    t_start = time.perf_counter()
    saved = None
    if resume and _from_process_0(lambda: (out_dir / CHECKPOINT).is_file()):
        # verified before the set-up: a bad checkpoint stops the run at once
        saved = _from_process_0(lambda: checkpoint.load(out_dir / CHECKPOINT))
        diff = config_lib.result_differences(saved["config"], config)
        if diff:
            raise ValueError(
                "resume: the checkpoint was written with a different config ("
                + "; ".join(diff)
                + ")"
            )
        STATUS["done"] = len(saved["state"]["rows"])
    elif resume:
        log(f"no {CHECKPOINT} in {out_dir} yet: starting the run")
    STATUS["stage"] = "set-up (objects, distance grids, compiling the programs)"
    params = DemotionParams().replace(
        energy_threshold=jnp.float32(config.energy_threshold),
        min_fraction=jnp.float32(config.min_fraction),
    )
    objs = [objects.load(n, friction=config.friction or None) for n in config.objects]
    design = hand_lib.paper_hand()
    scenes = [scene_lib.compile_scene(design, o, mjx=False).scene for o in objs]
    eval_cfg = evaluate.EvalConfig(
        config.plan_settings(mesh), top_k=config.top_k, solution=config.solution
    )
    # Memory pre-check (compiles the programs; cached for the run): before anything is written.
    eval_cfg = evaluate.check_memory(
        scenes, design.lower, design.upper, eval_cfg, mesh, config.batch_objects
    )
    setup_seconds = time.perf_counter() - t_start  # scenes, grids, compiling the programs
    state = {
        "rows": [],
        "solutions": {},
        "grasps": {},
        "design": _design_to_dict(design),
        "pending_demoted": [],
        "min_complexity": None,
        "stopped_because": None,
        "seconds": 0.0,
    }
    if saved is not None:
        state = saved["state"]
        log(f"resuming after iteration {len(state['rows']) - 1}")
    state["setup_seconds"] = [*state.get("setup_seconds", []), setup_seconds]
    # provenance of every call that ran (a resumed run may change machines or code)
    state["provenance"] = [*state.get("provenance", []), provenance.provenance()]
    if primary:
        out_dir.mkdir(parents=True, exist_ok=True)
    if primary and saved is None:
        _atomic_json(
            out_dir / "config.json",
            {"config": config.to_dict(), "provenance": state["provenance"][-1]},
        )
    key = config_lib.prng_key(config.seed)
    bar = tqdm(
        total=config.max_iterations + 1,
        desc="ATR iterations",
        disable=not progress,
        initial=len(state["rows"]),
    )
    done_here = 0  # iterations completed by this call
    paused = False
    while state["stopped_because"] is None:
        i = len(state["rows"])
        if time_limit is not None and done_here and state["rows"]:
            # stop at an iteration boundary when the next iteration (estimated by the last
            # one) would end past the limit; the checkpoint is already written.
            if time.perf_counter() - t_start + state["rows"][-1]["seconds"] > time_limit:
                paused = True
                break
        design = _design_from_dict(state["design"])
        STATUS["stage"] = f"iteration {i}"
        t_iter = time.perf_counter()
        keys = [
            jax.random.fold_in(jax.random.fold_in(key, i), objects.NAMES.index(n))
            for n in config.objects
        ]
        if config.batch_objects:
            results = evaluate.evaluate_objects(
                keys, scenes, design.lower, design.upper, eval_cfg, mesh=mesh
            )
        else:
            results = [
                evaluate.evaluate_object(k, sc, design.lower, design.upper, eval_cfg, mesh=mesh)
                for k, sc in tqdm(
                    list(zip(keys, scenes, strict=True)),
                    desc=f"iteration {i} objects",
                    leave=False,
                    disable=not progress,
                )
            ]
        row = iteration_row(i, design, results, config, state["pending_demoted"], params)
        use = [r.kept_mask for r in results]  # kept grasps that enter the utility index
        if config.hold_check:  # physics check of the kept grasps (atr_jax.hold)
            from atr_jax import hold

            row["hold"], holds = hold.check_design(design, objs, results, config)
            if config.hold_prune:
                use = [m & h for m, h in zip(use, holds, strict=True)]
        row["seconds"] = time.perf_counter() - t_iter
        row["device"] = provenance.device_label()  # provenance: a resumed run may change machines
        kept = np.concatenate([r.kept_q[m] for r, m in zip(results, use, strict=True)])
        state["rows"].append(row)
        state["solutions"][str(i)] = kept.tolist()
        state.setdefault("energies", {})[str(i)] = np.concatenate(
            [r.energies for r in results]
        ).tolist()
        state["grasps"][str(i)] = {
            name: {
                "q": r.grasp_q[r.kept_index[0]].tolist(),
                "wrist": r.grasp_wrist[r.kept_index[0]].tolist(),
                "epsilon": float(r.epsilon[r.kept_index[0]]),
                "energy": float(r.energies[r.kept_index[0]]),
            }
            for name, r in zip(config.objects, results, strict=True)
            if r.kept_index[0] >= 0
        }
        met = row["quality_fraction"] >= config.min_fraction
        if met:
            state["min_complexity"] = i
        if not met:
            state["stopped_because"] = (
                f"quality fraction {row['quality_fraction']:.3f} < {config.min_fraction} "
                f"(energy < {config.energy_threshold}) at iteration {i}"
            )
        elif i >= config.max_iterations:
            state["stopped_because"] = f"reached max_iterations = {config.max_iterations}"
        elif len(kept) == 0:
            state["stopped_because"] = f"no force-closure grasp kept at iteration {i}"
        elif not np.any(np.asarray(design.motion_range) > atr_step.RANGE_TOL):
            state["stopped_because"] = "every DOF is locked"
        else:
            sol = jnp.zeros((len(config.objects) * config.top_k, 24), jnp.float32)
            mask = jnp.arange(sol.shape[0]) < len(kept)
            sol = sol.at[: len(kept)].set(jnp.asarray(kept, jnp.float32))
            new_design, demoted = atr_step.demote(
                design,
                sol,
                n_demote=config.n_demote,
                mask=mask,
                variant=config.utility_variant,
                params=params,
            )
            state["design"] = _design_to_dict(new_design)
            state["pending_demoted"] = list(atr_step.demoted_indices(demoted))
        state["seconds"] += row["seconds"]
        state = _from_process_0(lambda state=state: state)  # the same state on every process
        if primary:
            checkpoint.save(out_dir / CHECKPOINT, config, state)
        STATUS["done"] = len(state["rows"])
        done_here += 1
        bar.update(1)
        bar.set_postfix(
            q=f"{row['quality_fraction']:.2f}",
            E=f"{row['mean_energy']:.1f}",
            dofs=row["active_dofs"],
        )
    bar.close()
    report = build_report(config, state)
    report["wall_seconds_this_process"] = time.perf_counter() - t_start
    report["paused"] = paused
    if paused:
        log(
            f"paused after iteration {len(state['rows']) - 1} (time limit {time_limit:g} s); "
            f"continue with --resume"
        )
        return report
    if write_outputs and primary:
        STATUS["stage"] = "writing the final outputs"
        outputs.write(report, state, out_dir)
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


def build_report(config: RunConfig, state: dict) -> dict:
    """The report dict from a run's checkpoint state (a partial run reports what it has)."""
    stopped = (
        state["stopped_because"]
        or f"interrupted after iteration {len(state['rows']) - 1} (partial)"
    )
    return {
        "config": config.to_dict(),
        "iterations": state["rows"],
        "minimum_complexity_iteration": int(state["min_complexity"] or 0),
        "stopped_because": stopped
        + ("" if state["min_complexity"] is not None else "; the original design already failed"),
        "device": report_devices(state["rows"], provenance.device_label()),
        "jax_version": jax.__version__,
        # the code and machine of the call that wrote this report, and of every call
        "provenance": (state.get("provenance") or [provenance.provenance()])[-1],
        "provenance_calls": state.get("provenance", []),
        "seconds_total": float(state["seconds"]),
        # set-up of every call that ran (scenes, distance grids, compiling the programs)
        "setup_seconds": float(sum(state.get("setup_seconds", []))),
    }


__all__ = [
    "run",
    "iteration_row",
    "check_out_dir",
    "DemotionParams",
    "demote",
    "levels",
    "quality_fraction",
    "should_stop",
    "utility_index",
]
