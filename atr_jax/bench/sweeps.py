"""Annealing throughput against the chain count and the device count."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from atr_jax.bench.kernels import error_row, scene_of
from atr_jax.util import provenance


def device_counts(n: int) -> list[int]:
    """1, 2, 4, ... up to ``n``, and ``n`` itself."""
    counts = [1 << i for i in range(int(math.log2(max(n, 1))) + 1) if (1 << i) <= n]
    return counts + ([n] if n not in counts else [])


class _Anneal:
    """The planner of the scaling sweeps: one object, GraspIt's schedule, ``init="default"``
    (GraspIt's start; the 32-draw legal start of ``"random_legal"`` would add ~32 energy
    evaluations per chain to a few-step run). Remembers which chunk shapes it compiled."""

    def __init__(self, object_name: str):
        from atr_jax.grasp import evaluate
        from atr_jax.model import hand
        from atr_jax.planning import anneal

        sc, design = scene_of(object_name), hand.paper_hand()
        self.fn = evaluate.energy_fn(sc, design.lower, design.upper)
        self.space = anneal.search_space(design)
        self.compiled: set = set()

    def plan(self, seed, n, steps, chunk, mesh):
        from atr_jax.planning import anneal, planner

        chain = anneal.ChainSettings(n_steps=steps, init="default")
        settings = planner.PlanSettings(n, chain, chunk_size=chunk)
        return planner.plan(jax.random.key(seed), self.fn, self.space, settings, mesh)

    def point(self, name, n, steps, chunk, mesh=None, min_seconds=0.5, max_reps=20) -> dict:
        """Time ``n`` chains x ``steps`` iterations (chunks of ``chunk``) after a compile call."""
        n_dev = 1 if mesh is None else int(mesh.devices.size)
        c = min(int(chunk), int(n))
        c = -(-c // n_dev) * n_dev  # plan rounds a chunk up to a multiple of the mesh size
        n_chunks = -(-int(n) // c)
        ids = None if mesh is None else tuple(int(d.id) for d in mesh.devices.flat)
        shape_key = (c, int(steps), ids)
        cached = shape_key in self.compiled
        first = 0.0
        if not cached:  # compile (and run) one chunk
            t0 = time.perf_counter()
            jax.block_until_ready(self.plan(0, c, steps, c, mesh).best_energy)
            first = time.perf_counter() - t0
            self.compiled.add(shape_key)
        # The first call of a chunked plan also compiles its small eager ops (slicing and
        # concatenating the chunks' results): a cheap first call is a warm-up, not timed.
        t0 = time.perf_counter()
        res = self.plan(1, n, steps, c, mesh)
        jax.block_until_ready(res.best_energy)
        dt, reps = time.perf_counter() - t0, 1
        if dt < max(5 * min_seconds, 2.0):
            reps, t0 = 0, time.perf_counter()
            while True:
                res = self.plan(1, n, steps, c, mesh)
                jax.block_until_ready(res.best_energy)
                reps += 1
                dt = time.perf_counter() - t0
                if dt >= min_seconds or reps >= max_reps:
                    break
        sec = dt / reps
        return {
            "name": name,
            "chains": int(n),
            "steps": int(steps),
            "chunk": c,
            "n_chunks": n_chunks,
            "devices": n_dev,
            "iterations_per_s": n * steps / sec,
            "seconds": sec,
            # an iteration is >= 1 loop turn (async tries; ~1.01 at legal rate ~0.99), so the
            # time of one turn is at most this:
            "seconds_per_turn": sec / (n_chunks * steps),
            "compile_s": 0.0 if cached else max(first - sec / n_chunks, 0.0),
            "compile_cached": cached,
            "legal_rate": float(np.mean(np.asarray(res.legal_rate))),
            "reps": reps,
            "init": "default",
            "device": provenance.device_name(),
        }


def bench_chain_scaling(
    counts, steps=100, chunk=1 << 18, object_name="two_liter_bottle", min_seconds=0.5
) -> list[dict]:
    """Annealing chain-iterations/s and seconds per loop turn against the chain count."""
    a = _Anneal(object_name)
    rows = []
    for n in counts:
        try:
            rows.append(a.point("chain_scaling", n, steps, chunk, None, min_seconds))
        except Exception as e:  # noqa: BLE001 - e.g. out of memory: recorded, the sweep goes on
            rows.append(error_row("chain_scaling", e, chains=int(n), steps=int(steps)))
    return rows


def add_efficiency(rows: list[dict]) -> list[dict]:
    """Add ``speedup`` and ``efficiency`` (against the one-device row) to device-sweep rows."""
    base = next(
        (r for r in rows if r.get("devices") == 1 and "iterations_per_s" in r and "error" not in r),
        None,
    )
    for r in rows:
        if "iterations_per_s" in r and base is not None:
            r["speedup"] = r["iterations_per_s"] / base["iterations_per_s"]
            r["efficiency"] = r["speedup"] / r["devices"]
    return rows


def bench_device_scaling(
    counts, chains=65536, steps=100, object_name="two_liter_bottle", min_seconds=0.5, note=None
) -> list[dict]:
    """The same annealing problem on ``parallel.chain_mesh(jax.devices()[:d])`` for each ``d``
    in ``counts`` (in this process); ``efficiency = rate(d) / (d rate(1))``."""
    from atr_jax.util import parallel

    a = _Anneal(object_name)
    rows = []
    for d in counts:
        try:
            if d > jax.device_count():
                raise ValueError(f"{d} devices requested, {jax.device_count()} present")
            mesh = parallel.chain_mesh(jax.devices()[:d])
            rows.append(a.point("device_scaling", chains, steps, chains, mesh, min_seconds))
        except Exception as e:  # noqa: BLE001 - recorded, the sweep goes on
            rows.append(error_row("device_scaling", e, devices=int(d), chains=int(chains)))
        if note:
            rows[-1]["note"] = note
    return add_efficiency(rows)


def _device_worker(spec_json: str, out_path: str) -> None:
    """Subprocess entry of the CPU device sweep: rows of :func:`bench_device_scaling` as JSON."""
    spec = json.loads(spec_json)
    rows = bench_device_scaling(**spec)
    Path(out_path).write_text(json.dumps(rows))


def bench_device_scaling_subprocess(
    n_devices: int,
    chains: int,
    steps: int,
    object_name="two_liter_bottle",
    min_seconds=0.5,
    timeout=900.0,
) -> list[dict]:
    """:func:`bench_device_scaling` in a fresh process with ``n_devices`` forced host (CPU)
    devices (``JAX_NUM_CPU_DEVICES`` and ``--xla_force_host_platform_device_count``); the
    forced devices share this machine's cores."""
    note = (
        f"{n_devices} forced host devices share {os.cpu_count()} CPU cores: this measures the "
        "sharding overhead, not added hardware (efficiency <= cores / d)"
    )
    spec = dict(
        counts=device_counts(n_devices),
        chains=int(chains),
        steps=int(steps),
        object_name=object_name,
        min_seconds=float(min_seconds),
        note=note,
    )
    env = dict(os.environ)
    flags = [
        f
        for f in env.get("XLA_FLAGS", "").split()
        if not f.startswith("--xla_force_host_platform_device_count")
    ]
    env["XLA_FLAGS"] = " ".join(flags + [f"--xla_force_host_platform_device_count={n_devices}"])
    env["JAX_NUM_CPU_DEVICES"] = str(n_devices)
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join(
        [str(provenance.package_root())]
        + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    )
    code = (
        "import sys; from atr_jax.bench import sweeps; "
        "sweeps._device_worker(sys.argv[1], sys.argv[2])"
    )
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rows.json"
        proc = subprocess.run(
            [sys.executable, "-c", code, json.dumps(spec), str(out)],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        if proc.returncode != 0 or not out.is_file():
            tail = " | ".join(proc.stderr.strip().splitlines()[-3:])
            raise RuntimeError(f"device-sweep subprocess exited {proc.returncode}: {tail}")
        rows = json.loads(out.read_text())
    for r in rows:
        r["subprocess"] = True
    return rows


__all__ = [
    "add_efficiency",
    "bench_chain_scaling",
    "bench_device_scaling",
    "bench_device_scaling_subprocess",
    "device_counts",
]
