"""Benchmarks of atr-jax: ``atr-jax bench energy|anneal|quality|autograsp|hold|all|suite|designs|planners``.

The package imports the library and nothing in the library imports it (only the CLI does).
One concern a module:

* :mod:`~atr_jax.bench.kernels` - the kernel timers (``atr-jax bench <kernel>``, :func:`run`).
* :mod:`~atr_jax.bench.sweeps` - annealing against the chain count and the device count.
* :mod:`~atr_jax.bench.iteration` - one whole ATR iteration, cold and warm.
* :mod:`~atr_jax.bench.designs` - designs of a recorded run re-planned in one process
  (``atr-jax bench designs RUN_DIR --iterations 0,K``: their planning times on one machine).
* :mod:`~atr_jax.bench.planners` - the searches (annealing, annealing then gradient steps,
  multi-start gradient descent) at equal budgets (``atr-jax bench planners``).
* :mod:`~atr_jax.bench.suite` - the sizes and the runner of the whole suite
  (:func:`run_suite`: ``atr-jax bench suite`` / ``python benchmarks/suite.py``).
* :mod:`~atr_jax.bench.machine` - the machine facts recorded with a suite run.
* :mod:`~atr_jax.bench.tables` and :mod:`~atr_jax.bench.plots` - markdown tables and PNGs.
* :mod:`~atr_jax.bench.graspit` - GraspIt's published rates, shown beside the measured ones.
"""

from atr_jax.bench.graspit import GRASPIT_REFERENCE
from atr_jax.bench.iteration import bench_atr_iteration
from atr_jax.bench.kernels import (
    bench_anneal,
    bench_autograsp,
    bench_energy,
    bench_hold,
    bench_quality,
    run,
)
from atr_jax.bench.machine import machine_info
from atr_jax.bench.plots import write_suite_plots
from atr_jax.bench.suite import (
    SUITE_SIZES,
    SUITE_STAGES,
    SuiteOptions,
    SuiteSize,
    json_safe,
    run_suite,
    write_suite,
)
from atr_jax.bench.sweeps import (
    add_efficiency,
    bench_chain_scaling,
    bench_device_scaling,
    bench_device_scaling_subprocess,
    device_counts,
)
from atr_jax.bench.tables import format_suite_markdown, format_table

__all__ = [
    "GRASPIT_REFERENCE",
    "SUITE_SIZES",
    "SUITE_STAGES",
    "SuiteOptions",
    "SuiteSize",
    "add_efficiency",
    "bench_anneal",
    "bench_atr_iteration",
    "bench_autograsp",
    "bench_chain_scaling",
    "bench_device_scaling",
    "bench_device_scaling_subprocess",
    "bench_energy",
    "bench_hold",
    "bench_quality",
    "device_counts",
    "format_suite_markdown",
    "format_table",
    "json_safe",
    "machine_info",
    "run",
    "run_suite",
    "write_suite",
    "write_suite_plots",
]
