"""Where and with what a result was made: version, commit, machine and packages.

Where and with what a result was made: the package version and git commit, the machine
(CPU model, accelerator) and the versions of the numerical stack.

Two runs that differ can be told apart from their outputs: ``config.json``, ``report.json``
and ``report.md`` of every run carry :func:`provenance`, and the benchmark suite records
:func:`machine_info` (a superset) with its results.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

import jax

import atr_jax
from atr_jax.util import cache

# Versions recorded with every result (distribution names).
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "scipy", "trimesh")
COMMIT_ENV = "ATR_JAX_GIT_COMMIT"  # names the commit where the code runs without .git


def package_root() -> Path:
    """The folder holding the ``atr_jax`` package (the checkout, for an editable install)."""
    return Path(atr_jax.__file__).resolve().parents[1]


def _git(*args) -> str | None:
    """``git args`` in the package's own checkout; None when the package is not in one (an
    installed wheel in site-packages must not report whatever repository encloses it)."""
    root = package_root()
    try:
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        )
        if top.returncode != 0 or Path(top.stdout.strip()).resolve() != root:
            return None
        p = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
        return p.stdout.strip() if p.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def git_commit() -> str | None:
    """The checkout's commit (short hash), else the ``ATR_JAX_GIT_COMMIT`` variable, else None."""
    return _git("rev-parse", "--short", "HEAD") or os.environ.get(COMMIT_ENV) or None


def git_dirty() -> bool | None:
    """Tracked files changed since the commit (None outside a checkout)."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return None if status is None else bool(status)


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def versions() -> dict:
    """Python's and :data:`PACKAGES`' versions (None for one that is not installed)."""
    out = {"python": platform.python_version()}
    for pkg in PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def device_name() -> str:
    """``platform:device_kind`` of JAX's first device, e.g. ``gpu:NVIDIA H100 80GB HBM3``."""
    d = jax.devices()[0]
    return f"{d.platform}:{d.device_kind}"


def device_label() -> str:
    """:func:`device_name` with the device count, e.g. ``cpu:cpu x4``."""
    return f"{device_name()} x{jax.device_count()}"


def machine_label() -> str:
    """Where planning ran, for comparing seconds: :func:`device_label` and the CPU model, e.g.
    ``cpu:cpu x1 (AMD EPYC 7B13)``; two rows' seconds compare only when their labels match."""
    return f"{device_label()} ({cpu_model()})"


def accelerators() -> list[str]:
    """The distinct kinds of the non-CPU devices JAX sees (e.g. ``["NVIDIA H100 80GB HBM3"]``)."""
    return sorted({d.device_kind for d in jax.devices() if d.platform != "cpu"})


def provenance() -> dict:
    """The facts recorded with every run's outputs (JSON-ready)."""
    gpus = accelerators()
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "atr_jax_version": atr_jax.__version__,
        "git_commit": git_commit(),
        "git_dirty": git_dirty(),
        "cpu_model": cpu_model(),
        "gpu": ", ".join(gpus) if gpus else None,
        "device": device_label(),
        "hostname": platform.node(),
        "versions": versions(),
        # the cached distance grids and native library this process used, with their digests
        "caches": cache.used(),
    }


def markdown(prov: dict) -> str:
    """One bullet line per fact, for ``report.md``."""
    v = prov.get("versions", {})
    dirty = " (uncommitted changes)" if prov.get("git_dirty") else ""
    stack = ", ".join(f"{k} {v[k]}" for k in ("python", *PACKAGES) if v.get(k))
    return (
        f"- atr-jax {prov.get('atr_jax_version')}, commit {prov.get('git_commit') or 'unknown'}"
        f"{dirty}\n"
        f"- machine: {prov.get('cpu_model')}; GPU: {prov.get('gpu') or 'none'}; "
        f"devices: {prov.get('device')}\n"
        f"- software: {stack}\n"
        f"- date: {prov.get('date')}\n"
    )
