"""Annealing convergence on one object: best contact energy vs iteration.

    python benchmarks/convergence.py --object two_liter_bottle --chains 64 --steps 20000 \
        --out benchmarks/convergence_bottle.png

Prints the quantiles of the chains' best energy every ``--every`` iterations and the share of
chains below the satisfactory threshold (15), then writes the plot.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from atr_jax.grasp import evaluate
from atr_jax.model import hand, objects, scene
from atr_jax.planning import anneal, planner


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--object", default="two_liter_bottle")
    p.add_argument("--chains", type=int, default=64)
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--every", type=int, default=500)
    p.add_argument("--init", default="random_legal")
    p.add_argument("--k0", type=int, default=anneal.K0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=0)
    p.add_argument("--out", default=None, help="PNG path for the plot")
    p.add_argument("--json", default=None, help="write the trace quantiles as JSON")
    args = p.parse_args(argv)

    design = hand.paper_hand()
    sc = scene.compile_scene(design, objects.load(args.object)).scene
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    params = anneal.AnnealParams()
    if args.k0 != anneal.K0:
        params = params.replace(k0=jax.numpy.int32(args.k0))
    t0 = time.perf_counter()
    chain = anneal.ChainSettings(n_steps=args.steps, init=args.init, record_every=args.every)
    settings = planner.PlanSettings(args.chains, chain, chunk_size=args.chunk or None)
    space = anneal.search_space(design)
    res = planner.plan(jax.random.key(args.seed), fn, space, settings, params=params)
    trace = np.asarray(jax.block_until_ready(res.trace))
    dt = time.perf_counter() - t0
    it = (np.arange(trace.shape[1]) + 1) * args.every
    q = np.nanpercentile(np.where(np.isfinite(trace), trace, np.nan), [10, 50, 90], axis=0)
    below = np.mean(trace < 15.0, axis=0)
    print(
        f"{args.object}: {args.chains} chains x {args.steps} iterations in {dt:.1f} s "
        f"(incl. compile) on {jax.devices()[0].device_kind}"
    )
    print(f"{'iteration':>9} {'p10':>7} {'median':>7} {'p90':>7} {'<15':>5}")
    for j in range(0, len(it), max(1, len(it) // 20)):
        print(f"{it[j]:9d} {q[0, j]:7.2f} {q[1, j]:7.2f} {q[2, j]:7.2f} {below[j]:5.2f}")
    print(
        f"final: median best {np.median(np.asarray(res.best_energy)):.2f}, share < 15: "
        f"{np.mean(np.asarray(res.best_energy) < 15):.2f}, accept {np.mean(np.asarray(res.accept_rate)):.3f}, "
        f"legal {np.mean(np.asarray(res.legal_rate)):.3f}"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "iteration": it.tolist(),
                    "p10": q[0].tolist(),
                    "median": q[1].tolist(),
                    "p90": q[2].tolist(),
                    "share_below_15": below.tolist(),
                    "seconds": dt,
                    "device": jax.devices()[0].device_kind,
                    "chains": args.chains,
                },
                f,
            )
    if args.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.fill_between(it, q[0], q[2], alpha=0.3, label="p10-p90")
        ax.plot(it, q[1], label="median best energy")
        ax.axhline(15.0, color="k", ls="--", lw=0.8, label="threshold 15")
        ax.set_xlabel("iteration")
        ax.set_ylabel("best contact energy (GraspIt units)")
        ax.set_yscale("log")
        ax.set_title(f"{args.object}: {args.chains} chains, GraspIt schedule")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.out, dpi=120)


if __name__ == "__main__":
    main()
