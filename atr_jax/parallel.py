"""Devices: a mesh over all local devices with one axis, ``"chains"``.

Chains are independent, so sharding them is embarrassingly parallel: :func:`atr_jax.anneal.plan`
makes every chain's key before sharding (results do not depend on the device count) and places
each chunk of chains with ``NamedSharding(mesh, P("chains"))``; XLA runs one shard per device.
Multi-host runs call ``jax.distributed.initialize()`` first (``atr-jax run --distributed``);
the mesh then spans every process's devices.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "chains"


def chain_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``"chains"`` over ``devices`` (default: all devices)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (AXIS,))


def shard_chains(x, mesh: Mesh):
    """Place a pytree whose leaves have a leading chain axis across the mesh."""
    return jax.device_put(x, NamedSharding(mesh, PartitionSpec(AXIS)))


def replicate(x, mesh: Mesh):
    """Place a pytree on every device of the mesh."""
    return jax.device_put(x, NamedSharding(mesh, PartitionSpec()))


def chunk_size_for(
    bytes_per_chain: int, device=None, fraction: float = 0.5, cap: int = 1 << 20
) -> int:
    """Chains per chunk that fit in ``fraction`` of a device's memory (CPU: 4 GiB assumed)."""
    device = jax.devices()[0] if device is None else device
    limit = 4 << 30
    try:
        stats = device.memory_stats() or {}
        limit = int(stats.get("bytes_limit", limit))
    except Exception:  # noqa: BLE001 - CPU devices may not report memory
        pass
    return int(max(1, min(cap, fraction * limit // max(bytes_per_chain, 1))))
