"""Native (C++/CUDA) kernels behind ``jax.ffi``: the planner's objective and the fused planner.

Native (C++/CUDA) kernels: the planner's objective, one state's contact energy and
legality (:func:`atr_jax.grasp.evaluate.state_energy`, :func:`state_energy`), and the fused planner,
one chain's whole annealing loop (:func:`atr_jax.planning.anneal.run`, :func:`run`); each is one XLA
custom call per batch of states or chains.

The XLA program of ``state_energy`` is hundreds of small fused operations (forward kinematics
as 3x3 products, ~120 grid gathers, capsule pairs); on a CPU each runs over the whole batch
before the next starts, and on a GPU each is a kernel launch. Here the whole evaluation of one
state is one C++ function (``csrc/state.h``) with the state's frames in registers and the
tests in order of cost, stopping at the first one an illegal state fails (joint limits,
capsule pairs, distal spheres against the palm, then the penetration spheres; the contact
energy only for a legal state); ``csrc/chain.h`` runs a chain's loop around it with JAX's
random numbers. The same source builds the handlers of two XLA FFI targets,
``atr_native_energy`` and ``atr_native_plan``: ``csrc/cpu.cc`` (XLA's intra-op thread pool)
and ``csrc/cuda.cu`` (one thread per state or chain).

There is nothing to install: the handlers are compiled on first use with the host's C++
compiler (``$CXX``, else ``c++``) or CUDA's ``nvcc`` (``$NVCC``, else on ``PATH``) against
the headers of the installed ``jaxlib`` (:func:`jax.ffi.include_dir`), into
:func:`atr_jax.model.distance.cache_dir` ``/native``, keyed by the sources, the compiler, jax's
version and the machine type (:func:`machine_type`), and loaded only after its SHA-256 matches
the one recorded at the build (:func:`verify_library`); one that fails to load is rebuilt
once, then the XLA planner is used (one warning line). Where no compiler is found, :func:`available` is False and the JAX kernel is the
one to use (it is always the reference: ``tests/test_native.py`` compares the two on 1e5
random and planner states).

Float32 throughout; the arithmetic is the JAX kernel's, so energies agree to float rounding
(XLA may contract or reorder products) and legality agrees except for states within rounding
of a test's boundary.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import itertools
import json
import os
import pathlib
import platform as platform_lib
import shlex
import shutil
import subprocess
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.model import distance
from atr_jax.planning import anneal
from atr_jax.util import cache, fileio

TARGET = "atr_native_energy"
PLAN_TARGET = "atr_native_plan"
SOURCES = ("state.h", "chain.h", "handlers.h", "cpu.cc", "cuda.cu")
MAX_STATE = 72  # csrc/chain.h: kMaxState (pose + DOFs of one state)
SIZE_NAMES = (
    "n_bodies",
    "n_sites",
    "n_spheres",
    "n_capsules",
    "n_pairs",
    "n_distal",
    "n_planes",
    "n_dof",
    "fx",
    "fy",
    "fz",
    "f_channels",
    "cx",
    "cy",
    "cz",
    "general",
    "n_groups",
)  # csrc/state.h: Sizes and sizes_from, in this order
MAX_BODIES = 64  # csrc/state.h: kMaxBodies
# The penetration test clears a group of up to GROUP_SIZE consecutive spheres of one link with
# one query at their centre (csrc/state.h: evaluate); the spheres are tested one by one only
# when that query is too close to tell (sphere_groups, group_thresholds).
GROUP_SIZE = 4
GROUP_TOL = 1e-4  # m added to a group's threshold: float32 rounding of the two queries
CUDA_BLOCK = 128  # threads per block of the CUDA energy kernel (one thread per state)
# The fused planner on CUDA runs each chain on a group of threads of a warp, its lanes (the
# power of two >= the chain settings' tries_per_turn, at most 32): an iteration's tries go one
# per lane at once, and the first legal one wins (csrc/chain.h: run_chain). One thread per
# chain would keep a warp of 32 chains stepping until the chain with the most tries found its
# legal one, and leave most of the GPU idle at the paper's 800 chains. PLAN_CUDA_BLOCK threads
# per block.
PLAN_CUDA_BLOCK = 64
# A chain's lanes form slots of PLAN_SPLIT lanes (a power of two up to the lanes): each slot
# evaluates one try, its queries (capsule pairs, distal spheres, sphere groups, contact sites)
# spread over the slot's lanes and its energy summed in the one-lane order
# (csrc/state.h: evaluate_split), so a try's latency shrinks with the split while a round
# holds lanes / PLAN_SPLIT tries. PLAN_LANES: the threads per chain (None: cuda_lanes of the
# tries times the split). Both are read when a plan is traced (the CUDA planner's layout;
# the CPU runs one lane).
PLAN_SPLIT = 8  # the fastest over the paper budget on an H200 (32 x 8: benchmarks/RESULTS.md)
PLAN_LANES = None


class NativeUnavailable(RuntimeError):
    """The native kernel cannot be built or loaded on this machine (the message says why)."""


# -fvisibility-inlines-hidden: the kernel's inline functions are called directly (and inlined)
# rather than through the library's symbol table. -fno-trapping-math: both sides of a select
# may be computed (floating-point exceptions are never trapped here), so the neighbour's loop
# over its variables vectorises; the values are IEEE's either way (unlike -ffast-math).
CPU_FLAGS = (
    "-O3",
    "-march=native",
    "-std=c++17",
    "-shared",
    "-fPIC",
    "-fvisibility-inlines-hidden",
    "-fno-trapping-math",
)


def _csrc() -> pathlib.Path:
    return pathlib.Path(__file__).resolve().parent / "csrc"


def _compiler(platform: str) -> list[str] | None:
    """The compile command's head for ``platform`` ("cpu" or "cuda"), or None if absent: the
    compiler, its flags, then those of ``$ATR_NATIVE_FLAGS`` (e.g. ``-DATR_QUERY_BATCH=4``,
    ``csrc/state.h``; each set of flags is its own cached build). With ``$ATR_NATIVE_VERBOSE``
    set (not empty or 0) the CUDA build adds ``-Xptxas=-v``: ptxas reports each kernel's
    registers, stack frame and spills into the build's log (:func:`build_log`)."""
    extra = shlex.split(os.environ.get("ATR_NATIVE_FLAGS", ""))
    if platform != "cpu" and os.environ.get("ATR_NATIVE_VERBOSE", "") not in ("", "0"):
        extra = ["-Xptxas=-v", *extra]
    if platform == "cpu":
        cxx = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
        return None if cxx is None else [cxx, *CPU_FLAGS, *extra]
    nvcc = os.environ.get("NVCC") or shutil.which("nvcc")
    if nvcc is None and os.path.exists("/usr/local/cuda/bin/nvcc"):
        nvcc = "/usr/local/cuda/bin/nvcc"
    if nvcc is None:
        return None
    return [nvcc, "-O3", "-std=c++17", "-shared", "-Xcompiler", "-fPIC", "-arch=native", *extra]


