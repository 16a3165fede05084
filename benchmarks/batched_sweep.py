"""Wall time of a batched sweep against the same replicates one after another and one run.

    python benchmarks/batched_sweep.py [--preset smoke] [--seeds 0-2] [--set NAME=V ...]
        [--out DIR] [--json FILE]

Three fresh processes, one after another, each compiling its own programs (a fresh process is
what a user pays): ``atr-jax sweep`` (batched, the default), ``atr-jax sweep --sequential``
and ``atr-jax run --seed <first seed>``, with the same settings (``--set`` fixes a config
field for all three, e.g. ``hold.check=false``). It prints the wall times, the set-up and loop
seconds from the reports, and checks that every batched replicate's results (its report
without timings, kept grasps, energies, solutions) equal the sequential one's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from atr_jax.reports import report


def _timed(argv: list[str]) -> float:
    env = {**os.environ, "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", "cpu")}
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "atr_jax.cli", *argv], check=True, env=env)
    return time.perf_counter() - t


def _report_seconds(run_dir: Path) -> tuple[float, float]:
    r = json.loads((run_dir / "report.json").read_text())
    return float(r["setup_seconds"]), float(r["seconds_total"])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="smoke")
    p.add_argument("--seeds", default="0-2")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--out", default=None, help="folder for the runs (default: a temp folder)")
    p.add_argument("--json", default=None, help="write the numbers here")
    args = p.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="batched_sweep_"))
    out.mkdir(parents=True, exist_ok=True)
    toml = out / "config.toml"
    lines = [f'preset = "{args.preset}"']
    for s in args.set:
        name, _, value = s.partition("=")
        lines.append(f"{name} = {value}")
    toml.write_text("\n".join(lines) + "\n")
    common = ["--config", str(toml), "--quiet"]
    seeds = args.seeds
    first = int(seeds.split(",")[0].split("-")[0])
    walls = {
        "batched": _timed(["sweep", *common, "--seeds", seeds, "--out", str(out / "batched")]),
        "sequential": _timed(
            ["sweep", *common, "--seeds", seeds, "--sequential", "--out", str(out / "sequential")]
        ),
        "single": _timed(["run", *common, "--seed", str(first), "--out", str(out / "single")]),
    }
    names = json.loads((out / "batched" / "sweep.json").read_text())["done"]
    same = all(
        report.run_results(out / "batched" / n) == report.run_results(out / "sequential" / n)
        for n in names
    )
    rows = {}
    for mode in ("batched", "sequential"):
        parts = [_report_seconds(out / mode / n) for n in names]
        rows[mode] = {
            "wall_s": walls[mode],
            "setup_s": sum(a for a, _ in parts),
            "loop_s": sum(b for _, b in parts),
        }
    a, b = _report_seconds(out / "single")
    rows["single"] = {"wall_s": walls["single"], "setup_s": a, "loop_s": b}
    doc = {
        "preset": args.preset,
        "seeds": seeds,
        "set": args.set,
        "modes": rows,
        "batched_equals_sequential": same,
        "replicates": names,
    }
    print(json.dumps(doc, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
