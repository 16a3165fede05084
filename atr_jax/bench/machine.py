"""The machine facts recorded with every suite run."""

from __future__ import annotations

import datetime
import os
import platform
from pathlib import Path

import jax

from atr_jax.util import provenance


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


__all__ = ["machine_info"]