def _version(cmd: str) -> str:
    try:
        out = subprocess.run([cmd, "--version"], capture_output=True, text=True, timeout=60)
    except OSError as e:
        raise NativeUnavailable(f"native: cannot run {cmd}: {e}") from e
    return out.stdout + out.stderr


@functools.cache
def machine_type(platform: str, compiler: str) -> str:
    """What the build targets on this machine, part of the cache key: on a CPU what
    ``-march=native`` resolves to (``compiler -march=native -Q --help=target``, GCC; else the
    target CPU and features of ``-###``, clang; else the CPU model and flags of
    ``/proc/cpuinfo``), on CUDA the GPUs' kinds. A library built on another machine type (a
    shared home or ``$ATR_JAX_CACHE`` on a cluster) has another key, so it is never loaded
    here (it would die of SIGILL)."""
    if platform != "cpu":
        return "cuda: " + ", ".join(sorted({d.device_kind for d in jax.devices()}))
    for args in (
        ["-march=native", "-Q", "--help=target"],
        ["-march=native", "-###", "-x", "c++", "-c", os.devnull],
    ):
        try:
            res = subprocess.run([compiler, *args], capture_output=True, text=True, timeout=60)
        except (OSError, subprocess.SubprocessError):
            break
        text = res.stdout + res.stderr
        if res.returncode == 0 and ("-march=" in res.stdout or "-target-cpu" in text):
            lines = [
                ln.strip()
                for ln in text.splitlines()
                if "-march=" in ln or "[enabled]" in ln or "-target-cpu" in ln
            ]
            return "cpu: " + " | ".join(lines)
    info = {}
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            k, _, v = line.partition(":")
            if k.strip() in ("model name", "flags") and k.strip() not in info:
                info[k.strip()] = " ".join(v.split())
    except OSError:
        pass
    return f"cpu: {platform_lib.machine()} {info.get('model name', '')} [{info.get('flags', '')}]"


