"""Seconds per annealing loop turn and turns per iteration of the paper's planning program.

    python benchmarks/turn_latency.py [--chains 100 1000] [--steps 1000 3000 ...] [--objects N]
        [--no-warm-up] [--out FILE.json] [--hlo FILE.txt]

The paper preset plans every object's chains in one program (``batch_objects``): one loop turn
evaluates objects x chains states, and an iteration takes one turn per neighbour drawn until a
legal one (one try per loop turn), so the loop runs as many turns as the program's chain with the
most draws (``max n_draws``; with ``--tries-per-turn m`` each turn evaluates m neighbours
per chain, and turns are not counted). With 95,000 iterations per design, turns x the turn's
latency is a design's planning time. Each (chains, steps) point is timed warm (the second call;
with ``--no-warm-up`` the first, compilation included: for long plans where it is small);
between consecutive step counts the slopes give seconds per iteration, loop turns per iteration
and seconds per turn, which removes compilation, the initial states and the transfers.
``--hlo`` writes the compiled program's HLO text (count the kernels of the loop body: fusions,
dots, copies, nested loops). Try XLA flags (e.g.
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
    p.add_argument(
        "--steps", type=int, nargs="+", default=[1000, 3000], help="two or more step counts"
    )
    p.add_argument("--objects", type=int, default=8, help="the first N of the paper's objects")
    p.add_argument("--out", default=None, help="JSON file for the rows")
    p.add_argument("--hlo", default=None, help="write the compiled HLO of the first point here")
    p.add_argument(
        "--no-warm-up", action="store_true", help="time the first call (compilation included)"
    )
    p.add_argument(
        "--tries-per-turn",
        type=int,
        nargs="+",
        default=[1],
        help="neighbours each chain evaluates per loop turn (plan's tries_per_turn), one row each",
    )
    args = p.parse_args(argv)
    steps_list = sorted(set(args.steps))
    if len(steps_list) < 2 or steps_list[0] < 1:
        p.error(f"--steps needs two or more distinct positive counts, got {args.steps}")
    try:
        import atr_jax  # noqa: F401
    except ImportError:  # run from a checkout without installing
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import jax
    import jax.numpy as jnp
    import numpy as np

    from atr_jax.grasp import evaluate
    from atr_jax.model import hand, objects, scene
    from atr_jax.planning import anneal, planner
    from atr_jax.util import provenance

    design = hand.paper_hand()
    names = objects.NAMES[: args.objects]
    scenes = [scene.compile_scene(design, objects.load(n)).scene for n in names]
    n_obj = len(scenes)
    fn = evaluate.energy_fn(
        scene.stack_scenes(scenes),
        jnp.broadcast_to(design.lower, (n_obj, 24)),
        jnp.broadcast_to(design.upper, (n_obj, 24)),
    )
    space = anneal.search_space(design)
    keys = jnp.stack([jax.random.key(i) for i in range(n_obj)])
    rows = []
    for chains, per_turn in ((c, m) for c in args.chains for m in args.tries_per_turn):
        secs, turns, draws, legal = [], [], [], []
        for steps in steps_list:

            def go(seed, steps=steps, chains=chains, per_turn=per_turn):
                chain = anneal.ChainSettings(
                    n_steps=steps, init="random_legal", tries_per_turn=per_turn
                )
                r = planner.plan(
                    jax.vmap(lambda k: jax.random.fold_in(k, seed))(keys),
                    fn,
                    space,
                    planner.PlanSettings(chains, chain),
                )
                return jax.block_until_ready(r)

            if not args.no_warm_up:
                go(0)
            t0 = time.perf_counter()
            res = go(1)
            secs.append(time.perf_counter() - t0)
            n_draws = np.asarray(res.n_draws)  # (objects, chains)
            # one try per turn: the loop's turns are its chain's with the most draws
            turns.append(int(n_draws.max()) if per_turn == 1 else None)
            draws.append(float(n_draws.mean()))
            legal.append(float(np.mean(np.asarray(res.legal_rate))))
        ds = np.diff(steps_list).astype(float)
        per_iter = np.diff(secs) / ds
        row = {
            "objects": n_obj,
            "chains_per_object": chains,
            "tries_per_turn": per_turn,
            "states_per_turn": n_obj * chains * per_turn,
            "steps": steps_list,
            "seconds": secs,
            "loop_turns": turns,
            "mean_draws": draws,
            "legal_rate": legal,
            # slopes between consecutive step counts: the cost of the iterations in between
            "seconds_per_iteration": per_iter.tolist(),
            "turns_per_iteration": None if per_turn > 1 else (np.diff(turns) / ds).tolist(),
            "mean_draws_per_iteration": (np.diff(draws) / ds).tolist(),
            "seconds_per_turn": None
            if per_turn > 1
            else (np.diff(secs) / np.maximum(np.diff(turns), 1)).tolist(),
            "paper_design_planning_s_est": float(per_iter[0]) * anneal.graspit_steps(125_000),
            "warm": not args.no_warm_up,
            "device": provenance.device_name(),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
        }
        print(json.dumps(row), flush=True)
        rows.append(row)
    if args.hlo:
        # plan's own program, compiled whole (keys and energy function as arguments, so the
        # scenes are traced, not constants): the loop body's kernels as plan runs them
        chain = anneal.ChainSettings(
            n_steps=steps_list[0], init="random_legal", tries_per_turn=args.tries_per_turn[0]
        )
        settings = planner.PlanSettings(args.chains[0], chain)

        def program(k, f):
            return planner.plan(k, f, space, settings)

        compiled = jax.jit(program).lower(keys, fn).compile()
        Path(args.hlo).write_text(compiled.as_text())
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
