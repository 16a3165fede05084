"""One whole ATR iteration, timed cold and warm."""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

from atr_jax.bench.graspit import GRASPIT
from atr_jax.util import provenance


def bench_atr_iteration(config_fields: dict, mesh=None) -> list[dict]:
    """One whole ATR iteration (``atr.run`` with ``max_iterations = 0``: plan, autograsp,
    epsilon, rank on every object of the original design), run twice in fresh directories:
    the first call includes compilation (and the scenes' set-up), the second is warm; the
    per-stage seconds (plan, grasp, rank) are the warm report's ``timings``."""
    from atr_jax.atr import config
    from atr_jax.runs import driver

    fields = dict(config_fields)
    if "objects" in fields:
        fields["objects"] = tuple(fields["objects"])
    changes = {"preset": "custom", **fields, "max_iterations": 0}  # nested ones dotted
    cfg = config.RunConfig().replace(**changes).validate()
    runs = []
    for _ in range(2):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            report = driver.run(
                cfg,
                Path(tmp) / "run",
                progress=False,
                write_outputs=False,
                mesh=mesh,
                log=lambda *a, **k: None,
            )
            runs.append((time.perf_counter() - t0, report))
    (first_wall, first), (wall, warm) = runs
    it0, it = first["iterations"][0], warm["iterations"][0]
    stages: dict[str, float] = {}
    for o in it.get("objects", {}).values():
        for k, v in (o.get("timings") or {}).items():
            stages[k] = stages.get(k, 0.0) + float(v)
    n_obj, n_steps = len(cfg.objects), cfg.n_iterations
    iteration_s = float(it.get("seconds", wall))
    planning_s = float(it.get("planning_seconds", stages.get("plan", math.nan)))
    row = {
        "name": "atr_iteration",
        "objects": n_obj,
        "chains": cfg.n_chains,
        "steps": n_steps,
        "top_k": cfg.top_k,
        "batch_objects": cfg.batch_objects,
        "seconds": iteration_s,
        "planning_s": planning_s,
        **{f"{k}_s": v for k, v in stages.items()},
        "first_seconds": float(it0.get("seconds", first_wall)),
        "first_planning_s": float(it0.get("planning_seconds", math.nan)),
        # the whole first call minus the warm one: compilation wherever atr.run does it (in
        # the iteration or before it, e.g. sizing chunks) and the scenes' first set-up
        "compile_s": max(first_wall - wall, 0.0),
        "wall_s": wall,
        "first_wall_s": first_wall,
        # atr.run outside the iteration: objects, scenes (and, the first time, their compiles)
        "setup_s": max(wall - iteration_s, 0.0),
        "first_setup_s": max(first_wall - float(it0.get("seconds", 0.0)), 0.0),
        "grasps_per_s": n_obj * cfg.n_chains / iteration_s,
        "iterations_per_s": n_obj * cfg.n_chains * n_steps / planning_s,
        "quality_fraction": it.get("quality_fraction"),
        "mean_energy": it.get("mean_energy"),
        "n_force_closure": it.get("n_force_closure"),
        # GraspIt plans one chain at a time at ~1,000 iterations/s
        "graspit_planning_s_est": n_obj * cfg.n_chains * n_steps / GRASPIT["anneal_one_chain"],
        "device": provenance.device_name(),
    }
    return [row]


__all__ = ["bench_atr_iteration"]