def _compile(cmd: list[str], platform: str) -> str:
    """Run the compile command ``cmd`` and return its output (stdout, then stderr); raises
    :class:`NativeUnavailable` with its message."""
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        tail = "\n".join((res.stderr or res.stdout).strip().splitlines()[-20:])
        raise NativeUnavailable(f"native: building the {platform} kernel failed:\n{tail}")
    return (res.stdout or "") + (res.stderr or "")


def log_path(lib: pathlib.Path) -> pathlib.Path:
    """The compiler's output of the build of a cached library, beside it."""
    return lib.with_name(lib.name + ".log")


def build_log(platform: str) -> str:
    """The compiler's output of ``platform``'s current build (building it if needed; with
    ``$ATR_NATIVE_VERBOSE`` on CUDA: ptxas's registers, stack frame and spill bytes of each
    kernel), "" where the build wrote none."""
    path = log_path(library_path(platform))
    return path.read_text() if path.is_file() else ""


def record_path(lib: pathlib.Path) -> pathlib.Path:
    """The build record beside a cached library: its SHA-256 and the machine type it is for."""
    return lib.with_name(lib.name + ".json")


def verify_library(lib, machine: str) -> str | None:
    """Why the cached library ``lib`` must not be loaded for ``machine`` (None: it may): it or
    its record is missing, :func:`atr_jax.util.cache.untrusted_reason`, the record is for another
    machine type, or the file's SHA-256 is not the recorded one (truncated, replaced)."""
    lib = pathlib.Path(lib)
    rec = record_path(lib)
    if not rec.is_file():
        return "no build record"
    why = cache.untrusted_reason(lib) or cache.untrusted_reason(rec)
    if why is not None:
        return why
    try:
        meta = json.loads(rec.read_text())
        want, built_for = meta["sha256"], meta["machine"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return "unreadable build record"
    if built_for != machine:
        return "built for another machine type"
    if cache.sha256_file(lib) != want:
        return "its SHA-256 is not the recorded one"
    return None


def library_path(platform: str, rebuild: bool = False) -> pathlib.Path:
    """Build (once; cached) and return the shared library of ``platform``'s handler.

    The cache key holds the sources, the compiler and its flags, jax's version and
    :func:`machine_type`; the build's SHA-256 is recorded beside it (:func:`record_path`) and a
    cached library is returned only when :func:`verify_library` passes: otherwise (or with
    ``rebuild``) it is built again, with a warning line naming the file. Raises
    :class:`NativeUnavailable` with the compiler's message when it cannot be built."""
    head = _compiler(platform)
    if head is None:
        what = "a C++ compiler (c++ or $CXX)" if platform == "cpu" else "nvcc (or $NVCC)"
        raise NativeUnavailable(f"native: no {what} found for the {platform} kernel")
    src = _csrc() / ("cpu.cc" if platform == "cpu" else "cuda.cu")
    h = hashlib.sha256()
    for name in SOURCES:
        h.update((_csrc() / name).read_bytes())
    h.update(" ".join(head).encode())
    h.update(_version(head[0]).encode())
    h.update(jax.__version__.encode())
    machine = machine_type(platform, head[0])
    h.update(machine.encode())
    out_dir = distance.cache_dir() / "native" / h.hexdigest()[:16]
    lib = out_dir / f"libatr_native_{platform}.so"
    if lib.exists() and not rebuild:
        why = verify_library(lib, machine)
        if why is None:
            return lib
        cache.warn(f"cached native library {lib} not used ({why}); rebuilding it")
    cache.private_dir(out_dir)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        tmp_lib = pathlib.Path(tmp) / lib.name
        log = _compile(
            [*head, f"-I{jax.ffi.include_dir()}", f"-I{_csrc()}", str(src), "-o", str(tmp_lib)],
            platform,
        )
        fileio.atomic_write(log_path(lib), log or "", mode=0o600)
        os.chmod(tmp_lib, 0o700)
        meta = {"sha256": cache.sha256_file(tmp_lib), "machine": machine, "compiler": head}
        # atomic: a concurrent build leaves one complete file (a reader that meets a record
        # of the other build fails the check and builds again)
        os.replace(tmp_lib, lib)
        fileio.atomic_write(record_path(lib), json.dumps(meta, indent=1), mode=0o600)
    return lib


def _load(platform: str):
    """dlopen ``platform``'s verified library; a load failure rebuilds it once."""
    lib = library_path(platform)
    try:
        handle = ctypes.cdll.LoadLibrary(str(lib))
    except OSError:
        lib = library_path(platform, rebuild=True)
        try:
            handle = ctypes.cdll.LoadLibrary(str(lib))
        except OSError as e:
            raise NativeUnavailable(f"native: cannot load {lib} ({e})") from None
    cache.record("native library", lib, json.loads(record_path(lib).read_text())["sha256"])
    return handle


@functools.cache
def register_handlers(platform: str) -> str | None:
    """Build, load and register ``platform``'s handler with XLA, once per process; None when
    done, else why not. A library that exists but does not load even after a rebuild gives
    one warning line (the planner falls back to XLA's)."""
    try:
        lib = _load(platform)
    except NativeUnavailable as e:
        if "cannot load" in str(e):
            cache.warn(f"{e}; the XLA planner is used instead")
        return str(e)
    where = "CUDA" if platform == "cuda" else "cpu"
    jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(lib.AtrNativeEnergy), platform=where)
    jax.ffi.register_ffi_target(PLAN_TARGET, jax.ffi.pycapsule(lib.AtrNativePlan), platform=where)
    return None


