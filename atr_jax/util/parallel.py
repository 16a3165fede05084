"""Devices: a mesh over all local devices with one axis, ``"chains"``.

Chains are independent, so sharding them is embarrassingly parallel: :func:`atr_jax.planning.planner.plan`
makes every chain's key before sharding (results do not depend on the device count) and places
each chunk of chains with ``NamedSharding(mesh, P("chains"))``; XLA runs one shard per device.
Multi-host runs call ``jax.distributed.initialize()`` first (``atr-jax run --distributed``);
the mesh then spans every process's devices.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import jax
import numpy as np
from jax.sharding import Mesh

AXIS = "chains"


def chain_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``"chains"`` over ``devices`` (default: all devices)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (AXIS,))


class DoesNotFit(ValueError):
    """A run needs more device memory than its budget, even at the smallest chunk."""


GiB = float(1 << 30)


def device_memory_budget(device=None, fraction: float = 0.9) -> int:
    """Bytes one program may use on ``device`` (default: the first device): ``fraction`` of
    what is free in the device's allocator (GPU: ``bytes_limit - bytes_in_use``), or of the
    host's available memory (CPU devices, which share it: divided by the local device count)."""
    device = jax.devices()[0] if device is None else device
    try:
        stats = device.memory_stats() or {}
    except Exception:  # noqa: BLE001 - CPU devices may not report memory
        stats = {}
    if "bytes_limit" in stats:
        free = int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    else:
        free = _host_available_bytes() // max(1, jax.local_device_count(device.platform))
    return int(max(0, free) * fraction)


def _host_available_bytes() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def memory_maps() -> tuple[int, int]:
    """``(memory maps of this process, Linux's limit vm.max_map_count)``; ``(0, 0)`` where
    ``/proc`` cannot tell. Each program XLA compiles for the CPU maps its code (an MJX hold
    program 2,700-5,600 regions), and a process past the limit dies in its next compilation
    (a segmentation fault), so long-lived processes drop compiled programs before that."""
    try:
        with open("/proc/self/maps", "rb") as f:
            n = sum(1 for _ in f)
        with open("/proc/sys/vm/max_map_count") as f:
            return n, int(f.read())
    except (OSError, ValueError):
        return 0, 0


MAX_LIVE_PROGRAMS = 16  # compiled programs a public kernel keeps alive in one process


def live_programs(*jitted) -> int:
    """The compiled programs the ``jax.jit`` functions ``jitted`` keep alive, together."""
    return sum(f._cache_size() for f in jitted)


def bound_programs(*jitted, max_live: int = MAX_LIVE_PROGRAMS) -> None:
    """The compiled-program guard of the public kernels called eagerly: drop the compiled
    programs of the ``jax.jit`` functions ``jitted`` once they hold ``max_live`` together, or
    once the process holds over half of Linux's memory maps (:func:`memory_maps`). A
    long-lived process (a notebook, a user's pipeline) calling them on many shapes then
    recompiles instead of running out of memory maps (a segmentation fault)."""
    live = live_programs(*jitted)
    n, limit = memory_maps()
    if live >= max_live or (limit and n > limit // 2):
        for f in jitted:
            f.clear_cache()


def program_bytes(compiled) -> int:
    """Peak device bytes of a compiled program (per device for a sharded one): arguments +
    outputs + temporaries - aliased, from XLA's ``memory_analysis()``."""
    m = compiled.memory_analysis()
    if m is None:  # a backend without the analysis: assume it fits
        return 0
    return int(
        m.argument_size_in_bytes
        + m.output_size_in_bytes
        + m.temp_size_in_bytes
        - m.alias_size_in_bytes
    )


def _fmt_bytes(b: float) -> str:
    return f"{b / GiB:.2f} GiB" if b >= 0.1 * GiB else f"{b / (1 << 20):.1f} MiB"


def choose_chunk(
    bytes_at: Callable[[int], int],
    n: int,
    budget: int,
    multiple: int = 1,
    what: str = "chunk",
) -> int:
    """The largest chunk (a multiple of ``multiple``, at most ``n`` rounded up) whose program
    fits ``budget`` bytes. ``bytes_at(c)`` compiles the program for ``c`` rows and returns its
    :func:`program_bytes` (the compilations land in JAX's cache, so the chosen one is reused).

    Memory is affine in the chunk, so two compilations give the slope; a third checks the
    extrapolated size. Raises :class:`DoesNotFit`, before anything runs, when even one row per
    device does not fit.
    """
    full = -(-n // multiple) * multiple
    b_full = bytes_at(full)
    if b_full <= budget:
        return full
    b_min = bytes_at(multiple)
    if b_min > budget:
        raise DoesNotFit(
            f"{what}: the smallest chunk ({multiple} per call, one per device) needs "
            f"{_fmt_bytes(b_min)} of device memory, more than the budget of "
            f"{_fmt_bytes(budget)} (--memory-budget-gb, default 90 % of the free memory); "
            "use a device with more memory"
        )
    per_row = max((b_full - b_min) / max(full - multiple, 1), 1.0)
    c = int((budget - b_min) / per_row) + multiple
    c = max(multiple, min(full, c // multiple * multiple))
    while c > multiple and bytes_at(c) > budget:
        c = max(multiple, int(c * 0.8) // multiple * multiple)
    return c


def initialize_distributed(
    coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None
) -> None:
    """``jax.distributed.initialize`` for a multi-process run (before any other JAX work).

    With no arguments JAX auto-detects the cluster (SLURM, Open MPI, ``JAX_COORDINATOR_ADDRESS``
    ...); else all three are given: ``coordinator`` ``"HOST:PORT"`` (process 0's address),
    ``num_processes`` and this process's ``process_id`` in ``[0, num_processes)``. Bad values
    raise ``ValueError`` naming the ``atr-jax run`` flag. :func:`chain_mesh` then spans every
    process's devices and :func:`atr_jax.planning.planner.plan` gathers the results on every process.
    """
    given = {
        "--coordinator": coordinator,
        "--num-processes": num_processes,
        "--process-id": process_id,
    }
    missing = [flag for flag, v in given.items() if v is None]
    if missing and len(missing) < len(given):
        raise ValueError(
            f"{missing[0]}: missing; --coordinator, --num-processes and --process-id go "
            "together (give none to auto-detect the cluster)"
        )
    if not missing:
        host, _, port = str(coordinator).rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"--coordinator: expected HOST:PORT, got {coordinator!r}")
        if int(num_processes) < 1:
            raise ValueError(f"--num-processes: must be >= 1, got {num_processes}")
        if not 0 <= int(process_id) < int(num_processes):
            raise ValueError(
                f"--process-id: must be in [0, {int(num_processes)}), got {process_id}"
            )
        jax.distributed.initialize(str(coordinator), int(num_processes), int(process_id))
    else:
        jax.distributed.initialize()
