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


def _strip_timings(obj):
    if isinstance(obj, dict):
        return {k: _strip_timings(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [_strip_timings(v) for v in obj]
    return obj


@pytest.fixture
def strip_timings():
    """``strip_timings(obj)``: ``obj`` without its wall-time and device fields (two runs that
    give the same report differ only in these)."""
    return _strip_timings
