"""Build time of a user mesh's distance grid (:func:`atr_jax.model.sdf.grid_from_mesh`), old vs new.

    python benchmarks/sdf_build.py [--faces 25600 81920] [--resolution 64] [--skip-brute]

For tori of the given face counts (a mesh with a hole: several loops per slice) it times the
brute force (every grid point against every face, :func:`atr_jax.model.sdf.mesh_signed_distance`,
plus the inside test against every face per column) and the fast path of ``grid_from_mesh``
(block-culled distances, per-column culled inside test), compilation included, without the
disk cache, and checks that both give the same grid. Prints a markdown row per mesh.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import trimesh

from atr_jax.model import sdf


def torus(n_faces: int) -> trimesh.Trimesh:
    minor = max(8, int(round(math.sqrt(n_faces / 4))))
    major = max(8, int(round(n_faces / (2 * minor))))
    return trimesh.creation.torus(
        major_radius=0.05, minor_radius=0.015, major_sections=major, minor_sections=minor
    )


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--faces", type=int, nargs="+", default=[25_600, 81_920])
    p.add_argument("--resolution", type=int, default=64)
    p.add_argument("--skip-brute", action="store_true")
    args = p.parse_args(argv)
    print("| faces | grid | brute force s (distance + inside) | new s | same values |")
    print("|---|---|---|---|---|")
    for n in args.faces:
        mesh = torus(n)
        t = time.perf_counter()
        grid = sdf.grid_from_mesh(mesh, resolution=args.resolution, cache=False)
        new = time.perf_counter() - t
        values = np.asarray(grid.values)
        brute, same = "-", "-"
        if not args.skip_brute:
            v = np.asarray(mesh.vertices, np.float64)
            f = np.asarray(mesh.faces, np.int64)
            lo, spacing = np.asarray(grid.origin, np.float64), None
            lo = v.min(0) - 0.01
            hi = v.max(0) + 0.01
            spacing = float((hi - lo).max() / (args.resolution - 1))
            shape = values.shape
            axes = [lo[i] + spacing * np.arange(shape[i]) for i in range(3)]
            pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            t = time.perf_counter()
            dist = sdf.mesh_signed_distance(v, f, pts, signed=False).reshape(shape)
            t_dist = time.perf_counter() - t
            jitter = spacing * np.array([math.pi, math.e]) * 1e-4
            inside = sdf.inside_by_columns(v, f, axes, jitter)
            t_all = time.perf_counter() - t
            ref = np.where(inside, -dist, dist).astype(np.float32)
            brute = f"{t_all:.1f} ({t_dist:.1f} + {t_all - t_dist:.1f})"
            same = (
                "bit for bit"
                if np.array_equal(ref, values)
                else f"max diff {np.abs(ref - values).max():.2e} m"
            )
        print(
            f"| {len(mesh.faces):,} | {'x'.join(map(str, values.shape))} | {brute} | {new:.2f} | {same} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