KERNEL_INFO = (
    "registers",
    "local_bytes",
    "shared_bytes",
    "max_threads_per_block",
    "blocks_per_sm",
    "sms",
    "threads_per_sm",
    "ptx_version",
    "binary_version",
)  # csrc/cuda.cu: atr_kernel_info's outputs, in order


def kernel_info(kernel: str = "plan", block: int | None = None) -> dict:
    """The CUDA build's resources of ``kernel`` ("plan": the fused planner's, "energy": the
    energy kernel's) at ``block`` threads per block (default: :data:`PLAN_CUDA_BLOCK`,
    :data:`CUDA_BLOCK`), from ``cudaFuncGetAttributes`` and
    ``cudaOccupancyMaxActiveBlocksPerMultiprocessor``: registers per thread, local memory per
    thread (bytes: the stack frame and spills), static shared memory, the most resident blocks
    per SM, the device's SMs and resident threads per SM (:data:`KERNEL_INFO`), and
    ``occupancy``, the resident threads' share of the SM's at that limit. Raises
    :class:`NativeUnavailable` where the CUDA kernel does not load."""
    if kernel not in ("plan", "energy"):
        raise ValueError(f"native.kernel_info: kernel={kernel!r} (plan or energy)")
    if block is None:
        block = PLAN_CUDA_BLOCK if kernel == "plan" else CUDA_BLOCK
    lib = _load("cuda")
    out = (ctypes.c_int * len(KERNEL_INFO))()
    lib.atr_kernel_info.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_int)]
    lib.atr_kernel_info.restype = ctypes.c_int
    err = lib.atr_kernel_info(0 if kernel == "plan" else 1, int(block), out)
    if err != 0:
        raise NativeUnavailable(f"native.kernel_info: CUDA error {err}")
    info = dict(zip(KERNEL_INFO, (int(v) for v in out), strict=True))
    info["kernel"], info["block"] = kernel, int(block)
    info["occupancy"] = info["blocks_per_sm"] * int(block) / max(info["threads_per_sm"], 1)
    return info


def _register(platform: str) -> None:
    why = register_handlers(platform)
    if why is not None:
        raise NativeUnavailable(why)


def _platform(backend: str | None = None) -> str:
    b = jax.default_backend() if backend is None else backend
    if b == "cpu":
        return "cpu"
    if b in ("gpu", "cuda"):
        return "cuda"
    raise NativeUnavailable(f"native: no kernel for the {b!r} backend (cpu and CUDA only)")


def available(backend: str | None = None) -> bool:
    """Whether the native kernel builds and loads for ``backend`` (default: JAX's)."""
    return why_unavailable(backend) is None


def why_unavailable(backend: str | None = None) -> str | None:
    """None where :func:`available`, else the reason (the compiler's message)."""
    try:
        return register_handlers(_platform(backend))
    except NativeUnavailable as e:
        return str(e)


