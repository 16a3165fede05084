"""Atomic file writes and the lock on a run's output folder.

Atomic file writes (every output of atr-jax appears whole or not at all) and the lock by which
a run owns its output folder."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import json
import os
import shutil
import socket
import tempfile
from pathlib import Path

import numpy as np


def atomic_write(path, data: str | bytes, mode: int = 0o644) -> Path:
    """Write ``data`` to a temp file beside ``path`` (its own per process: a random name),
    fsync, set ``mode``, then ``os.replace`` (atomic on POSIX): readers never see a
    half-written file, and a failure leaves no temp file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.filename is None:  # e.g. ENOSPC: name the file
            raise OSError(e.errno, e.strerror or str(e), str(path)) from None
        raise
    return path


MIN_FREE_BYTES = 64 << 20  # a run's outputs (checkpoint, reports, figures) take a few MiB


def check_free_space(folder, need: int = MIN_FREE_BYTES) -> None:
    """Raise ``OSError`` (ENOSPC, naming ``folder``) when the disk holding ``folder`` has less
    than ``need`` bytes free: checked before the compute whose results would be lost."""
    free = shutil.disk_usage(folder).free
    if free < need:
        raise OSError(
            errno.ENOSPC,
            f"only {free / 2**20:.1f} MiB free on its disk (a run needs {need / 2**20:.0f} MiB "
            "for its checkpoint and reports)",
            str(folder),
        )


def json_default(o):
    """``json.dumps`` fallback for numpy/JAX arrays and scalars, and sets (as lists)."""
    if hasattr(o, "__array__"):
        a = np.asarray(o)
        return a.item() if a.ndim == 0 else a.tolist()
    if isinstance(o, set | frozenset):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def atomic_json(path, data, indent: int = 1) -> Path:
    """:func:`atomic_write` of ``json.dumps(data)`` (numpy values allowed)."""
    return atomic_write(path, json.dumps(data, indent=indent, default=json_default))


def atomic_png(path, fig, dpi: int = 120, **savefig_kwargs) -> Path:
    """:func:`atomic_write` of a matplotlib figure as PNG (``fig.savefig`` into memory first,
    so a failed drawing leaves no file); ``savefig_kwargs`` go to ``savefig``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, **savefig_kwargs)
    return atomic_write(path, buf.getvalue())


LOCK_NAME = ".atr-jax.lock"


def is_scratch(name: str) -> bool:
    """True for the files a run leaves beside its outputs that hold no results: the folder's
    lock file and the temp files of an :func:`atomic_write` cut short by a kill."""
    return name == LOCK_NAME or (name.startswith(".") and name.endswith(".tmp"))


class DirLock:
    """An exclusive OS lock (``fcntl.flock``) on ``<folder>/.atr-jax.lock`` that a run holds
    while it owns ``folder``. The OS drops it when the process ends (also by ``kill -9`` or a
    crash), so a dead run never leaves the folder stuck. Re-entrant within a process (the CLI
    takes it before set-up, :func:`atr_jax.runs.driver.run` again). Use :func:`lock_dir`."""

    _held: dict[str, DirLock] = {}

    def __init__(self, folder: Path, fd: int, created_dir: bool, created_file: bool):
        self.folder, self.fd = folder, fd
        self.created_dir, self.created_file = created_dir, created_file
        self.count = 1

    def release(self) -> None:
        """Drop one hold; the last one unlocks. The lock file is removed if this lock made it,
        and the folder too if this lock made it and nothing was written into it, so a run
        that stops before its first output leaves nothing behind."""
        self.count -= 1
        if self.count > 0:
            return
        DirLock._held.pop(str(self.folder.resolve()), None)
        try:
            if self.created_file:
                os.unlink(self.folder / LOCK_NAME)  # still locked: see lock_dir's inode check
            if self.created_dir and not any(self.folder.iterdir()):
                self.folder.rmdir()
        except OSError:
            pass  # best effort: the folder may have gone
        finally:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)


def lock_holder(folder) -> str | None:
    """Who holds ``folder``'s lock (``"pid N on HOST"``), or None when no process does."""
    path = Path(folder) / LOCK_NAME
    if str(Path(folder).resolve()) in DirLock._held:
        return None
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return _read_holder(fd)
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def _read_holder(fd: int) -> str:
    os.lseek(fd, 0, os.SEEK_SET)
    text = os.read(fd, 200).decode("utf-8", "replace").strip()
    return text or "pid unknown"


def lock_dir(folder) -> DirLock:
    """Take ``folder``'s :class:`DirLock` (creating the folder and the lock file if needed).

    Raises ``ValueError`` naming the folder and the holder (``pid N on HOST``) when another
    process holds it, and ``OSError`` when the folder cannot be written (e.g. read-only).
    """
    folder = Path(folder)
    held = DirLock._held.get(str(folder.resolve()))
    if held is not None:
        held.count += 1
        return held
    created_dir = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            created_file = True
        except FileExistsError:
            try:
                fd = os.open(path, os.O_RDWR)
            except FileNotFoundError:  # removed by its holder just now: try again
                continue
            created_file = False
        except OSError:
            if created_dir:
                with contextlib.suppress(OSError):
                    folder.rmdir()
            raise
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise ValueError(
                f"out: {str(folder)!r} is in use by another atr-jax run ({holder}); wait for "
                "it to end or choose another --out"
            ) from None
        try:  # a holder that ended removes the file: a lock on that removed file is no lock
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())
    lock = DirLock(folder, fd, created_dir, created_file)
    DirLock._held[str(folder.resolve())] = lock
    return lock
