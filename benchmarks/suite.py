"""The whole benchmark suite in one command.

    python benchmarks/suite.py --size cpu --out benchmarks/results/cpu
    python benchmarks/suite.py --size gpu --out benchmarks/results/h100

Same as ``atr-jax bench suite --size ... --out ...``: energy evaluations/s, annealing
chain-iterations/s, autograsp grasps/s, epsilon against scipy qhull, one whole ATR iteration,
annealing against the chain count and the device count. Writes ``results.json`` (rows +
machine info), ``results.md`` (tables with GraspIt's numbers) and PNG plots into ``--out``,
and prints the tables. Sizes: ``tiny`` (the test's), ``cpu`` (sized for a 2-core CPU),
``gpu`` (sized for one H100); a run's wall times are in its ``results.md``. See
:func:`atr_jax.bench.run_suite`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="cpu", choices=("tiny", "cpu", "gpu"))
    p.add_argument("--out", default=None, help="output folder (default benchmarks/results/<size>)")
    p.add_argument("--stages", nargs="+", default=None, help="a subset of the stages")
    p.add_argument("--max-chains", type=int, default=None, help="truncate the chain sweep")
    p.add_argument("--devices", type=int, default=None, help="largest device count of the sweep")
    p.add_argument("--device-mode", default="auto", choices=("auto", "inprocess", "subprocess"))
    p.add_argument("--object", default="two_liter_bottle")
    p.add_argument("--platform", default=None, help="JAX platform (cpu, cuda); default: JAX's")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.platform:
        os.environ["JAX_PLATFORMS"] = args.platform
    try:
        from atr_jax import bench
    except ImportError:  # run from a checkout without installing: the repo root
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from atr_jax import bench

    out = args.out or str(Path(__file__).resolve().parent / "results" / args.size)
    options = bench.SuiteOptions(
        stages=args.stages and tuple(args.stages),
        max_chains=args.max_chains,
        devices=args.devices,
        device_mode=args.device_mode,
        object_name=args.object,
    )
    res = bench.run_suite(args.size, out, options)
    print(f"wrote {', '.join(res['files'])} in {out}/ ({res['wall_s']:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