def hand_too_big(hand) -> str | None:
    """Why the native kernels cannot take the hand of ``hand`` (a
    :class:`~atr_jax.model.mjcf_hand.HandSpec`, None for the paper hand), or None when they can:
    a state of at most :data:`MAX_STATE` variables (the pose and the DOFs) and at most
    :data:`MAX_BODIES` bodies."""
    if hand is None:
        return None
    from atr_jax.model import hand_model

    model = hand_model.load(hand)
    n_bodies = len(model.source.body_ids) if model.source is not None else 0
    if model.n_dof + anneal.N_POSE > MAX_STATE:
        return f"takes at most {MAX_STATE - anneal.N_POSE} DOFs (the hand has {model.n_dof})"
    if n_bodies > MAX_BODIES:
        return f"takes at most {MAX_BODIES} bodies (the hand has {n_bodies})"
    return None


# ----------------------------------------------------------------------------- the tables


def sizes(scene, n_dof: int) -> np.ndarray:
    """The scene's ``Sizes`` (``csrc/state.h``) as the int64 attribute, :data:`SIZE_NAMES`."""
    kin = scene.kin
    if kin.n_bodies > MAX_BODIES:
        raise ValueError(f"native: the hand has {kin.n_bodies} bodies (at most {MAX_BODIES})")
    channels = scene.field.values.shape[-1]
    v = dict(
        n_bodies=kin.n_bodies,
        n_sites=len(kin.site_body),
        n_spheres=len(scene.sphere_body),
        n_capsules=len(scene.capsule_body),
        n_pairs=len(scene.capsule_pairs),
        n_distal=len(scene.distal_spheres),
        n_planes=scene.planes.offset.shape[-1],
        n_dof=n_dof,
        fx=scene.field.shape[0],
        fy=scene.field.shape[1],
        fz=scene.field.shape[2],
        f_channels=channels,
        cx=scene.collide_field.shape[0],
        cy=scene.collide_field.shape[1],
        cz=scene.collide_field.shape[2],
        general=int(bool(kin.joint_ref)),
        n_groups=len(sphere_groups(scene)) - 1,
    )
    return np.asarray([v[k] for k in SIZE_NAMES], np.int64)


def int_blob(scene) -> np.ndarray:
    """The static index tables, in ``Layout``'s order (``csrc/state.h``)."""
    kin = scene.kin
    slide = kin.joint_slide or (False,) * kin.n_bodies
    groups = sphere_groups(scene)
    parts = [
        kin.parent,
        kin.joint_dof,
        [int(s) for s in slide],
        kin.site_body,
        scene.sphere_body,
        scene.capsule_body,
        np.asarray(scene.capsule_pairs, np.int64).reshape(-1),
        scene.distal_spheres,
        [scene.sphere_body[a] for a in groups[:-1]],
        groups,
        unit_order(scene),
    ]
    return np.concatenate([np.asarray(p, np.int64).reshape(-1) for p in parts]).astype(np.int32)


def unit_order(scene) -> list[int]:
    """The legality units of the CUDA planner's split layout (``csrc/state.h``:
    evaluate_split), ordered by finger: capsule pairs ``0..P-1``, distal spheres ``P..P+D-1``,
    then sphere groups (:func:`sphere_groups`) ``P+D..``. A unit's fingers are the root's children
    on the paths to its bodies; the order is by the unit's first finger, its one-finger units
    before its pairs, so that the consecutive block of units a thread tests reads the frames of
    few fingers. Any order gives the same legality (every test must pass)."""
    kin = scene.kin
    parent = list(kin.parent)

    def finger(b: int) -> int:  # the root's child above body b (0: the root itself)
        while b > 0 and parent[b] > 0:
            b = parent[b]
        return b

    groups = sphere_groups(scene)
    keys = []
    for a, c in scene.capsule_pairs:
        f = sorted((finger(scene.capsule_body[a]), finger(scene.capsule_body[c])))
        keys.append((f[0], 1, f[1]))
    for sp in scene.distal_spheres:
        keys.append((finger(scene.sphere_body[sp]), 0, 0))
    for a in groups[:-1]:
        keys.append((finger(scene.sphere_body[a]), 0, 0))
    return sorted(range(len(keys)), key=lambda u: (keys[u], u))


