"""Seconds per annealing loop turn of the paper preset's planning program.

    python benchmarks/turn_latency.py [--chains 100 1000] [--steps 1000 3000] [--objects N]
        [--out FILE.json] [--hlo FILE.txt]

The paper preset plans every object's chains in one program (``batch_objects``): one loop turn
evaluates objects x chains states. With 95,000 sequential turns per design, the turn's latency
bounds a design's planning time from below. Each (chains, steps) point is timed warm (the second
call); the turn time is the slope between the two step counts, which removes compilation, the
initial states and the transfers. ``--hlo`` writes the compiled program's HLO text (count the
kernels of the loop body: fusions, dots, copies, nested loops). Try XLA flags (e.g.
``XLA_FLAGS=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUSTOM_CALL,WHILE,CONDITIONAL``)
by setting them in the environment.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--chains", type=int, nargs="+", default=[100, 1000], help="chains per object")
    p.add_argument("--steps", type=int, nargs=2, default=[1000, 3000], help="two step counts")
    p.add_argument("--objects", type=int, default=8, help="the first N of the paper's objects")
    p.add_argument("--out", default=None, help="JSON file for the rows")
    p.add_argument("--hlo", default=None, help="write the compiled HLO of the first point here")
    args = p.parse_args(argv)
    try:
        import atr_jax  # noqa: F401
    except ImportError:  # run from a checkout without installing
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import jax
    import jax.numpy as jnp
    import numpy as np

    from atr_jax import anneal, bench, evaluate, hand, objects
    from atr_jax import scene as scene_lib

    design = hand.paper_hand()
    names = objects.NAMES[: args.objects]
    scenes = [scene_lib.compile_scene(design, objects.load(n), mjx=False).scene for n in names]
    n_obj = len(scenes)
    fn = evaluate.energy_fn(
        scene_lib.stack_scenes(scenes),
        jnp.broadcast_to(design.lower, (n_obj, 24)),
        jnp.broadcast_to(design.upper, (n_obj, 24)),
    )
    space = anneal.search_space(design)
    keys = jnp.stack([jax.random.key(i) for i in range(n_obj)])
    rows = []
    for chains in args.chains:
        secs = []
        for steps in args.steps:

            def go(seed, steps=steps, chains=chains):
                r = anneal.plan(
                    jax.vmap(lambda k: jax.random.fold_in(k, seed))(keys),
                    fn,
                    space,
                    chains,
                    steps,
                    init="random_legal",
                    objects=True,
                )
                return jax.block_until_ready(r)

            go(0)
            t0 = time.perf_counter()
            res = go(1)
            secs.append(time.perf_counter() - t0)
        turn = (secs[1] - secs[0]) / (args.steps[1] - args.steps[0])
        row = {
            "objects": n_obj,
            "chains_per_object": chains,
            "states_per_turn": n_obj * chains,
            "steps": list(args.steps),
            "seconds": secs,
            "seconds_per_turn": turn,
            "paper_design_planning_s_est": turn * anneal.graspit_steps(125_000),
            "legal_rate": float(np.mean(np.asarray(res.legal_rate))),
            "device": bench.device_name(),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
        }
        print(json.dumps(row), flush=True)
        rows.append(row)
    if args.hlo:
        dyn, static = anneal._partition(fn)
        ck = jax.vmap(lambda k: jax.random.split(k, args.chains[0]))(keys)
        compiled = anneal._plan_chunk_objects.lower(
            ck,
            dyn,
            space,
            anneal.AnnealParams(),
            jnp.float32(15.0),
            fn_static=static,
            n_steps=args.steps[0],
            n_tries=11,
            init_mode="random_legal",
            record_every=0,
            tries="async",
        ).compile()
        Path(args.hlo).write_text(compiled.as_text())
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
