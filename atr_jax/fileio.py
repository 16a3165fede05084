"""Atomic file writes: every output of atr-jax appears whole or not at all."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def atomic_write(path, data: str | bytes) -> Path:
    """Write ``data`` to a temp file beside ``path``, fsync, then ``os.replace`` (atomic on
    POSIX): readers never see a half-written file, and a failure leaves no temp file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def json_default(o):
    """``json.dumps`` fallback for numpy/JAX arrays and scalars."""
    if hasattr(o, "__array__"):
        a = np.asarray(o)
        return a.item() if a.ndim == 0 else a.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def atomic_json(path, data, indent: int = 1) -> Path:
    """:func:`atomic_write` of ``json.dumps(data)`` (numpy values allowed)."""
    return atomic_write(path, json.dumps(data, indent=indent, default=json_default))