def float_blob(scene, lower: jax.Array, upper: jax.Array) -> jax.Array:
    """The traced small tables, in ``Layout``'s order (works under ``vmap``)."""
    kin = scene.kin
    ref = kin.joint_ref or (0.0,) * kin.n_bodies
    f, cf, pl = scene.field, scene.collide_field, scene.planes
    parts = [
        kin.body_pos,
        kin.body_rot,
        kin.joint_axis,
        jnp.asarray(ref, jnp.float32),
        *hinge_tables(kin),
        kin.site_pos,
        kin.site_normal,
        f.rot,
        f.origin,
        f.inv_spacing,
        cf.rot,
        cf.origin,
        cf.inv_spacing,
        pl.normal,
        pl.offset,
        pl.valid,
        scene.sphere_pos,
        scene.sphere_radius,
        scene.capsule_a,
        scene.capsule_b,
        scene.capsule_radius,
        scene.palm_radius,
        scene.palm_thickness,
        scene.com,
        lower,
        upper,
        *group_thresholds(scene),
    ]
    return jnp.concatenate([jnp.ravel(jnp.asarray(p, jnp.float32)) for p in parts])


def hinge_tables(kin) -> tuple[jax.Array, ...]:
    """Per body, ``body_rot K``, ``body_rot K K`` (B, 3, 3) and those times ``joint_pos``
    (B, 3), with K the joint axis's cross-product matrix: the hinge's terms of the kernel's
    forward kinematics (``csrc/state.h``: evaluate). Elementwise float32 products, so the same
    on every backend (no reduced-precision matmul); traced, works under ``vmap``."""
    rot = jnp.asarray(kin.body_rot, jnp.float32)
    k = jnp.asarray(kin.joint_axis, jnp.float32)
    zero = jnp.zeros_like(k[..., 0])
    cross = jnp.stack(
        [zero, -k[..., 2], k[..., 1], k[..., 2], zero, -k[..., 0], -k[..., 1], k[..., 0], zero],
        axis=-1,
    ).reshape(*k.shape[:-1], 3, 3)

    def matmul(a, b):
        return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)

    rk = matmul(rot, cross)
    rkk = matmul(rk, cross)
    jpos = jnp.asarray(kin.joint_pos, jnp.float32)
    return rk, rkk, jnp.sum(rk * jpos[..., None, :], -1), jnp.sum(rkk * jpos[..., None, :], -1)


def sphere_groups(scene) -> list[int]:
    """The penetration test's sphere groups as their boundaries ``starts + [n_spheres]``: runs of
    consecutive spheres of one body, at most :data:`GROUP_SIZE` each."""
    body = list(scene.sphere_body)
    starts, run_start = [], 0
    for k in range(len(body)):
        if k == 0 or body[k] != body[k - 1]:
            run_start = k
        if (k - run_start) % GROUP_SIZE == 0:
            starts.append(k)
    return starts + [len(body)]


def group_thresholds(scene) -> tuple[jax.Array, jax.Array]:
    """``(centres (G, 3), thresholds (G,))`` of :func:`sphere_groups` (body frames; traced, works
    under ``vmap``). Every sphere of group g passes its penetration test when the distance at
    the group's centre is >= thresholds[g] = max_k (r_k + L |p_k - centre|) + GROUP_TOL, with L
    the grid's :func:`atr_jax.model.distance.cell_distance_lipschitz`."""
    # each group's spheres, padded to GROUP_SIZE by repeating its last (min/max unchanged)
    idx = np.asarray(
        [
            [min(a + j, b - 1) for j in range(GROUP_SIZE)]
            for a, b in itertools.pairwise(sphere_groups(scene))
        ]
    )
    q = jnp.asarray(scene.sphere_pos, jnp.float32)[idx]  # (G, GROUP_SIZE, 3)
    centres = 0.5 * (q.min(axis=1) + q.max(axis=1))
    d = jnp.sqrt(jnp.sum((q - centres[:, None]) ** 2, axis=-1))
    lip = jnp.asarray(scene.collide_field.lipschitz, jnp.float32)
    radius = jnp.asarray(scene.sphere_radius, jnp.float32)[idx]
    return centres, jnp.max(radius + lip * d, axis=1) + GROUP_TOL


def _scene_operands(scene, lower, upper) -> tuple:
    """The scene's operands of both custom calls (``csrc/handlers.h``): the float blob, the
    int blob, the energy grid and the penetration grid's float16 cells."""
    return (
        float_blob(scene, lower, upper),
        jnp.asarray(int_blob(scene)),
        scene.field.values,
        scene.collide_field.corners.astype(jnp.float16),
    )


