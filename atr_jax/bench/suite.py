"""The benchmark suite: every kernel, one ATR iteration and the scaling sweeps.

The benchmark suite: every kernel, one ATR iteration and the scaling sweeps in one run
(``atr-jax bench suite`` / ``python benchmarks/suite.py``), written as ``results.json``,
``results.md`` and PNG plots."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
import traceback
from pathlib import Path

import jax
import numpy as np

from atr_jax.bench import iteration, kernels, sweeps
from atr_jax.bench.graspit import GRASPIT_REFERENCE
from atr_jax.bench.machine import machine_info
from atr_jax.bench.plots import write_suite_plots
from atr_jax.bench.tables import format_suite_markdown
from atr_jax.util import fileio

SUITE_STAGES = (
    "energy",
    "anneal",
    "autograsp",
    "quality",
    "atr_iteration",
    "chain_scaling",
    "device_scaling",
)


@dataclasses.dataclass(frozen=True)
class SuiteSize:
    """The sizes of one :func:`run_suite` run (presets: :data:`SUITE_SIZES`).

    Attributes:
      energy_batches, energy_min_seconds: ``bench_energy`` batches (also the evals/s vs batch
        sweep) and how long each compiled call is repeated.
      anneal_batches, anneal_steps: ``bench_anneal`` (``init="random_legal"``).
      autograsp_batches, autograsp_steps: ``bench_autograsp`` and its planning steps.
      quality_batches, quality_n_qhull, quality_repeats: ``bench_quality``.
      atr_config: :class:`atr_jax.atr.config.RunConfig` fields of the timed ATR iteration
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
    # The test's size: nearly all of its time is compilation, so shapes are shared between
    # stages (16 chains x 20 steps) and compilations are reused.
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
    # Sized for a 2-core CPU; the chain sweep stops at 1e4 chains.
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
    # Sized for one H100: big batches and the 1e2..1e6 chain sweep.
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


