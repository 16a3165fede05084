"""Kernel benchmarks: ``atr-jax bench energy|anneal|quality|autograsp|all``.

Compilation is timed apart (``jit(...).lower(...).compile()``), then the compiled call is run
until at least ``min_seconds`` have passed (``block_until_ready``). Each row is a dict with at
least ``name``, ``batch``, the rate (``evals_per_s``, ``iterations_per_s`` or ``grasps_per_s``)
and ``device``; ``--json`` prints one JSON object per line.

:func:`run_suite` (``atr-jax bench suite`` / ``python benchmarks/suite.py``) measures all of
them in one run, plus one whole ATR iteration, annealing throughput against the chain count and
the device count, and writes ``results.json``, ``results.md`` and PNG plots.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import jax
import numpy as np

from atr_jax import fileio, provenance

GRASPIT_REFERENCE = {
    "anneal iterations/s (one chain)": 1_000,
    "energy evaluations/s": "5.5-7.6e3",
    "epsilon grasps/s (qhull)": "45-82",
    "125,000-iteration plan": "122 s",
}


def _time(compiled, args, min_seconds: float = 1.0, max_reps: int = 1000) -> float:
    jax.block_until_ready(compiled(*args))
    reps, t0 = 0, time.perf_counter()
    while True:
        jax.block_until_ready(compiled(*args))
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= min_seconds or reps >= max_reps:
            return dt / reps


def _scene(object_name: str):
    from atr_jax import objects, scene

    return scene.compile_scene(None, objects.load(object_name)).scene


def _states(design, n: int, seed: int = 0):
    from atr_jax import anneal

    space = anneal.search_space(design)
    keys = jax.random.split(jax.random.key(seed), n)
    return jax.vmap(lambda k: anneal.initial_state(k, space, "random"))(keys)


def bench_energy(batches=(256, 4096, 65536), object_name="two_liter_bottle", min_seconds=1.0):
    """Contact energy + legality evaluations per second."""
    from atr_jax import evaluate, hand

    sc, design = _scene(object_name), hand.paper_hand()
    fn = jax.jit(jax.vmap(evaluate.state_energy, in_axes=(None, None, None, 0)))
    rows = []
    for b in batches:
        x = _states(design, b)
        t0 = time.perf_counter()
        compiled = fn.lower(sc, design.lower, design.upper, x).compile()
        compile_s = time.perf_counter() - t0
        dt = _time(compiled, (sc, design.lower, design.upper, x), min_seconds)
        rows.append(
            {
                "name": "energy",
                "batch": b,
                "evals_per_s": b / dt,
                "seconds": dt,
                "compile_s": compile_s,
                "device": provenance.device_name(),
                "object": object_name,
            }
        )
    return rows


def bench_anneal(batches=(64, 1024), steps=1000, object_name="two_liter_bottle"):
    """GraspIt-schedule annealing iterations per second (all chains together and per chain)."""
    from atr_jax import anneal, evaluate, hand

    sc, design = _scene(object_name), hand.paper_hand()
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    space = anneal.search_space(design)
    rows = []
    for b in batches:
        t0 = time.perf_counter()
        jax.block_until_ready(
            anneal.plan(jax.random.key(0), fn, space, b, steps, init="random_legal").best_energy
        )
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = anneal.plan(jax.random.key(1), fn, space, b, steps, init="random_legal")
        jax.block_until_ready(res.best_energy)
        dt = time.perf_counter() - t0
        rows.append(
            {
                "name": "anneal",
                "batch": b,
                "steps": steps,
                "iterations_per_s": b * steps / dt,
                "legal_rate": float(np.mean(np.asarray(res.legal_rate))),
                "seconds": dt,
                "compile_s": max(first - dt, 0.0),
                "device": provenance.device_name(),
                "median_best_energy": float(np.median(np.asarray(res.best_energy))),
            }
        )
    return rows


def bench_autograsp(batches=(64, 512), object_name="two_liter_bottle", steps=300):
    """Autograsp + epsilon of planned preshapes, grasps per second."""
    from atr_jax import anneal, autograsp, evaluate, hand

    sc, design = _scene(object_name), hand.paper_hand()
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    space = anneal.search_space(design)
    plan = anneal.plan(jax.random.key(0), fn, space, max(batches), steps, init="random_legal")
    rows = []
    params = autograsp.AutograspParams()
    for b in batches:
        x = plan.best_x[:b]
        t0 = time.perf_counter()
        compiled = evaluate.grasp_and_score.lower(
            sc, x, design.lower, design.upper, params
        ).compile()
        compile_s = time.perf_counter() - t0
        dt = _time(compiled, (sc, x, design.lower, design.upper, params), 0.5, 5)
        rows.append(
            {
                "name": "autograsp",
                "batch": b,
                "grasps_per_s": b / dt,
                "seconds": dt,
                "compile_s": compile_s,
                "device": provenance.device_name(),
            }
        )
    return rows


def bench_hold(batches=(16,), object_name="two_liter_bottle", steps=None, c_backend=True):
    """MJX hold check (:mod:`atr_jax.hold`) of autograsped preshapes, grasps per second (each
    grasp = settle + 6 gravity directions; ``steps`` overrides the shake steps), then (with
    ``c_backend``) the MuJoCo C backend on the same grasps, with the verdicts' agreement."""
    from atr_jax import anneal, autograsp, evaluate, hand, hold, objects

    sc, design = _scene(object_name), hand.paper_hand()
    obj = objects.load(object_name)
    params = hold.HoldParams() if steps is None else hold.HoldParams(shake_steps=int(steps))
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    plan = anneal.plan(
        jax.random.key(0), fn, anneal.search_space(design), max(batches), 50, init="random_legal"
    )
    g, _ = evaluate.grasp_and_score(
        sc, plan.best_x, design.lower, design.upper, autograsp.AutograspParams()
    )
    wrist = np.concatenate([np.asarray(g.wrist_rot), np.asarray(g.wrist_pos)[:, :, None]], axis=2)
    hm = hold.hold_model(design, obj, params=params)
    sim = hold.simulator(hm, params)
    rows = []
    for b in batches:
        qpos, ctrl = hold.initial_state(hm, np.asarray(g.q)[:b], wrist[:b])
        t0 = time.perf_counter()
        jax.block_until_ready(sim(qpos, ctrl))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = jax.block_until_ready(sim(qpos, ctrl))
        dt = time.perf_counter() - t0
        rows.append(
            {
                "name": "hold",
                "backend": "mjx",
                "batch": b,
                "object": object_name,
                "grasps_per_s": b / dt,
                "sim_steps_per_s": b * 6 * (params.settle_steps + params.shake_steps) / dt,
                "seconds": dt,
                "compile_s": max(first - dt, 0.0),
                "hold_fraction": float(np.mean(np.asarray(res.holds))),
                "device": provenance.device_name(),
            }
        )
        if c_backend:  # the MuJoCo C reference on the host, same grasps and protocol
            t0 = time.perf_counter()
            ref = hold.check(
                design, obj, np.asarray(g.q)[:b], wrist[:b], params=params, backend="c"
            )
            dt = time.perf_counter() - t0
            rows.append(
                {
                    "name": "hold",
                    "backend": "c",
                    "batch": b,
                    "object": object_name,
                    "grasps_per_s": b / dt,
                    "sim_steps_per_s": b * 6 * (params.settle_steps + params.shake_steps) / dt,
                    "seconds": dt,
                    "compile_s": 0.0,
                    "hold_fraction": float(np.mean(ref["holds"])),
                    "agreement_with_mjx": float(np.mean(ref["holds"] == np.asarray(res.holds))),
                    "device": "cpu (MuJoCo C, one thread)",
                }
            )
    return rows