def _call_attrs(block: int, **cuda) -> dict:
    """Register the handlers of JAX's backend (once) and return the attributes the handler of
    that platform takes beyond the tables: on CUDA the block size and ``cuda`` (ints)."""
    plat = _platform()
    _register(plat)
    if plat != "cuda":
        return {}
    return {"block": np.int64(block), **{k: np.int64(v) for k, v in cuda.items()}}


def state_energy(scene, lower, upper, x, *, always: bool = False):
    """``(energy (), legal () bool)`` of one state ``x (6 + n_dof,)``: the native twin of
    :func:`atr_jax.grasp.evaluate.state_energy` (callers ``vmap``; one custom call per batch).

    With ``always=False`` (the planner's use) an illegal state's energy is +inf and its later
    tests are skipped; ``always=True`` computes every state's energy, as the JAX kernel does."""
    n_dof = x.shape[-1] - anneal.N_POSE
    extra = _call_attrs(CUDA_BLOCK)
    call = jax.ffi.ffi_call(
        TARGET,
        (
            jax.ShapeDtypeStruct(x.shape[:-1], jnp.float32),
            jax.ShapeDtypeStruct(x.shape[:-1], jnp.bool_),
        ),
        vmap_method="expand_dims",
    )
    return call(
        jnp.asarray(x, jnp.float32),
        *_scene_operands(scene, lower, upper),
        sizes=sizes(scene, n_dof),
        always=bool(always),
        **extra,
    )


def _scene_args(energy_fn):
    """``(scene, lower, upper)`` of an energy function made by :func:`energy_fn` or
    :func:`atr_jax.grasp.evaluate.energy_fn` (the fused planner evaluates the scene itself)."""
    func = getattr(energy_fn, "func", None)
    args = getattr(energy_fn, "args", ())
    if (
        getattr(func, "__name__", None) != "state_energy"
        or getattr(func, "__module__", None)
        not in ("atr_jax.planning.native", "atr_jax.grasp.evaluate")
        or len(args) != 3
    ):
        raise ValueError(
            "native.run: energy_fn must come from native.energy_fn or evaluate.energy_fn "
            f"(the fused planner computes the scene's energy itself), got {energy_fn!r}"
        )
    return args


def space_blob(space: anneal.SearchSpace) -> jax.Array:
    """``(9 n,)``: lower, upper, max_jump, default, free, circular, offset, clamp_lower,
    clamp_upper (``csrc/chain.h`` Space)."""
    parts = (
        space.lower,
        space.upper,
        space.max_jump,
        space.default,
        space.free,
        space.circular,
        space.offset,
        space.clamp_lower,
        space.clamp_upper,
    )
    return jnp.concatenate([jnp.asarray(p, jnp.float32) for p in parts], axis=-1)


def params_blob(params: anneal.AnnealParams) -> jax.Array:
    """``(8,)``: GraspIt's annealing constants in :class:`~atr_jax.planning.anneal.AnnealParams` order."""
    names = ("t0", "k0", "y_c", "y_dims", "h_c", "h_dims", "nbr_adj", "err_adj")
    return jnp.stack([jnp.asarray(getattr(params, n), jnp.float32) for n in names])


_INIT_CODES = {"default": 0, "random": 1, "random_legal": 2}


def cuda_lanes(tries_per_turn: int, split: int = 1) -> int:
    """The threads per chain of the CUDA fused planner for ``tries_per_turn`` tries of ``split``
    threads each: the power of two at or above their product, at most a warp (32)."""
    return min(32, 1 << max(0, int(tries_per_turn) * int(split) - 1).bit_length())


