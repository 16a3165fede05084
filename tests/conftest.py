"""Test configuration: 4 forced CPU devices (for sharding tests), strict numerics."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "disable")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_num_cpu_devices", 4)
jax.config.update("jax_numpy_rank_promotion", "raise")


# wall times, and the machine a row ran on (provenance, not a result)
TIMING_KEYS = {
    "planning_seconds",
    "planning_seconds_to_threshold",
    "seconds",
    "timings",
    "device",
    "provenance",
    "provenance_calls",
}


def _without(obj, keys):
    """``obj`` (nested dicts and lists) without the dict entries named in ``keys``."""
    if isinstance(obj, dict):
        return {k: _without(v, keys) for k, v in obj.items() if k not in keys}
    if isinstance(obj, list):
        return [_without(v, keys) for v in obj]
    return obj


def _strip_timings(obj):
    return _without(obj, TIMING_KEYS)


# a whole report's fields that are not results: its wall times, set-up time and versions
VOLATILE = TIMING_KEYS | {
    "seconds_total",
    "setup_seconds",
    "wall_seconds_this_process",
    "jax_version",
}


def fingerprint(run_dir) -> dict:
    """Everything a run concluded, from its output folder: its report without wall times and
    provenance, the kept grasps of every iteration, every planned energy and the solutions."""
    import json
    from pathlib import Path

    run_dir = Path(run_dir)
    report = json.loads((run_dir / "report.json").read_text())
    state = json.loads((run_dir / "checkpoint.json").read_text())["state"]
    return {
        "report": _without(report, VOLATILE),
        "grasps": json.loads((run_dir / "grasps.json").read_text()),
        "energies": state["energies"],
        "solutions": state["solutions"],
    }


@pytest.fixture
def strip_timings():
    """``strip_timings(obj)``: ``obj`` without its wall-time and device fields (two runs that
    give the same report differ only in these)."""
    return _strip_timings