def json_safe(obj):
    """JSON-safe copy: non-finite floats become None, numpy scalars plain numbers."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


@dataclasses.dataclass(frozen=True)
class SuiteOptions:
    """What one :func:`run_suite` run measures, beside its :class:`SuiteSize`.

    Attributes:
      stages: a subset of :data:`SUITE_STAGES` (None: all).
      max_chains: drop chain counts above this from the chain sweep.
      devices: the device sweep's largest device count (None: every device; on a CPU the
        size's ``cpu_devices`` forced host devices).
      device_mode: "auto" (in this process if it has enough devices, else - CPU only - in a
        subprocess with forced host devices), "inprocess" or "subprocess".
      object_name: the object of the kernel and scaling benchmarks.
    """

    stages: tuple[str, ...] | None = None
    max_chains: int | None = None
    devices: int | None = None
    device_mode: str = "auto"
    object_name: str = "two_liter_bottle"

    def checked_stages(self) -> tuple[str, ...]:
        """The stages to run; raises ValueError on an unknown stage or device mode."""
        stages = tuple(SUITE_STAGES if self.stages is None else self.stages)
        bad = [s for s in stages if s not in SUITE_STAGES]
        if bad:
            raise ValueError(f"suite: unknown stage {bad[0]!r}; expected some of {SUITE_STAGES}")
        if self.device_mode not in ("auto", "inprocess", "subprocess"):
            raise ValueError(
                f"suite: device_mode must be auto, inprocess or subprocess ({self.device_mode!r})"
            )
        return stages


def _device_sweep(sz: SuiteSize, opt: SuiteOptions) -> list[dict]:
    on_cpu = jax.devices()[0].platform == "cpu"
    n = opt.devices or (sz.cpu_devices if on_cpu else jax.device_count())
    sub = opt.device_mode == "subprocess" or (
        opt.device_mode == "auto" and on_cpu and jax.device_count() < n
    )
    if sub:
        return sweeps.bench_device_scaling_subprocess(
            n, sz.device_chains, sz.device_steps, opt.object_name, sz.chain_min_seconds
        )
    n = min(n, jax.device_count())
    note = None
    if on_cpu:
        note = (
            f"{jax.device_count()} host devices share {os.cpu_count()} CPU cores: this "
            "measures the sharding overhead, not added hardware (efficiency <= cores / d)"
        )
    return sweeps.bench_device_scaling(
        sweeps.device_counts(n),
        sz.device_chains,
        sz.device_steps,
        opt.object_name,
        sz.chain_min_seconds,
        note,
    )


def _autograsp(sz: SuiteSize, opt: SuiteOptions) -> list[dict]:
    try:
        return kernels.bench_autograsp(sz.autograsp_batches, opt.object_name, sz.autograsp_steps)
    except Exception:  # noqa: BLE001 - retry batch by batch to find the failing one
        return kernels.per_batch(
            "autograsp",
            kernels.bench_autograsp,
            sz.autograsp_batches,
            object_name=opt.object_name,
            steps=sz.autograsp_steps,
        )


def _runners(sz: SuiteSize, opt: SuiteOptions) -> dict:
    """Stage name -> a call that measures it (looked up through the modules, so that a test
    can replace a benchmark)."""
    counts = tuple(n for n in sz.chain_counts if opt.max_chains is None or n <= opt.max_chains)
    return {
        "energy": lambda: kernels.per_batch(
            "energy",
            kernels.bench_energy,
            sz.energy_batches,
            object_name=opt.object_name,
            min_seconds=sz.energy_min_seconds,
        ),
        "anneal": lambda: kernels.per_batch(
            "anneal",
            kernels.bench_anneal,
            sz.anneal_batches,
            steps=sz.anneal_steps,
            object_name=opt.object_name,
        ),
        "autograsp": lambda: _autograsp(sz, opt),
        "quality": lambda: kernels.per_batch(
            "epsilon",
            lambda batches, **kw: kernels.bench_quality(batch_sizes=batches, **kw),
            sz.quality_batches,
            n_qhull=sz.quality_n_qhull,
            repeats=sz.quality_repeats,
        ),
        "atr_iteration": lambda: iteration.bench_atr_iteration(sz.atr_config),
        "chain_scaling": lambda: sweeps.bench_chain_scaling(
            counts, sz.chain_steps, sz.chain_chunk, opt.object_name, sz.chain_min_seconds
        ),
        "device_scaling": lambda: _device_sweep(sz, opt),
    }


def run_suite(
    size: str | SuiteSize = "cpu",
    out_dir=None,
    options: SuiteOptions | None = None,
    *,
    progress=_stderr,
    print_table: bool = True,
) -> dict:
    """Measure the whole benchmark suite; write ``results.json``, ``results.md`` and plots.

    Args:
      size: "tiny" (the test's), "cpu" (sized for a 2-core CPU), "gpu" (one H100) or a
        :class:`SuiteSize`.
      out_dir: output folder (created); None writes nothing.
      options: :class:`SuiteOptions` (None: every stage, every device, the default object).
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
    opt = options or SuiteOptions()
    stages = opt.checked_stages()
    object_name = opt.object_name
    say = progress or (lambda msg: None)
    t_suite = time.perf_counter()
    machine = machine_info()
    runners = _runners(sz, opt)
    sections: dict[str, list[dict]] = {}
    stage_seconds: dict[str, float] = {}
    for stage in stages:
        say(f"[suite {sz.name}] {stage} ...")
        t0 = time.perf_counter()
        try:
            rows = runners[stage]()
        except Exception as e:  # noqa: BLE001 - a failed stage is a row; the suite goes on
            rows = [kernels.error_row(stage, e)]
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
    return json_safe(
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
    fileio.atomic_json(out / "results.json", json_safe(results))
    return names


__all__ = [
    "SUITE_SIZES",
    "SUITE_STAGES",
    "SuiteOptions",
    "SuiteSize",
    "json_safe",
    "run_suite",
    "write_suite",
]
