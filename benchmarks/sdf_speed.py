"""Object-field point queries per second under jit + vmap (was tests/test_sdf.py::test_speed_report).

    python benchmarks/sdf_speed.py [--batch 4096] [--points 28] [--repeats 5] [--objects ...]

Prints a table: object, kernel (signed_distance, distance_and_normal), points/s; compilation
is timed apart (``lower().compile()``). Timings belong here, not in the tests.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.model import objects, sdf


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--points", type=int, default=28, help="points per batch row (hand spheres)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--objects", nargs="+", default=["two_liter_bottle", "coffee_cup"])
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(args.batch, args.points, 3)) * 0.05 + np.array([0, 0, 0.05])
    pts = jnp.asarray(pts, jnp.float32)
    print(f"device: {jax.devices()[0].device_kind}; batch {args.batch} x {args.points} points")
    print(f"| {'object':18s} | {'kernel':20s} | compile s | points/s |")
    print(f"|{'-' * 20}|{'-' * 22}|-----------|----------|")
    for name in args.objects:
        field = objects.load(name).field
        for fn in (sdf.signed_distance, sdf.distance_and_normal):
            f = jax.jit(jax.vmap(jax.vmap(lambda q, fn=fn, field=field: fn(field, q))))
            t = time.perf_counter()
            compiled = f.lower(pts).compile()
            compile_s = time.perf_counter() - t
            jax.block_until_ready(compiled(pts))
            t = time.perf_counter()
            for _ in range(args.repeats):
                jax.block_until_ready(compiled(pts))
            rate = args.repeats * pts.shape[0] * pts.shape[1] / (time.perf_counter() - t)
            print(f"| {name:18s} | {fn.__name__:20s} | {compile_s:9.2f} | {rate:8.3g} |")


if __name__ == "__main__":
    main()
