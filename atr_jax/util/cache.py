"""The on-disk cache (distance grids, native kernels): a private folder whose files verify themselves.

Everything atr-jax caches lives under :func:`cache_dir` (``$ATR_JAX_CACHE``, ``~`` expanded,
else ``~/.cache/atr_jax``), made private (0700). A cached file is used only when it is
:func:`trusted` (owned by this user, not writable by group or others, nor its folder) and it
verifies: a grid (:func:`save_grid`, :func:`load_grid`) carries the digest of the code that
computed it (:func:`code_version`) and of its own values; anything else - a garbage, stale,
poisoned or foreign file - is rebuilt, with one warning line naming the file. Temp files are
per process (pid and a random suffix) and renamed into place atomically.

The digests of the cached files a process used are collected by :func:`record` and land in
every run's provenance (:func:`used`), so a report tells which grids and native library made it.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import pathlib
import stat
import sys

import numpy as np

import atr_jax
from atr_jax.util import fileio

DEFAULT = "~/.cache/atr_jax"
# the modules whose code computes a cached grid's values (their source is in code_version)
GRID_CODE = ("model/sdf.py", "model/distance.py", "model/objects.py")

_used: dict[str, dict] = {}  # path -> {"kind", "sha256"}: what this process read or built


def cache_dir() -> pathlib.Path:
    """``$ATR_JAX_CACHE`` (``~`` expanded once, here) or ``~/.cache/atr_jax``."""
    return pathlib.Path(os.path.expanduser(os.environ.get("ATR_JAX_CACHE") or DEFAULT))


def private_dir(path) -> pathlib.Path:
    """``path`` created (with its parents) as a private folder (0700); an existing one of ours
    that group or others can write is made private."""
    path = pathlib.Path(path)
    missing = []
    p = path
    while not p.is_dir() and p != p.parent:
        missing.append(p)
        p = p.parent
    for p in reversed(missing):  # every folder made here is private
        p.mkdir(mode=0o700, exist_ok=True)
        os.chmod(p, 0o700)  # mkdir's mode is masked by the umask
    st = os.stat(path)
    shared = st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)
    if st.st_uid == os.geteuid() and shared and not st.st_mode & stat.S_ISVTX:
        os.chmod(path, 0o700)  # ours but shared (made under a umask of 002); not a /tmp
    return path


def untrusted_reason(path) -> str | None:
    """Why ``path`` is not to be trusted (None when it is): a file (or its folder) owned by
    another user or writable by group or others could have been replaced by them."""
    path = pathlib.Path(path)
    for p in (path, path.parent):
        try:
            st = os.stat(p)
        except OSError as e:
            return f"cannot stat {p}: {e.strerror or e}"
        if st.st_uid != os.geteuid():
            return f"{p} is owned by another user (uid {st.st_uid})"
        if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            return f"{p} is writable by group or others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def trusted(path) -> bool:
    """Whether :func:`untrusted_reason` finds nothing against ``path``."""
    return untrusted_reason(path) is None


def warn(message: str) -> None:
    """One warning line on stderr: ``atr-jax: warning: message``."""
    print(f"atr-jax: warning: {message}", file=sys.stderr, flush=True)


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@functools.cache
def code_version() -> str:
    """SHA-256 of the package version and the source of :data:`GRID_CODE`: a grid cached by
    other code (an older or edited atr-jax) does not verify and is rebuilt."""
    h = hashlib.sha256(atr_jax.__version__.encode())
    root = pathlib.Path(__file__).resolve().parents[1]  # the package
    for name in GRID_CODE:
        h.update(pathlib.Path(name).name.encode() + b"\0" + (root / name).read_bytes())
    return h.hexdigest()


def values_digest(values: np.ndarray) -> str:
    """SHA-256 of an array's dtype, shape and bytes."""
    a = np.ascontiguousarray(values)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def record(kind: str, path, sha256: str) -> None:
    """Note that this process used the cached file ``path`` (of ``kind``) with digest ``sha256``."""
    _used[str(path)] = {"kind": kind, "sha256": sha256}


def used() -> list[dict]:
    """The cached files this process used: ``[{"kind", "file", "sha256"}, ...]`` (JSON-ready)."""
    return [{"kind": v["kind"], "file": pathlib.Path(k).name, "sha256": v["sha256"]}
            for k, v in sorted(_used.items())]  # fmt: skip


def save_grid(path, values: np.ndarray, key: str, kind: str = "grid") -> str:
    """Write ``values`` to the cache file ``path`` (``.npz``) with its meta data (the cache
    ``key``, :func:`code_version`, :func:`values_digest`): atomically, 0600, in a private
    folder. Returns the values' digest (also :func:`record`-ed)."""
    path = pathlib.Path(path)
    private_dir(path.parent)
    digest = values_digest(values)
    meta = json.dumps({"key": key, "code": code_version(), "values": digest})
    buf = io.BytesIO()
    np.savez(buf, values=values, meta=np.asarray(meta))
    fileio.atomic_write(path, buf.getvalue(), mode=0o600)
    record(kind, path, digest)
    return digest


def load_grid(path, key: str, kind: str = "grid") -> np.ndarray | None:
    """The values cached at ``path`` if the file is there, :func:`trusted` and verifies (its
    key, the code's version and the values' digest); None otherwise (the caller rebuilds
    it), with a warning line naming the file when it is garbage, poisoned or untrusted (not
    for a grid of another version of the code or of the older format: an upgrade)."""
    path = pathlib.Path(path)
    if not path.exists():
        return None
    why, stale = untrusted_reason(path), False
    if why is None:
        try:
            with np.load(path, allow_pickle=False) as z:
                if "meta" not in z.files:  # written before grids carried meta data
                    return None
                values, meta = z["values"], json.loads(str(z["meta"]))
            if not isinstance(meta, dict):
                why = "no meta data"
            elif meta.get("key") != key:
                why = "made for another grid"
            elif meta.get("code") != code_version():
                why, stale = "made by another version of the code", True
            elif meta.get("values") != values_digest(values):
                why = "its values do not match their digest"
        except Exception as e:  # garbage of any kind: rebuild
            why = f"unreadable ({type(e).__name__})"
    if why is not None:
        if not stale:  # an edited or upgraded atr-jax rebuilds its grids quietly
            warn(f"cached grid {path} not used ({why}); rebuilding it")
        return None
    record(kind, path, meta["values"])
    return values


__all__ = [
    "cache_dir",
    "code_version",
    "load_grid",
    "private_dir",
    "record",
    "save_grid",
    "sha256_file",
    "trusted",
    "untrusted_reason",
    "used",
    "values_digest",
    "warn",
]
