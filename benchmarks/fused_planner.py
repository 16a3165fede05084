"""One paper-preset design planned by the XLA planner and by the fused planner, side by side.

    python benchmarks/fused_planner.py [--planners xla fused] [--chains 100] [--steps 95000]
        [--objects 8] [--seed 0] [--warm] [--fused-tries 1 8 11] [--cuda-blocks 32 128]
        [--layouts 16x1 32x4 32x8 32x32] [--out FILE.json]

The paper preset's planning stage of one ATR iteration: the original hand (Table I) on the
first ``--objects`` objects, ``--chains`` chains each, GraspIt's budget of ``--steps`` legal
iterations (the paper: 95,000, i.e. 125,000 "max steps" from K0), every object in one program
(``batch_objects``), the same keys for both planners. Per planner: compile + first call and
a second, warm call (wall seconds), the chains' loop length (the most iterations of any
chain: the XLA planner runs its while loop that long), mean draws, the mean best energy and
the share of chains under the threshold 15, and how many chains made exactly the same
decisions (draws, legal and accepted iterations) as the first planner's and the same best
energies to the bit (``same_best``), and the microseconds per chain-iteration (the warm call's
seconds over the loop length). ``--cuda-blocks`` adds fused rows with other CUDA thread blocks
(``native.PLAN_CUDA_BLOCK``, set for the row); ``--layouts LANESxSPLIT`` fused rows with
``LANES`` threads per chain in slots of ``SPLIT`` threads per try (``native.PLAN_LANES``,
``native.PLAN_SPLIT``; ``csrc/state.h`` evaluate_split): every layout makes the same decisions,
so with ``--planners fused`` first, ``same_decisions`` and ``same_best`` of each layout's row
must be 1.
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--planners", nargs="+", default=["xla", "fused"])
    p.add_argument("--chains", type=int, default=100)
    p.add_argument("--steps", type=int, default=95_000)
    p.add_argument("--objects", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warm", action="store_true", help="time a second call as well")
    p.add_argument(
        "--fused-tries",
        type=int,
        nargs="*",
        default=[],
        help="extra fused rows with these tries_per_turn (CUDA: threads per chain)",
    )
    p.add_argument(
        "--cuda-blocks",
        type=int,
        nargs="*",
        default=[],
        help="extra fused rows with these CUDA threads per block (default: native.PLAN_CUDA_BLOCK)",
    )
    p.add_argument(
        "--layouts",
        nargs="*",
        default=[],
        help="extra fused rows with these CUDA layouts, LANESxSPLIT (e.g. 32x8)",
    )
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    layouts = []
    for text in args.layouts:
        lanes, _, split = text.partition("x")
        if not (lanes.isdigit() and split.isdigit()):
            p.error(f"--layouts: LANESxSPLIT, got {text!r}")
        layouts.append((int(lanes), int(split)))

    import jax
    import jax.numpy as jnp
    import numpy as np

    from atr_jax.grasp import evaluate
    from atr_jax.model import hand, objects, scene
    from atr_jax.planning import anneal, native, planner
    from atr_jax.util import provenance

    design = hand.paper_hand()
    names = objects.NAMES[: args.objects]
    scenes = [scene.compile_scene(None, objects.load(n)).scene for n in names]
    n_obj = len(scenes)
    fn = evaluate.energy_fn(
        scene.stack_scenes(scenes),
        jnp.broadcast_to(design.lower, (n_obj, design.lower.shape[0])),
        jnp.broadcast_to(design.upper, (n_obj, design.upper.shape[0])),
    )
    space = anneal.search_space(design)
    keys = jax.random.split(jax.random.key(args.seed), n_obj)
    rows, first = [], None
    auto = planner.auto_tries_per_turn()
    default = (native.PLAN_CUDA_BLOCK, native.PLAN_LANES, native.PLAN_SPLIT)
    runs = [(name, auto, default) for name in args.planners]
    runs += [("fused", t, default) for t in args.fused_tries]
    runs += [("fused", auto, (b, *default[1:])) for b in args.cuda_blocks]
    runs += [("fused", auto, (default[0], lanes, split)) for lanes, split in layouts]
    for name, tries, layout in runs:
        if layout != (native.PLAN_CUDA_BLOCK, native.PLAN_LANES, native.PLAN_SPLIT):
            jax.clear_caches()  # the layout is read when the plan is traced
        native.PLAN_CUDA_BLOCK, native.PLAN_LANES, native.PLAN_SPLIT = layout
        block = layout[0]
        chain = anneal.ChainSettings(n_steps=args.steps, init="random_legal", tries_per_turn=tries)
        settings = planner.PlanSettings(args.chains, chain, threshold=15.0, planner=name)
        t0 = time.perf_counter()
        res = planner.plan(keys, fn, space, settings)
        jax.block_until_ready(res.best_energy)
        cold = time.perf_counter() - t0
        warm = None
        if args.warm:
            t0 = time.perf_counter()
            jax.block_until_ready(planner.plan(keys, fn, space, settings).best_energy)
            warm = time.perf_counter() - t0
        best = np.asarray(res.best_energy)
        decisions = np.stack(
            [np.asarray(a) for a in (res.n_draws, res.n_legal, res.n_iterations)], -1
        )
        if first is None:
            first = decisions, best
        loop = int(np.asarray(res.n_iterations).max())
        lanes = layout[1] or native.cuda_lanes(tries, layout[2])
        if jax.default_backend() == "cpu":  # the CPU runs one lane per chain
            lanes, layout = 1, (block, 1, 1)
        row = dict(
            planner=name,
            tries_per_turn=tries,
            cuda_block=block,
            lanes=lanes if name == "fused" else None,
            split=layout[2] if name == "fused" else None,
            seconds=cold,
            warm_seconds=warm,
            loop_length=loop,
            us_per_iteration=1e6 * (cold if warm is None else warm) / max(loop, 1),
            mean_iterations=float(np.asarray(res.n_iterations).mean()),
            mean_draws=float(np.asarray(res.n_draws).mean()),
            mean_best_energy=float(best.mean()),
            under_15=float((best < 15.0).mean()),
            same_decisions=float(np.all(decisions == first[0], axis=-1).mean()),
            same_best=float((best == first[1]).mean()),
        )
        rows.append(row)
        print(json.dumps(row), flush=True)
    device = provenance.device_name()
    print(f"\n# one paper design: {n_obj} objects x {args.chains} chains x {args.steps} legal")
    print(f"# iterations, seed {args.seed}, on {device}")
    print(
        "| planner | tries per turn | CUDA block | lanes x split | s (first call) | s (warm) "
        "| loop length | us / iteration | mean draws | mean best E | < 15 | same decisions "
        "| same best |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        warm = "" if r["warm_seconds"] is None else f"{r['warm_seconds']:.2f}"
        layout = "" if r["lanes"] is None else f"{r['lanes']}x{r['split']}"
        print(
            f"| {r['planner']} | {r['tries_per_turn']} | {r['cuda_block']} | {layout} | "
            f"{r['seconds']:.2f} | {warm} | {r['loop_length']} | {r['us_per_iteration']:.1f} | "
            f"{r['mean_draws']:.0f} | {r['mean_best_energy']:.2f} | {r['under_15']:.3f} | "
            f"{r['same_decisions']:.3f} | {r['same_best']:.3f} |"
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(device=device, args=vars(args), rows=rows), f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