def bench_quality_rows(batches=(1024, 4096)):
    from atr_jax import quality

    return quality.bench_quality(batch_sizes=batches)


def run(
    what: str, batches=None, json_lines: bool = False, object_name="two_liter_bottle", steps=None
):
    rows = []
    kw = {} if batches is None else {"batches": tuple(batches)}
    if what in ("energy", "all"):
        rows += _emit(bench_energy(object_name=object_name, **kw), json_lines)
    if what in ("anneal", "all"):
        rows += _emit(bench_anneal(object_name=object_name, steps=steps or 1000, **kw), json_lines)
    if what in ("autograsp", "all"):
        rows += _emit(bench_autograsp(object_name=object_name, **kw), json_lines)
    if what in ("quality", "all"):
        rows += _emit(bench_quality_rows(**kw), json_lines)
    if what == "hold":  # not in "all": MJX compiles for minutes on a CPU
        rows += _emit(bench_hold(object_name=object_name, steps=steps, **kw), json_lines)
    return rows


def _emit(rows, json_lines):
    if json_lines:
        for r in rows:
            print(json.dumps(r), flush=True)
    return rows


def format_table(rows) -> str:
    """A plain-text table of benchmark rows."""
    cols = [
        "name",
        "batch",
        "evals_per_s",
        "iterations_per_s",
        "grasps_per_s",
        "compile_s",
        "device",
    ]
    cols = [c for c in cols if any(c in r for r in rows)]

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    table = [cols] + [[fmt(r.get(c, "")) for c in cols] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(cols))]
    lines = ["  ".join(cell.rjust(w) for cell, w in zip(row, widths, strict=True)) for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- the suite

SUITE_STAGES = (
    "energy",
    "anneal",
    "autograsp",
    "quality",
    "atr_iteration",
    "chain_scaling",
    "device_scaling",
)
_GRASPIT = {  # numeric forms of GRASPIT_REFERENCE (ranges as (low, high))
    "energy": (5.5e3, 7.6e3),
    "anneal_one_chain": 1.0e3,
    "qhull": (45.0, 82.0),
    "plan_125k_s": 122.0,
}


@dataclasses.dataclass(frozen=True)
class SuiteSize:
    """The sizes of one :func:`run_suite` run (presets: :data:`SUITE_SIZES`).

    Attributes:
      energy_batches, energy_min_seconds: ``bench_energy`` batches (also the evals/s vs batch
        sweep) and how long each compiled call is repeated.
      anneal_batches, anneal_steps: ``bench_anneal`` (``init="random_legal"``).
      autograsp_batches, autograsp_steps: ``bench_autograsp`` and its planning steps.
      quality_batches, quality_n_qhull, quality_repeats: ``quality.bench_quality``.
      atr_config: :class:`atr_jax.config.RunConfig` fields of the timed ATR iteration
        (``max_iterations = 0``: the original design only).
      chain_counts, chain_steps, chain_chunk, chain_min_seconds: the chain-count sweep
        (``init="default"``; counts above ``chain_chunk`` run in chunks of that size).
      device_chains, device_steps: the device-count sweep's fixed problem (strong scaling).
      cpu_devices: devices of the sweep on a CPU (forced host devices).
    """

    name: str
    energy_batches: tuple[int, ...]
    energy_min_seconds: float
    anneal_batches: tuple[int, ...]
    anneal_steps: int
    autograsp_batches: tuple[int, ...]
    autograsp_steps: int
    quality_batches: tuple[int, ...]
    quality_n_qhull: int
    quality_repeats: int
    atr_config: dict
    chain_counts: tuple[int, ...]
    chain_steps: int
    chain_chunk: int
    chain_min_seconds: float
    device_chains: int
    device_steps: int
    cpu_devices: int

    def replace(self, **changes) -> SuiteSize:
        return dataclasses.replace(self, **changes)


SUITE_SIZES: dict[str, SuiteSize] = {
    # The test's size (~1-2 min on the 2-core CPU, nearly all of it compilation). Shapes are
    # shared between stages (16 chains x 20 steps) so that compilations are reused.
    "tiny": SuiteSize(
        name="tiny",
        energy_batches=(64,),
        energy_min_seconds=0.2,
        anneal_batches=(16,),
        anneal_steps=20,
        autograsp_batches=(16,),
        autograsp_steps=20,
        quality_batches=(64,),
        quality_n_qhull=16,
        quality_repeats=1,
        atr_config={"objects": ("two_liter_bottle",), "n_chains": 16, "n_steps": 20, "top_k": 4},
        chain_counts=(16, 64),
        chain_steps=20,
        chain_chunk=16,
        chain_min_seconds=0.1,
        device_chains=16,
        device_steps=20,
        cpu_devices=2,
    ),
    # A few minutes on the 2-core CPU; the chain sweep stops at 1e4 chains.
    "cpu": SuiteSize(
        name="cpu",
        energy_batches=(256, 4096, 65536),
        energy_min_seconds=1.0,
        anneal_batches=(64, 256),
        anneal_steps=200,
        autograsp_batches=(64,),
        autograsp_steps=200,
        quality_batches=(1024, 4096),
        quality_n_qhull=100,
        quality_repeats=3,
        atr_config={
            "objects": ("two_liter_bottle", "aerosol_can"),
            "n_chains": 12,
            "n_steps": 200,
            "top_k": 4,
        },
        chain_counts=(100, 1000, 10_000),
        chain_steps=50,
        chain_chunk=1000,
        chain_min_seconds=0.5,
        device_chains=256,
        device_steps=50,
        cpu_devices=4,
    ),
    # One H100 (<= ~6 min with compilations): big batches and the 1e2..1e6 chain sweep.
    "gpu": SuiteSize(
        name="gpu",
        energy_batches=(256, 4096, 65536, 1 << 20),
        energy_min_seconds=0.5,
        anneal_batches=(1024, 16384),
        anneal_steps=1000,
        autograsp_batches=(1024, 16384),
        autograsp_steps=1000,
        quality_batches=(4096, 65536),
        quality_n_qhull=200,
        quality_repeats=3,
        atr_config={"n_chains": 100, "n_steps": 2000, "top_k": 10, "batch_objects": True},
        chain_counts=(100, 1000, 10_000, 100_000, 1_000_000),
        chain_steps=100,
        chain_chunk=1 << 18,
        chain_min_seconds=0.5,
        device_chains=65536,
        device_steps=100,
        cpu_devices=4,
    ),
}


def _error_row(name: str, exc: BaseException, **fields) -> dict:
    msg = str(exc).strip().splitlines()
    return {
        "name": name,
        **fields,
        "error": f"{type(exc).__name__}: {msg[0][:300] if msg else ''}".strip(),
        "device": provenance.device_name(),
    }


def _per_batch(name: str, fn, batches, **kw) -> list[dict]:
    """``fn(batches=(b,), **kw)`` for each batch; a failing batch becomes an error row."""
    rows = []
    for b in batches:
        try:
            rows += fn(batches=(b,), **kw)
        except Exception as e:  # noqa: BLE001 - recorded, the suite goes on
            rows.append(_error_row(name, e, batch=int(b)))
    return rows


def _device_counts(n: int) -> list[int]:
    """1, 2, 4, ... up to ``n``, and ``n`` itself."""
    counts = [1 << i for i in range(int(math.log2(max(n, 1))) + 1) if (1 << i) <= n]
    return counts + ([n] if n not in counts else [])


class _Anneal:
    """The planner of the scaling sweeps: one object, GraspIt's schedule, ``init="default"``
    (GraspIt's start; the 32-draw legal start of ``"random_legal"`` would add ~32 energy
    evaluations per chain to a few-step run). Remembers which chunk shapes it compiled."""

    def __init__(self, object_name: str):
        from atr_jax import anneal, evaluate, hand

        sc, design = _scene(object_name), hand.paper_hand()
        self.fn = evaluate.energy_fn(sc, design.lower, design.upper)
        self.space = anneal.search_space(design)
        self.compiled: set = set()

    def plan(self, seed, n, steps, chunk, mesh):
        from atr_jax import anneal

        return anneal.plan(
            jax.random.key(seed),
            self.fn,
            self.space,
            n,
            steps,
            chunk_size=chunk,
            init="default",
            mesh=mesh,
        )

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
            rows.append(_error_row("chain_scaling", e, chains=int(n), steps=int(steps)))
    return rows


def _add_efficiency(rows: list[dict]) -> list[dict]:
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
    from atr_jax import parallel

    a = _Anneal(object_name)
    rows = []
    for d in counts:
        try:
            if d > jax.device_count():
                raise ValueError(f"{d} devices requested, {jax.device_count()} present")
            mesh = parallel.chain_mesh(jax.devices()[:d])
            rows.append(a.point("device_scaling", chains, steps, chains, mesh, min_seconds))
        except Exception as e:  # noqa: BLE001 - recorded, the sweep goes on
            rows.append(_error_row("device_scaling", e, devices=int(d), chains=int(chains)))
        if note:
            rows[-1]["note"] = note
    return _add_efficiency(rows)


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
        counts=_device_counts(n_devices),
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
    code = "import sys; from atr_jax import bench; bench._device_worker(sys.argv[1], sys.argv[2])"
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


def bench_atr_iteration(config_fields: dict, mesh=None) -> list[dict]:
    """One whole ATR iteration (``atr.run`` with ``max_iterations = 0``: plan, autograsp,
    epsilon, rank on every object of the original design), run twice in fresh directories:
    the first call includes compilation (and the scenes' set-up), the second is warm; the
    per-stage seconds (plan, grasp, rank) are the warm report's ``timings``."""
    from atr_jax import atr
    from atr_jax import config as config_lib

    fields = dict(config_fields)
    if "objects" in fields:
        fields["objects"] = tuple(fields["objects"])
    cfg = config_lib.RunConfig(**{"preset": "custom", **fields, "max_iterations": 0}).validate()
    runs = []
    for _ in range(2):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            report = atr.run(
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
        "graspit_planning_s_est": n_obj * cfg.n_chains * n_steps / _GRASPIT["anneal_one_chain"],
        "device": provenance.device_name(),
    }
    return [row]


# ----------------------------------------------------------------------------- machine info


def machine_info() -> dict:
    """Device, host and software facts recorded with every suite run."""
    devs = jax.devices()
    info = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "platform": devs[0].platform,
        "device_kind": devs[0].device_kind,
        "device_count": jax.device_count(),
        "local_device_count": jax.local_device_count(),
        "process_count": jax.process_count(),
        "cpu_model": provenance.cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "hostname": platform.node(),
        # a copy without .git (e.g. on a remote device machine) may name it in the environment
        "git_commit": provenance.git_commit(),
        "versions": provenance.versions(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    info["git_dirty"] = provenance.git_dirty()
    try:
        stats = devs[0].memory_stats() or {}
        if "bytes_limit" in stats:
            info["device_memory_gib"] = stats["bytes_limit"] / 2**30
    except Exception:  # noqa: BLE001 - CPU devices may not report memory
        pass
    try:
        kb = next(
            int(line.split()[1])
            for line in Path("/proc/meminfo").read_text().splitlines()
            if line.startswith("MemTotal")
        )
        info["host_memory_gib"] = kb / 2**20
    except (OSError, StopIteration, ValueError):
        pass
    return info


# ----------------------------------------------------------------------------- suite runner


def _clean(obj):
    """JSON-safe copy: non-finite floats become None, numpy scalars plain numbers."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run_suite(
    size: str | SuiteSize = "cpu",
    out_dir=None,
    *,
    stages=None,
    max_chains: int | None = None,
    devices: int | None = None,
    device_mode: str = "auto",
    object_name: str = "two_liter_bottle",
    progress=_stderr,
    print_table: bool = True,
) -> dict:
    """Measure the whole benchmark suite; write ``results.json``, ``results.md`` and plots.

    Args:
      size: "tiny" (the test), "cpu" (a few minutes on 2 cores), "gpu" (one H100) or a
        :class:`SuiteSize`.
      out_dir: output folder (created); None writes nothing.
      stages: a subset of :data:`SUITE_STAGES` (default: all).
      max_chains: drop chain counts above this from the chain sweep.
      devices: the device sweep's largest device count (default: every device; on a CPU the
        size's ``cpu_devices`` forced host devices).
      device_mode: "auto" (in this process if it has enough devices, else - CPU only - in a
        subprocess with forced host devices), "inprocess" or "subprocess".
      object_name: the object of the kernel and scaling benchmarks.
      progress: called with one line per stage (default: stderr); None for silence.
      print_table: print the markdown tables to stdout at the end.

    Returns:
      ``{"suite", "size", "machine", "sections": {stage: rows}, "stage_seconds", "wall_s",
      "graspit_reference", "files"}``. A stage or sweep point that fails (e.g. out of memory)
      becomes a row with an ``error`` field; the suite goes on.
    """
    if isinstance(size, str) and size not in SUITE_SIZES:
        raise ValueError(f"suite: unknown size {size!r}; expected one of {tuple(SUITE_SIZES)}")
    sz = SUITE_SIZES[size] if isinstance(size, str) else size
    stages = tuple(SUITE_STAGES if stages is None else stages)
    bad = [s for s in stages if s not in SUITE_STAGES]
    if bad:
        raise ValueError(f"suite: unknown stage {bad[0]!r}; expected some of {SUITE_STAGES}")
    if device_mode not in ("auto", "inprocess", "subprocess"):
        raise ValueError(
            f"suite: device_mode must be auto, inprocess or subprocess ({device_mode!r})"
        )
    say = progress or (lambda msg: None)
    t_suite = time.perf_counter()
    machine = machine_info()
    counts = tuple(n for n in sz.chain_counts if max_chains is None or n <= max_chains)
    from atr_jax import quality

    def device_sweep():
        on_cpu = jax.devices()[0].platform == "cpu"
        n = devices or (sz.cpu_devices if on_cpu else jax.device_count())
        sub = device_mode == "subprocess" or (
            device_mode == "auto" and on_cpu and jax.device_count() < n
        )
        if sub:
            return bench_device_scaling_subprocess(
                n, sz.device_chains, sz.device_steps, object_name, sz.chain_min_seconds
            )
        n = min(n, jax.device_count())
        note = None
        if on_cpu:
            note = (
                f"{jax.device_count()} host devices share {os.cpu_count()} CPU cores: this "
                "measures the sharding overhead, not added hardware (efficiency <= cores / d)"
            )
        return bench_device_scaling(
            _device_counts(n),
            sz.device_chains,
            sz.device_steps,
            object_name,
            sz.chain_min_seconds,
            note,
        )

    def autograsp():
        try:
            return bench_autograsp(sz.autograsp_batches, object_name, sz.autograsp_steps)
        except Exception:  # noqa: BLE001 - retry batch by batch to find the failing one
            return _per_batch(
                "autograsp",
                bench_autograsp,
                sz.autograsp_batches,
                object_name=object_name,
                steps=sz.autograsp_steps,
            )

    runners = {
        "energy": lambda: _per_batch(
            "energy",
            bench_energy,
            sz.energy_batches,
            object_name=object_name,
            min_seconds=sz.energy_min_seconds,
        ),
        "anneal": lambda: _per_batch(
            "anneal",
            bench_anneal,
            sz.anneal_batches,
            steps=sz.anneal_steps,
            object_name=object_name,
        ),
        "autograsp": autograsp,
        "quality": lambda: _per_batch(
            "epsilon",
            lambda batches, **kw: quality.bench_quality(batch_sizes=batches, **kw),
            sz.quality_batches,
            n_qhull=sz.quality_n_qhull,
            repeats=sz.quality_repeats,
        ),
        "atr_iteration": lambda: bench_atr_iteration(sz.atr_config),
        "chain_scaling": lambda: bench_chain_scaling(
            counts, sz.chain_steps, sz.chain_chunk, object_name, sz.chain_min_seconds
        ),
        "device_scaling": device_sweep,
    }
    sections: dict[str, list[dict]] = {}
    stage_seconds: dict[str, float] = {}
    for stage in stages:
        say(f"[suite {sz.name}] {stage} ...")
        t0 = time.perf_counter()
        try:
            rows = runners[stage]()
        except Exception as e:  # noqa: BLE001 - a failed stage is a row; the suite goes on
            rows = [_error_row(stage, e)]
            rows[-1]["traceback"] = traceback.format_exc(limit=4)[-2000:]
        stage_seconds[stage] = time.perf_counter() - t0
        sections[stage] = rows
        if out_dir is not None:  # a run killed later still leaves the finished stages
            partial = _suite_results(sz, machine, object_name, sections, stage_seconds)
            fileio.atomic_json(Path(out_dir) / "results.json", {**partial, "partial": True})
        errs = [r["error"] for r in rows if "error" in r]
        say(
            f"[suite {sz.name}] {stage}: {stage_seconds[stage]:.1f} s"
            + (f", {len(errs)} error(s): {errs[0]}" if errs else "")
        )
    machine["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    results = _suite_results(
        sz,
        machine,
        object_name,
        sections,
        stage_seconds,
        wall_s=time.perf_counter() - t_suite,
        graspit_reference=GRASPIT_REFERENCE,
    )
    md = format_suite_markdown(results)
    if out_dir is not None:
        results["files"] = write_suite(results, out_dir, markdown=md)
    if print_table:
        print(md, flush=True)
    return results


def _suite_results(sz, machine, object_name, sections, stage_seconds, **extra) -> dict:
    """The suite's results dict (JSON-safe), also for the partial file after each stage."""
    return _clean(
        {
            "suite": sz.name,
            "size": dataclasses.asdict(sz),
            "machine": machine,
            "object": object_name,
            "sections": sections,
            "stage_seconds": stage_seconds,
            **extra,
        }
    )


def write_suite(results: dict, out_dir, markdown: str | None = None) -> list[str]:
    """Write ``results.json``, ``results.md`` and the PNG plots into ``out_dir`` (a failure
    to plot, e.g. no matplotlib, is recorded in ``results["plot_error"]``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        plots = write_suite_plots(results, out)
    except Exception as e:  # noqa: BLE001 - the measurements are still written
        plots = []
        results = dict(results, plot_error=f"{type(e).__name__}: {e}")
    names = ["results.json", "results.md", *plots]
    results = dict(results, files=names)
    fileio.atomic_write(out / "results.md", markdown or format_suite_markdown(results))
    fileio.atomic_json(out / "results.json", _clean(results))
    return names


# ----------------------------------------------------------------------------- markdown


def _fmt(v, kind="g") -> str:
    if v is None or v == "":
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int) and kind != "e":
        return f"{v:,}"
    if isinstance(v, float):
        if not math.isfinite(v):
            return ""
        if kind == "s":
            return f"{v:.3g}" if v < 100 else f"{v:.0f}"
        if kind == "x":
            return f"{v:.3g}x"
        if kind == "%":
            return f"{100 * v:.0f} %"
        return f"{v:.3g}" if 1e-3 <= abs(v) < 1e4 or v == 0 else f"{v:.2e}"
    return str(v)


def _md_table(rows: list[dict], cols) -> str:
    """``cols``: (key or callable, header, format kind). An ``error`` column appears if needed."""
    cols = list(cols)
    if any("error" in r for r in rows):
        cols.append(("error", "error", "str"))
    head = "| " + " | ".join(h for _, h, _ in cols) + " |"
    sep = "|" + "|".join("---" if k == "str" else "---:" for _, _, k in cols) + "|"
    lines = [head, sep]
    for r in rows:
        cells = []
        for key, _, kind in cols:
            v = key(r) if callable(key) else r.get(key)
            cells.append(_fmt(v, kind).replace("|", "/"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _ratio(rate, ref):
    if rate is None or not isinstance(rate, int | float):
        return None
    mid = sum(ref) / 2 if isinstance(ref, tuple) else ref
    return rate / mid


def _vs(rate_key: str, ref_key: str):
    return (lambda r: _ratio(r.get(rate_key), _GRASPIT[ref_key]), "vs GraspIt", "x")


def _const(text: str, header: str):
    return (lambda r: text, header, "str")


def _device_intro(results, rows) -> str:
    notes = sorted({r["note"] for r in rows if r.get("note")})
    sub = " Subprocess with forced host devices." if any(r.get("subprocess") for r in rows) else ""
    return "efficiency = rate(d) / (d rate(1))." + sub + "".join(f" **Note:** {n}." for n in notes)


# (section, title, intro(results, rows) or None, columns) of :func:`format_suite_markdown`.
_SUITE_TABLES = (
    (
        "energy",
        "## Contact energy + legality (evaluations/s)",
        None,
        [
            ("batch", "batch", "g"),
            ("evals_per_s", "evals/s", "g"),
            ("seconds", "s per call", "g"),
            ("compile_s", "compile s", "s"),
            _const("5.5-7.6e3", "GraspIt evals/s"),
            _vs("evals_per_s", "energy"),
        ],
    ),
    (
        "anneal",
        '## Annealing (GraspIt schedule, `init="random_legal"`)',
        None,
        [
            ("batch", "chains", "g"),
            ("steps", "steps", "g"),
            ("iterations_per_s", "chain-iterations/s", "g"),
            ("legal_rate", "legal rate", "g"),
            ("seconds", "s", "s"),
            ("compile_s", "compile s", "s"),
            (
                lambda r: 125_000 * r["seconds"] / r["steps"] if "seconds" in r else None,
                "125k-iteration plan, all chains (s)",
                "s",
            ),
            _const("1,000 (one chain); 122 s", "GraspIt"),
            _vs("iterations_per_s", "anneal_one_chain"),
        ],
    ),
    (
        "autograsp",
        "## Autograsp + epsilon (grasps/s, planned preshapes)",
        None,
        [
            ("batch", "batch", "g"),
            ("grasps_per_s", "grasps/s", "g"),
            ("seconds", "s per call", "g"),
            ("compile_s", "compile s", "s"),
            _const("45-82 (epsilon alone)", "GraspIt grasps/s"),
        ],
    ),
    (
        "quality",
        "## Epsilon quality (grasps/s) against scipy qhull, same wrench sets",
        None,
        [
            ("name", "method", "str"),
            ("batch", "batch", "g"),
            ("k", "wrenches", "g"),
            ("grasps_per_s", "grasps/s", "g"),
            ("compile_s", "compile s", "s"),
            ("max_rel_err_inside", "max rel. error vs qhull", "e"),
            _const("45-82", "GraspIt (qhull) grasps/s"),
            _vs("grasps_per_s", "qhull"),
        ],
    ),
    (
        "atr_iteration",
        "## One ATR iteration (original design: plan, autograsp, epsilon, rank)",
        lambda results, rows: (
            "Warm timings (the second of two `atr.run` calls); `compile s` = first call - warm "
            "call (compilation and the scenes' first set-up)."
        ),
        [
            ("objects", "objects", "g"),
            ("chains", "chains/object", "g"),
            ("steps", "iterations/chain", "g"),
            ("seconds", "iteration s", "s"),
            ("plan_s", "plan s", "s"),
            ("grasp_s", "grasp s", "s"),
            ("rank_s", "rank s", "s"),
            ("compile_s", "compile s", "s"),
            ("first_wall_s", "first call wall s", "s"),
            ("iterations_per_s", "chain-iterations/s", "g"),
            ("quality_fraction", "quality fraction", "g"),
            ("graspit_planning_s_est", "GraspIt planning s (1,000 it/s)", "s"),
        ],
    ),
    (
        "chain_scaling",
        lambda results: (
            '## Annealing against the chain count (`init="default"`, chunked above '
            f"{results['size'].get('chain_chunk')} chains)"
        ),
        lambda results, rows: (
            "`s per turn` = seconds / (chunks x iterations): an iteration is >= 1 loop turn "
            "(async tries), so this bounds one turn's time from above."
        ),
        [
            ("chains", "chains", "g"),
            ("steps", "steps", "g"),
            ("n_chunks", "chunks", "g"),
            ("iterations_per_s", "chain-iterations/s", "g"),
            ("seconds_per_turn", "s per turn", "g"),
            ("seconds", "s", "s"),
            ("compile_s", "compile s", "s"),
            ("legal_rate", "legal rate", "g"),
            _const("1,000 (one chain)", "GraspIt"),
            _vs("iterations_per_s", "anneal_one_chain"),
        ],
    ),
    (
        "device_scaling",
        "## Annealing against the device count (same problem, `parallel.chain_mesh`)",
        _device_intro,
        [
            ("devices", "devices", "g"),
            ("chains", "chains", "g"),
            ("steps", "steps", "g"),
            ("iterations_per_s", "chain-iterations/s", "g"),
            ("speedup", "speedup", "x"),
            ("efficiency", "efficiency", "%"),
            ("seconds_per_turn", "s per turn", "g"),
            ("compile_s", "compile s", "s"),
        ],
    ),
)


def format_suite_markdown(results: dict) -> str:
    """The suite's tables (one per section, GraspIt's numbers beside the measured ones)."""
    m, sec = results["machine"], results["sections"]
    ver = m.get("versions", {})
    load = m.get("load_average") or []
    load_end = m.get("load_average_end") or []
    commit = m.get("git_commit") or "unknown"
    if m.get("git_dirty"):
        commit += " (+ uncommitted changes)"
    out = [
        f"# atr-jax benchmark suite: size `{results['suite']}`",
        "",
        f"* date: {m.get('date')}, commit {commit}",
        f"* device: {m.get('platform')}:{m.get('device_kind')} x{m.get('device_count')}"
        + (f" ({m['device_memory_gib']:.0f} GiB)" if m.get("device_memory_gib") else ""),
        f"* host: {m.get('cpu_model')}, {m.get('cpu_count')} cores"
        + (f", {m['host_memory_gib']:.0f} GiB" if m.get("host_memory_gib") else "")
        + (f"; load average {load[0]:.2f} at start" if load else "")
        + (f", {load_end[0]:.2f} at end" if load_end else ""),
        f"* jax {ver.get('jax')}, jaxlib {ver.get('jaxlib')}, mujoco {ver.get('mujoco')}, "
        f"mujoco-mjx {ver.get('mujoco-mjx')}, python {ver.get('python')}",
        f"* object: {results.get('object')}; wall time {results.get('wall_s', 0):.0f} s; "
        "compile time is measured apart from execution everywhere",
        "",
    ]
    for key, title, intro, cols in _SUITE_TABLES:
        if key in sec:
            rows = sec[key]
            text = intro(results, rows) if intro else None
            out += [title(results) if callable(title) else title, ""]
            out += [text, ""] if text else []
            out += [_md_table(rows, cols), ""]
    st = results.get("stage_seconds", {})
    if st:
        out += [
            "## Stage wall times (s, including compilation)",
            "",
            "| " + " | ".join(st) + " | total |",
            "|" + "---:|" * (len(st) + 1),
            "| " + " | ".join(f"{v:.1f}" for v in st.values()) + f" | {results['wall_s']:.1f} |",
            "",
        ]
    return "\n".join(out)


# ----------------------------------------------------------------------------- plots


def _ok(rows, *keys):
    return [
        r
        for r in rows
        if "error" not in r
        and all(
            isinstance(r.get(k), int | float) and math.isfinite(r[k]) and r[k] > 0 for k in keys
        )
    ]


def _save(fig, path: Path) -> None:
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    fileio.atomic_write(path, buf.getvalue())


def _no_data(ax):
    ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)


def write_suite_plots(results: dict, out_dir) -> list[str]:
    """``chain_scaling.png``, ``device_scaling.png`` and ``energy_scaling.png`` (Agg, no
    global backend change). Failed rows are left out; an empty plot says "no data"."""
    from matplotlib.figure import Figure

    out, sec = Path(out_dir), results["sections"]
    dev = f"{results['machine'].get('platform')}:{results['machine'].get('device_kind')}"
    names = []

    rows = _ok(sec.get("chain_scaling", []), "chains", "iterations_per_s", "seconds_per_turn")
    fig = Figure(figsize=(9, 3.6))
    a1, a2 = fig.subplots(1, 2)
    if rows:
        x = [r["chains"] for r in rows]
        a1.loglog(x, [r["iterations_per_s"] for r in rows], "o-", label="atr-jax (all chains)")
        a1.axhline(
            _GRASPIT["anneal_one_chain"], color="k", ls="--", lw=0.8, label="GraspIt, 1 chain"
        )
        a1.legend(fontsize=8)
        a2.loglog(x, [r["seconds_per_turn"] for r in rows], "s-", color="C1")
        chunk = results.get("size", {}).get("chain_chunk")
        if chunk and max(x) > chunk:  # above it, a loop turn serves one chunk, not all chains
            for a in (a1, a2):
                a.axvline(chunk, color="0.5", ls=":", lw=0.8)
            a2.annotate(" chunk", (chunk, 0.04), xycoords=("data", "axes fraction"), fontsize=8)
    else:
        _no_data(a1)
        _no_data(a2)
    a1.set(xlabel="chains", ylabel="chain-iterations / s", title="annealing throughput")
    a2.set(xlabel="chains", ylabel="seconds per loop turn", title="loop-turn time")
    fig.suptitle(f"chain-count scaling ({dev})", fontsize=10)
    fig.tight_layout()
    _save(fig, out / "chain_scaling.png")
    names.append("chain_scaling.png")

    rows = _ok(sec.get("device_scaling", []), "devices", "iterations_per_s")
    fig = Figure(figsize=(9, 3.6))
    a1, a2 = fig.subplots(1, 2)
    eff = [r for r in rows if isinstance(r.get("efficiency"), int | float)]
    if eff:
        d = [r["devices"] for r in eff]
        a1.plot(d, [r["efficiency"] for r in eff], "o-")
        a1.axhline(1.0, color="k", ls="--", lw=0.8, label="ideal")
        a1.set_ylim(0, max(1.1, max(r["efficiency"] for r in eff) * 1.1))
        a1.legend(fontsize=8)
        base = eff[0]["iterations_per_s"] / eff[0]["devices"] / eff[0]["efficiency"]
        a2.plot(d, [r["iterations_per_s"] for r in eff], "o-", label="measured")
        a2.plot(d, [base * k for k in d], "k--", lw=0.8, label="linear")
        a2.legend(fontsize=8)
        for a in (a1, a2):
            a.set_xticks(d)
    else:
        _no_data(a1)
        _no_data(a2)
    a1.set(xlabel="devices", ylabel="efficiency rate(d) / (d rate(1))", title="efficiency")
    a2.set(xlabel="devices", ylabel="chain-iterations / s", title="throughput")
    fig.suptitle(f"device-count scaling ({dev})", fontsize=10)
    fig.tight_layout()
    _save(fig, out / "device_scaling.png")
    names.append("device_scaling.png")

    rows = _ok(sec.get("energy", []), "batch", "evals_per_s")
    fig = Figure(figsize=(5, 3.6))
    ax = fig.subplots()
    if rows:
        ax.loglog(
            [r["batch"] for r in rows], [r["evals_per_s"] for r in rows], "o-", label="atr-jax"
        )
        ax.axhspan(*_GRASPIT["energy"], color="0.6", alpha=0.5, label="GraspIt")
        ax.legend(fontsize=8)
    else:
        _no_data(ax)
    ax.set(xlabel="batch", ylabel="evaluations / s", title=f"contact energy + legality ({dev})")
    fig.tight_layout()
    _save(fig, out / "energy_scaling.png")
    names.append("energy_scaling.png")
    return names


__all__ = [
    "SUITE_SIZES",
    "SUITE_STAGES",
    "SuiteSize",
    "bench_anneal",
    "bench_atr_iteration",
    "bench_autograsp",
    "bench_chain_scaling",
    "bench_device_scaling",
    "bench_device_scaling_subprocess",
    "bench_energy",
    "format_suite_markdown",
    "format_table",
    "machine_info",
    "run",
    "run_suite",
    "write_suite",
    "write_suite_plots",
]