def run(
    key,
    energy_fn,
    space,
    params,
    threshold,
    settings: anneal.ChainSettings,
    *,
    lanes=None,
    split=None,
):
    """:func:`atr_jax.planning.anneal.run` of ONE chain as one native call (callers ``vmap``; one custom
    call runs every chain of the batch, each chain's whole loop in one go: ``csrc/chain.h``).

    The same algorithm, keys and random numbers (JAX's threefry, bit for bit), the energy on
    the same configuration of each state (:meth:`atr_jax.planning.anneal.SearchSpace.configuration`);
    an iteration's first legal try wins. The CPU draws the tries one after another; CUDA evaluates
    :func:`cuda_lanes` ``(settings.tries_per_turn)`` of them at once, one per thread of the
    chain. Returns ``(AnnealState, trace)`` as :func:`atr_jax.planning.anneal.run` does.

    ``lanes`` (1, 2, 4, ..., 32; default: 1 on the CPU, :func:`cuda_lanes` on CUDA) sets the
    threads per chain. On the CPU, ``lanes > 1`` emulates the CUDA layout with a thread per
    lane and the warp's ballot and shuffle as barriers (slow; for testing that layout's logic
    where no GPU is): the answers are the same as with one lane, or the call fails saying the
    lanes diverged.

    ``split`` (a power of two up to ``lanes``; default :data:`PLAN_SPLIT` on CUDA, 1 on the
    CPU) sets the threads per try: a round holds ``lanes // split`` tries, each one's queries
    spread over its ``split`` threads (``csrc/state.h``: evaluate_split; its energy summed in
    the one-thread order, so the decisions do not depend on the layout). ``lanes`` defaults
    then to :data:`PLAN_LANES` or :func:`cuda_lanes` ``(tries_per_turn, split)``."""
    scene, lower, upper = _scene_args(energy_fn)
    n = space.lower.shape[-1]
    if n > MAX_STATE:
        raise ValueError(f"native.run: a state of {n} variables (at most {MAX_STATE})")
    every = settings.record_every
    n_blocks = settings.n_steps // every if every > 0 else 0
    chain = np.asarray(
        [
            settings.n_steps,
            settings.n_tries,
            _INIT_CODES[settings.init],
            every,
            settings.draw_cap,
            n_blocks,
        ],
        np.int64,
    )
    on_cuda = _platform() == "cuda"
    if split is None:
        split = PLAN_SPLIT if on_cuda and lanes != 1 else 1
    if lanes is None:
        lanes = 1
        if on_cuda:
            lanes = PLAN_LANES or cuda_lanes(settings.tries_per_turn, split)
    if lanes not in (1, 2, 4, 8, 16, 32):
        raise ValueError(f"native.run: lanes={lanes!r} (1, 2, 4, 8, 16 or 32)")
    if split not in (1, 2, 4, 8, 16, 32) or split > lanes:
        raise ValueError(f"native.run: split={split!r} (a power of two up to lanes={lanes})")
    extra = _call_attrs(PLAN_CUDA_BLOCK)
    extra["lanes"] = np.int64(lanes)
    extra["split"] = np.int64(split)
    f32, i32 = jnp.float32, jnp.int32
    sd = jax.ShapeDtypeStruct
    shapes = (
        sd((n,), f32),  # x
        sd((), f32),  # energy
        sd((), i32),  # k
        sd((n,), f32),  # best_x
        sd((), f32),  # best_energy
        sd((), i32),  # n_legal
        sd((), i32),  # n_accept
        sd((), i32),  # step
        sd((), i32),  # steps_to_threshold
        sd((), i32),  # n_draws
        sd((n_blocks,), f32),  # trace
    )
    call = jax.ffi.ffi_call(PLAN_TARGET, shapes, vmap_method="expand_dims")
    out = call(
        jax.random.key_data(key).astype(jnp.uint32),
        *_scene_operands(scene, lower, upper),
        space_blob(space),
        params_blob(params),
        jnp.asarray(threshold, f32),
        sizes=sizes(scene, n - anneal.N_POSE),
        chain=chain,
        **extra,
    )
    x, energy, k, best_x, best_energy, n_legal, n_accept, step, to_threshold, n_draws, trace = out
    state = anneal.AnnealState(
        x=x,
        energy=energy,
        k=k,
        best_x=best_x,
        best_energy=best_energy,
        n_legal=n_legal,
        n_accept=n_accept,
        step=step,
        steps_to_threshold=to_threshold,
        n_draws=n_draws,
        tries=jnp.zeros_like(step),
    )
    return state, trace


def energy_fn(scene, lower, upper) -> jax.tree_util.Partial:
    """:func:`atr_jax.grasp.evaluate.energy_fn` with the native kernel: ``x -> (energy, legal)``."""
    return jax.tree_util.Partial(state_energy, scene, lower, upper)


__all__ = [
    "NativeUnavailable",
    "available",
    "cuda_lanes",
    "energy_fn",
    "build_log",
    "hand_too_big",
    "kernel_info",
    "library_path",
    "log_path",
    "machine_type",
    "record_path",
    "register_handlers",
    "verify_library",
    "params_blob",
    "run",
    "space_blob",
    "state_energy",
    "why_unavailable",
]
