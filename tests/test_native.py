"""The native energy kernel (atr_jax/planning/native.py, csrc/) against the JAX kernel it reimplements:
energies to float rounding and identical legality on 1e5 random states and 1e5 planner-like
states (neighbours of legal states: both with the penetration test's sphere groups cleared at
once and tested one by one), stacked scenes under vmap (the broadcast batch), an MJCF
hand with slide joints and joint references, planning decisions, and the build's errors."""

import itertools
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax.grasp import evaluate
from atr_jax.model import hand, hand_model, mjcf_hand, objects, scene
from atr_jax.planning import anneal, native, planner

ROOT = Path(__file__).resolve().parents[1]
GRIPPER = ROOT / "examples" / "gripper" / "gripper.xml"

pytestmark = pytest.mark.skipif(not native.available(), reason=str(native.why_unavailable()))


def _both(sc, lower, upper, x):
    """(JAX energy, JAX legal, native energy with always, native legal, early-exit legal)."""
    ref = jax.jit(jax.vmap(evaluate.state_energy, in_axes=(None, None, None, 0)))
    nat = jax.jit(
        jax.vmap(
            lambda s, lo, hi, x: native.state_energy(s, lo, hi, x, always=True),
            in_axes=(None, None, None, 0),
        )
    )
    fast = jax.jit(jax.vmap(native.state_energy, in_axes=(None, None, None, 0)))
    e0, l0 = (np.asarray(a) for a in ref(sc, lower, upper, x))
    e1, l1 = (np.asarray(a) for a in nat(sc, lower, upper, x))
    e2, l2 = (np.asarray(a) for a in fast(sc, lower, upper, x))
    return e0, l0, e1, l1, e2, l2


def _check(e0, l0, e1, l1, e2, l2, rtol=2e-5):
    assert np.array_equal(l0, l1), f"{(l0 != l1).sum()} legality mismatches (always)"
    assert np.array_equal(l0, l2), f"{(l0 != l2).sum()} legality mismatches (early exit)"
    fin = np.isfinite(e0)
    assert np.array_equal(fin, np.isfinite(e1))
    np.testing.assert_allclose(e1[fin], e0[fin], rtol=rtol, atol=1e-4)
    np.testing.assert_allclose(e2[l0], e0[l0], rtol=rtol, atol=1e-4)
    assert np.all(np.isposinf(e2[~l2])), "early exit: an illegal state's energy is +inf"


@pytest.fixture(scope="module")
def doorknob():
    """A scene with a half-space obstacle (the door) and a bounded one in the grid."""
    return scene.compile_scene(None, objects.load("doorknob")).scene, hand.paper_hand()


def _random_states(design, n, seed):
    space = anneal.search_space(design)
    keys = jax.random.split(jax.random.key(seed), n)
    return jax.vmap(lambda k: anneal.initial_state(k, space, "random"))(keys)


def _neighbour_states(sc, design, n, seed):
    """Planner-like states: neighbours of legal states at temperatures from hot to cold (most
    lie close to a legality boundary, as the planner's tries do)."""
    space = anneal.search_space(design)
    pool = _random_states(design, 8192, seed)
    legal = np.asarray(
        jax.jit(jax.vmap(evaluate.state_energy, in_axes=(None, None, None, 0)))(
            sc, design.lower, design.upper, pool
        )[1]
    )
    starts = pool[np.flatnonzero(legal)[:256]]
    assert starts.shape[0] == 256
    log_t = jnp.log(jnp.geomspace(1.0, 1e-4, n // 256).astype(jnp.float32))
    keys = jax.random.split(jax.random.key(seed + 1), (n // 256, 256))

    def one(key, x, lt):
        return anneal.neighbour(key, x, space, jnp.full(x.shape, lt))

    return jax.vmap(lambda ks, lt: jax.vmap(one, in_axes=(0, 0, None))(ks, starts, lt))(
        keys, log_t
    ).reshape(-1, starts.shape[-1])


def test_random_states_match_the_jax_kernel(doorknob):
    sc, d = doorknob
    out = _both(sc, d.lower, d.upper, _random_states(d, 100_000, 0))
    _check(*out)
    assert 0.05 < out[1].mean() < 0.95  # both outcomes well represented


def test_planner_like_states_match_the_jax_kernel(doorknob):
    sc, d = doorknob
    x = _neighbour_states(sc, d, 100_000, 1)
    out = _both(sc, d.lower, d.upper, x)
    _check(*out)
    assert 0.05 < out[1].mean() < 0.95


def test_sphere_groups_partition_the_spheres(doorknob):
    """The penetration test's groups: consecutive spheres of one body, at most GROUP_SIZE, all
    spheres once; each threshold covers its spheres (radius + L x distance to the centre)."""
    sc, _ = doorknob
    bounds = native.sphere_groups(sc)
    body = np.asarray(sc.sphere_body)
    assert bounds[0] == 0 and bounds[-1] == len(body) and np.all(np.diff(bounds) > 0)
    assert max(np.diff(bounds)) <= native.GROUP_SIZE
    for a, b in itertools.pairwise(bounds):
        assert np.all(body[a:b] == body[a])
    centres, thresholds = (np.asarray(v, np.float64) for v in native.group_thresholds(sc))
    pos, radius = np.asarray(sc.sphere_pos, np.float64), np.asarray(sc.sphere_radius)
    lip = float(sc.collide_field.lipschitz)
    for g, (a, b) in enumerate(itertools.pairwise(bounds)):
        need = radius[a:b] + lip * np.linalg.norm(pos[a:b] - centres[g], axis=1)
        assert thresholds[g] >= need.max() + 0.5 * native.GROUP_TOL


def test_unit_order_is_a_permutation_by_finger(doorknob):
    """The split layout's legality units (capsule pairs, distal spheres, sphere groups) in
    native.unit_order: each once, grouped by their first finger (the root's child above their
    bodies), that finger's one-finger units before its pairs."""
    sc, _ = doorknob
    order = native.unit_order(sc)
    n_pairs, n_distal = len(sc.capsule_pairs), len(sc.distal_spheres)
    groups = native.sphere_groups(sc)
    assert sorted(order) == list(range(n_pairs + n_distal + len(groups) - 1))
    parent = list(sc.kin.parent)

    def finger(b):
        while b > 0 and parent[b] > 0:
            b = parent[b]
        return b

    def key(u):
        if u < n_pairs:
            a, c = sc.capsule_pairs[u]
            f = sorted((finger(sc.capsule_body[a]), finger(sc.capsule_body[c])))
            return (f[0], 1)
        if u < n_pairs + n_distal:
            return (finger(sc.sphere_body[sc.distal_spheres[u - n_pairs]]), 0)
        return (finger(sc.sphere_body[groups[u - n_pairs - n_distal]]), 0)

    keys = [key(u) for u in order]
    assert keys == sorted(keys)
    assert len({k[0] for k in keys}) > 2  # the palm and several fingers


@pytest.mark.slow  # ~80 s on 2 cores; test_fused_planner_on_stacked_entries stays quick
def test_stacked_scenes_broadcast_as_per_object_calls():
    """Two objects' scenes stacked (the planner's object axis) and per-entry joint limits: the
    custom call's broadcast batch equals one call per object."""
    d = hand.paper_hand()
    scenes = [scene.compile_scene(None, objects.load(n)).scene for n in ("bowl", "stapler")]
    stacked = scene.stack_scenes(scenes)
    x = jnp.stack([_random_states(d, 2048, s) for s in (2, 3)])
    upper = jnp.stack([d.upper, d.upper.at[3].set(d.lower[3])])  # entry 1: DOF 3 locked
    lower = jnp.stack([d.lower, d.lower])
    fn = jax.vmap(
        jax.vmap(native.state_energy, in_axes=(None, None, None, 0)), in_axes=(0, 0, 0, 0)
    )
    e, legal = (np.asarray(a) for a in jax.jit(fn)(stacked, lower, upper, x))
    for o, sc in enumerate(scenes):
        e0, l0, *_ = _both(sc, lower[o], upper[o], x[o])
        assert np.array_equal(legal[o], l0)
        np.testing.assert_allclose(e[o][l0], e0[l0], rtol=2e-5, atol=1e-4)
    assert legal[1].sum() < legal[0].sum() or legal[0].sum() == 0  # the lock rejects states


def test_mjcf_hand_with_slide_joint_and_references(tmp_path):
    """The general kinematics path (a hinge's ``ref`` and a slide joint) of a user's hand."""
    text = GRIPPER.read_text()
    old = '<joint name="f2_dist" type="hinge" axis="0 -1 0" range="0 1.5"/>'
    assert old in text
    text = text.replace(
        old, '<joint name="f2_dist" type="slide" axis="0.3 0 1" range="-0.01 0.02" ref="0.005"/>'
    ).replace(
        '<joint name="f0_prox" type="hinge" axis="0 -1 0" range="-0.3 1.4"/>',
        '<joint name="f0_prox" type="hinge" axis="0 -1 0" range="-0.3 1.4" ref="0.4"/>',
    )
    text = text.replace("0.1 0.2  0.1 0.2  0.1 0.2", "0.1 0.2  0.1 0.2  0.1 0.01")
    path = tmp_path / "gripper.xml"
    path.write_text(text)
    (tmp_path / "assets").mkdir(exist_ok=True)
    spec = mjcf_hand.HandSpec(path, close={"*_prox": 1.0, "*_dist": 0.5}, keyframe="preshape")
    h = hand_model.from_spec(spec)
    sc = scene.compile_scene(None, objects.load("aerosol_can"), h).scene
    assert sc.kin.joint_ref, "the general path is exercised"
    d = h.design
    space = anneal.search_space(d)
    keys = jax.random.split(jax.random.key(4), 20_000)
    x = jax.vmap(lambda k: anneal.initial_state(k, space, "random"))(keys)
    x = x.at[:, :3].multiply(0.4)  # wrists near the can: contacts and penetration both happen
    _check(*_both(sc, d.lower, d.upper, x))


def test_mjcf_hand_with_two_joint_knuckles():
    """Bodies with two joints (the Allegro-like fixture's spread + flexion knuckles): chains of
    kinematic entries, the same in both kernels."""
    path = Path(__file__).resolve().parent / "data" / "hands" / "allegro_like.xml"
    close = {"*_flex": 1.0, "*_medial": 1.0, "*_distal": 0.5}
    h = hand_model.from_spec(mjcf_hand.HandSpec(path, close=close, sag=0.004))
    sc = scene.compile_scene(None, objects.load("aerosol_can"), h).scene
    assert "ff_proximal[ff_spread]" in sc.kin.body_names, "the chains are exercised"
    d = h.design
    x = _random_states(d, 4_000, 7).at[:, :3].multiply(0.4)
    both = _both(sc, d.lower, d.upper, x)
    _check(*both)
    assert 0 < both[1].sum() < len(x)  # legal and illegal states both


def test_planner_decisions_equal_with_either_kernel(doorknob):
    """A short plan: the same neighbours accepted, so the same draws, best states and
    energies to float rounding (one try per turn, the CPU's mode)."""
    sc, d = doorknob
    space = anneal.search_space(d)
    settings = planner.PlanSettings(16, anneal.ChainSettings(n_steps=300, init="random_legal"))
    a = planner.plan(jax.random.key(5), evaluate.energy_fn(sc, d.lower, d.upper), space, settings)
    b = planner.plan(jax.random.key(5), native.energy_fn(sc, d.lower, d.upper), space, settings)
    np.testing.assert_array_equal(np.asarray(a.n_draws), np.asarray(b.n_draws))
    np.testing.assert_array_equal(np.asarray(a.n_legal), np.asarray(b.n_legal))
    np.testing.assert_allclose(np.asarray(b.best_energy), np.asarray(a.best_energy), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(b.best_x), np.asarray(a.best_x), atol=1e-5)


def test_missing_compiler_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
    with pytest.raises(native.NativeUnavailable, match="cannot run .*no-such-compiler"):
        native.library_path("cpu")
    monkeypatch.setenv("CXX", "false")  # runs, but builds nothing
    with pytest.raises(native.NativeUnavailable, match="building the cpu kernel failed"):
        native.library_path("cpu")


def test_build_is_cached_by_source(tmp_path, monkeypatch):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    first = native.library_path("cpu")
    mtime = first.stat().st_mtime_ns
    assert native.library_path("cpu") == first and first.stat().st_mtime_ns == mtime
    assert first.parent.parent == tmp_path / "native"


_QUERY_BATCH_SCRIPT = """
import sys, jax, numpy as np
from atr_jax.model import hand, objects, scene
from atr_jax.planning import anneal, native
sc, d = scene.compile_scene(None, objects.load("doorknob")).scene, hand.paper_hand()
keys = jax.random.split(jax.random.key(3), 4096)
x = jax.vmap(lambda k: anneal.initial_state(k, anneal.search_space(d), "random"))(keys)
for always in (True, False):
    f = jax.jit(jax.vmap(lambda x: native.state_energy(sc, d.lower, d.upper, x, always=always)))
    e, legal = f(x)
    np.save(sys.argv[1] + str(always) + "_e.npy", np.asarray(e))
    np.save(sys.argv[1] + str(always) + "_l.npy", np.asarray(legal))
print(native.library_path("cpu"))
"""


@pytest.mark.slow  # a second build of the CPU library (~40 s on 2 cores)
def test_query_batch_of_a_build_changes_no_answer(tmp_path):
    """$ATR_NATIVE_FLAGS reaches the compiler and makes its own cached build: the kernel with
    one query at a time (-DATR_QUERY_BATCH=1, a candidate for the GPU) gives the default
    build's (32) energies and legality bit for bit, with and without the early exit."""
    libs = []
    for flags in ("", "-DATR_QUERY_BATCH=1"):
        env = {**os.environ, "ATR_NATIVE_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
        res = subprocess.run(
            [sys.executable, "-c", _QUERY_BATCH_SCRIPT, str(tmp_path / f"q{len(libs)}_")],
            capture_output=True, text=True, env=env, cwd=ROOT,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr[-2000:]
        libs.append(res.stdout.strip().splitlines()[-1])
    assert libs[0] != libs[1]
    for name in ("True_e", "True_l", "False_e", "False_l"):
        a, b = (np.load(tmp_path / f"q{i}_{name}.npy") for i in (0, 1))
        np.testing.assert_array_equal(a, b, name)
    assert 0.05 < np.load(tmp_path / "q0_True_l.npy").mean() < 0.95


@pytest.mark.skipif(shutil.which("nvcc") is None, reason="nvcc not installed")
@pytest.mark.parametrize(
    "flags",
    [
        "",
        # the layout before evaluate_split (benchmarks/fused_gpu.sh's baseline build)
        pytest.param("-DATR_CUDA_BATCHED=1 -DATR_LDG=0", marks=pytest.mark.slow, id="batched"),
        pytest.param("-DATR_NOINLINE=1", marks=pytest.mark.slow, id="noinline"),
    ],
)
def test_cuda_source_compiles(tmp_path, flags):
    """The CUDA handler builds (CI has no GPU to run it: the device benchmark runs it)."""
    import jax.ffi

    cmd = [
        "nvcc", "-O3", "-std=c++17", "-shared", "-Xcompiler", "-fPIC", "-arch=sm_90",
        *flags.split(), f"-I{jax.ffi.include_dir()}", str(ROOT / "atr_jax" / "planning" / "csrc" / "cuda.cu"),
        "-o", str(tmp_path / "k.so"),
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, env=os.environ)
    assert res.returncode == 0, res.stderr[-2000:]


# ----------------------------------------------------------------------------- the fused planner


def _hooks():
    import ctypes

    lib = ctypes.cdll.LoadLibrary(str(native.library_path("cpu")))
    lib.atr_uniform.restype = ctypes.c_float
    lib.atr_uniform.argtypes = [ctypes.c_uint32] * 3
    return lib


def test_random_numbers_are_jax_threefry_bit_for_bit():
    """fold_in, split and uniform of the native generator equal jax.random's on raw keys."""
    import ctypes

    lib = _hooks()
    keys = jax.random.split(jax.random.key(7), 64)
    data = np.asarray(jax.random.key_data(keys))
    out = (ctypes.c_uint32 * 2)()
    for key, (a, b) in zip(keys[:16], data[:16], strict=True):
        for d in (0, 1, 5, 123_456):
            lib.atr_fold_in(int(a), int(b), d, out)
            want = np.asarray(jax.random.key_data(jax.random.fold_in(key, d)))
            assert list(out) == list(want)
        pair = np.asarray(jax.random.key_data(jax.random.split(key)))
        lib.atr_fold_in(int(a), int(b), 1, out)
        assert list(out) == list(pair[1])
    for key, (a, b) in zip(keys, data, strict=True):
        u = np.asarray(jax.random.uniform(key, (30,), dtype=jnp.float32))
        got = np.asarray([lib.atr_uniform(int(a), int(b), i) for i in range(30)], np.float32)
        assert np.array_equal(got, u)
        u0 = float(jax.random.uniform(key, (), dtype=jnp.float32))
        assert lib.atr_uniform(int(a), int(b), 0) == np.float32(u0)


# The whole-planner comparisons in GraspIt's posture space take ~25 s more; the quick suite
# keeps the per-DOF ones and the eigen neighbour law (the kernel's only posture-specific step).
QUICK_DOF_SLOW_EIGEN = [
    "dof",
    pytest.param("graspit_eigen", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("posture", anneal.POSTURES)
def test_neighbour_matches_the_jax_neighbour(posture):
    """anneal.neighbour from the same key: equal up to float rounding of log1p/expm1, over
    temperatures from GraspIt's hot start to its cold end, locked and circular variables, in
    either posture space."""
    import ctypes

    lib = _hooks()
    d = hand.paper_hand()
    space = anneal.search_space(d, posture=posture)
    space = space.replace(upper=space.upper.at[16].set(space.lower[16]))  # one locked DOF
    blob = np.asarray(native.space_blob(space), np.float32)
    n = space.lower.shape[0]
    rng = np.random.default_rng(0)
    keys = jax.random.split(jax.random.key(8), 400)
    data = np.asarray(jax.random.key_data(keys))
    xs = np.asarray(jax.vmap(lambda k: anneal.initial_state(k, space, "random"))(keys))
    log_t = rng.uniform(np.log(1e-12), np.log(1e6), 400).astype(np.float32)
    want = np.asarray(
        jax.vmap(lambda k, x, lt: anneal.neighbour(k, x, space, jnp.full(x.shape, lt)))(
            keys, xs, log_t
        )
    )
    ptr = ctypes.POINTER(ctypes.c_float)
    got = np.zeros_like(want)
    for i in range(400):
        x = np.ascontiguousarray(xs[i], np.float32)
        o = np.zeros(n, np.float32)
        lib.atr_neighbour(
            ctypes.c_uint32(int(data[i, 0])), ctypes.c_uint32(int(data[i, 1])),
            x.ctypes.data_as(ptr), blob.ctypes.data_as(ptr), ctypes.c_float(log_t[i]),
            ctypes.c_int64(n), o.ctypes.data_as(ptr),
        )  # fmt: skip
        got[i] = o
    scale = np.asarray(space.upper - space.lower) + 1e-6
    assert np.max(np.abs(got - want) / scale) < 1e-5
    assert np.all(got[:, 16] == space.lower[16])  # the locked DOF stays at lower


def test_neighbour_expm1_and_log1p_are_correctly_rounded():
    """The neighbour's own expm1 / log1p (double-precision polynomials, so that its loop
    vectorises) against numpy's float64 functions rounded to float32, on 2e5 log-uniform
    values: within one float32 ulp everywhere and equal but for a handful; inf and NaN kept."""
    import ctypes

    lib = _hooks()
    rng = np.random.default_rng(3)
    x = np.exp(rng.uniform(np.log(1e-12), np.log(1e12), 200_000)).astype(np.float32)
    x = np.concatenate([x, np.float32([0.0, 1e-2, 1e-4, 88.0, 100.0, 709.0, 1e30, np.inf])])
    ptr = ctypes.POINTER(ctypes.c_float)
    e, lg = np.zeros_like(x), np.zeros_like(x)
    lib.atr_expm1_log1p(x.ctypes.data_as(ptr), ctypes.c_int64(x.size), e.ctypes.data_as(ptr),
                        lg.ctypes.data_as(ptr))  # fmt: skip
    with np.errstate(over="ignore"):
        want_e = np.expm1(x.astype(np.float64)).astype(np.float32)
    want_lg = np.log1p(x.astype(np.float64)).astype(np.float32)
    for got, want in ((e, want_e), (lg, want_lg)):
        fin = np.isfinite(want)
        np.testing.assert_array_equal(got[~fin], want[~fin])
        ulp = np.abs(got[fin] - want[fin]) / np.spacing(np.abs(want[fin]))
        assert ulp.max() <= 1.0 and np.mean(ulp > 0) < 1e-4
    nan = np.float32([np.nan])
    lib.atr_expm1_log1p(nan.ctypes.data_as(ptr), ctypes.c_int64(1), e.ctypes.data_as(ptr),
                        lg.ctypes.data_as(ptr))  # fmt: skip
    assert np.isnan(e[0]) and np.isnan(lg[0])


def _plans(sc, d, chains, steps, posture="dof", **chain_kw):
    space = anneal.search_space(d, posture=posture)
    chain = anneal.ChainSettings(n_steps=steps, init="random_legal", **chain_kw)
    fn = evaluate.energy_fn(sc, d.lower, d.upper)
    out = []
    for name in ("xla", "fused"):
        settings = planner.PlanSettings(chains, chain, threshold=60.0, planner=name)
        out.append(planner.plan(jax.random.key(9), fn, space, settings))
    return out


@pytest.mark.parametrize("posture", QUICK_DOF_SLOW_EIGEN)
def test_fused_planner_makes_the_xla_planners_decisions(doorknob, posture):
    """64 chains x 400 iterations (with a trace): per chain the same draws, legal and accepted
    iterations, counter and threshold step as the XLA planner for nearly every chain (an ulp
    of the C library's log1p/expm1 against XLA's may move one try across a boundary), and the
    same best energies and states (joint values, in either posture space) to float rounding
    where the decisions agree."""
    sc, d = doorknob
    a, b = _plans(sc, d, 64, 400, posture, record_every=100)
    fields = ("n_draws", "n_legal", "n_iterations", "k_final", "steps_to_threshold")
    same = np.all([np.asarray(getattr(a, f)) == np.asarray(getattr(b, f)) for f in fields], 0)
    assert same.mean() >= 0.9, f"only {same.mean():.2f} of the chains agree"
    np.testing.assert_allclose(
        np.asarray(b.best_energy)[same], np.asarray(a.best_energy)[same], rtol=1e-4
    )
    np.testing.assert_allclose(np.asarray(b.trace)[same], np.asarray(a.trace)[same], rtol=1e-4)
    np.testing.assert_allclose(np.asarray(b.best_x)[same], np.asarray(a.best_x)[same], atol=1e-4)
    assert np.asarray(b.trace).shape == (64, 4)


@pytest.mark.parametrize("posture", QUICK_DOF_SLOW_EIGEN)
def test_teacher_forced_replay_of_the_fused_planner(doorknob, posture):
    """Teacher forcing: the fused planner's own state after n legal iterations (64 chains, three
    n from hot to cooler) advanced by the JAX step (anneal.step with every try in one turn, on
    anneal.run's key schedule) until one more legal iteration must be, for every chain, the
    fused planner's state after n + 1: the same draws, iterations, acceptances, counter and
    threshold step, the same state and energies to float rounding (the state in the posture
    space's own variables)."""
    sc, d = doorknob
    space = anneal.search_space(d, posture=posture)
    fn = evaluate.energy_fn(sc, d.lower, d.upper)
    params = anneal.AnnealParams()
    keys = jax.random.split(jax.random.key(11), 64)
    threshold = jnp.float32(60.0)

    def fused(n):
        s = anneal.ChainSettings(n_steps=n, init="random_legal")
        one = lambda k: native.run(k, fn, space, params, threshold, s)[0]  # noqa: E731
        return jax.jit(jax.vmap(one))(keys)

    whole = anneal.ChainSettings(n_steps=1, init="random_legal", tries_per_turn=11)

    def replay(key, state):
        key_steps = jax.random.split(key)[1]
        target, start = state.n_legal + 1, state.step

        def body(st):
            key_it = jax.random.fold_in(key_steps, st.step)
            return anneal.step(key_it, st, fn, space, params, threshold, whole)

        return jax.lax.while_loop(
            lambda st: (st.n_legal < target) & (st.step < start + 100), body, state
        )

    replay = jax.jit(jax.vmap(replay))
    for n in (20, 120, 400):
        before, after = fused(n), fused(n + 1)
        got = replay(keys, before)
        for f in ("n_legal", "n_accept", "step", "n_draws", "k", "steps_to_threshold"):
            np.testing.assert_array_equal(
                np.asarray(getattr(got, f)), np.asarray(getattr(after, f)), f
            )
        for f in ("x", "energy", "best_x", "best_energy"):
            np.testing.assert_allclose(
                np.asarray(getattr(got, f)), np.asarray(getattr(after, f)), rtol=1e-5, atol=1e-5
            )
        assert np.all(np.asarray(after.n_legal) == n + 1)


@pytest.mark.parametrize(
    ("lanes", "split"),
    [
        (2, 1),
        (4, 1),
        (16, 1),
        (32, 1),
        (4, 2),
        (16, 4),
        pytest.param(8, 8, marks=pytest.mark.slow),
        pytest.param(32, 8, marks=pytest.mark.slow),
        pytest.param(32, 32, marks=pytest.mark.slow),
    ],
)
def test_cuda_lane_layout_emulated_on_the_cpu_makes_one_lanes_decisions(doorknob, lanes, split):
    """The CUDA kernel's layout (a chain's tries spread over slots of `split` of its `lanes`
    threads, the first legal one found by a ballot and its state sent by shuffles; a try's
    capsule pairs, distal spheres, sphere groups and contact sites spread over its slot, the
    energy summed in the one-thread order: csrc/chain.h run_chain, csrc/state.h
    evaluate_split), emulated on the CPU with a thread per lane, ends every chain exactly where
    one lane does (evaluate with its query batch): the same draws, iterations, acceptances,
    states and energies, bit for bit. 11 tries in 2, 4 or 16 slots take 6, 3 or 1 rounds; 32
    leave 21 idle; the 32 initial draws likewise; one slot of 8 or 32 lanes runs the tries one
    after another."""
    sc, d = doorknob
    space = anneal.search_space(d)
    fn = evaluate.energy_fn(sc, d.lower, d.upper)
    keys = jax.random.split(jax.random.key(5), 6)
    s = anneal.ChainSettings(n_steps=60, init="random_legal", record_every=20)

    def plan(n_lanes, n_split):
        one = lambda k: native.run(  # noqa: E731
            k, fn, space, anneal.AnnealParams(), jnp.float32(60.0), s, lanes=n_lanes, split=n_split
        )
        return jax.jit(jax.vmap(one))(keys)

    (a, ta), (b, tb) = plan(1, 1), plan(lanes, split)
    for f in anneal.AnnealState._fields:
        np.testing.assert_array_equal(np.asarray(getattr(b, f)), np.asarray(getattr(a, f)), f)
    np.testing.assert_array_equal(np.asarray(tb), np.asarray(ta))
    assert np.all(np.asarray(a.n_draws) > np.asarray(a.n_legal))  # some tries were illegal


def test_lanes_must_be_a_power_of_two_up_to_a_warp(doorknob):
    sc, d = doorknob
    fn = evaluate.energy_fn(sc, d.lower, d.upper)
    s = anneal.ChainSettings(n_steps=2)
    space, params = anneal.search_space(d), anneal.AnnealParams()
    with pytest.raises(ValueError, match="lanes=3"):
        native.run(jax.random.key(0), fn, space, params, 1.0, s, lanes=3)
    for split in (3, 8):  # not a power of two; more than the lanes
        with pytest.raises(ValueError, match=f"split={split}"):
            native.run(jax.random.key(0), fn, space, params, 1.0, s, lanes=4, split=split)


@pytest.mark.parametrize(
    "steps",  # statistical (~60 s at 1000 steps): the per-decision equivalence tests stay quick
    [
        pytest.param(1000, marks=pytest.mark.slow, id="1000-slow"),
        pytest.param(20_000, marks=pytest.mark.slow, id="20000-slow"),
    ],
)
def test_fused_planner_best_energy_quantiles_match(doorknob, steps):
    """Statistical equivalence on a longer plan (where single chains may part ways): the best
    energies' quartiles of the fused planner lie within bootstrap bounds of the XLA
    planner's (128 chains x 1,000 iterations; 20,000 in the slow run)."""
    sc, d = doorknob
    a, b = _plans(sc, d, 128, steps)
    ea, eb = np.asarray(a.best_energy), np.asarray(b.best_energy)
    rng = np.random.default_rng(0)
    boot = np.quantile(rng.choice(ea, (2000, ea.size)), [0.25, 0.5, 0.75], axis=1)
    lo, hi = np.quantile(boot, [0.005, 0.995], axis=1)
    q = np.quantile(eb, [0.25, 0.5, 0.75])
    assert np.all((q >= lo) & (q <= hi)), (q, lo, hi)


def test_fused_planner_on_stacked_entries():
    """The entry mode of a batched sweep (per-entry scenes, limits and thresholds) through the
    fused planner equals one fused call per entry."""
    d = hand.paper_hand()
    scenes = [scene.compile_scene(None, objects.load(n)).scene for n in ("bowl", "wrench")]
    uppers = np.stack([np.asarray(d.upper), np.asarray(d.upper)])
    uppers[1, 5] = np.asarray(d.lower)[5]  # entry 1: DOF 5 locked
    lowers = np.stack([np.asarray(d.lower)] * 2)
    init = np.asarray(d.init)
    spaces = [
        anneal.search_space(hand.design_from_arrays(lo, hi, np.clip(init, lo, hi)))
        for lo, hi in zip(lowers, uppers, strict=True)
    ]
    space = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *spaces)
    fn = evaluate.energy_fn(scene.stack_scenes(scenes), jnp.asarray(lowers), jnp.asarray(uppers))
    chain = anneal.ChainSettings(n_steps=150, init="random_legal")
    settings = planner.PlanSettings(8, chain, planner="fused")
    keys = jax.random.split(jax.random.key(10), 2)
    thresholds = jnp.asarray([55.0, 65.0])
    both = planner.plan(keys, fn, space, settings, thresholds=thresholds)
    for o, sc in enumerate(scenes):
        one = planner.plan(
            keys[o],
            evaluate.energy_fn(sc, jnp.asarray(lowers[o]), jnp.asarray(uppers[o])),
            spaces[o],
            settings.replace(threshold=float(thresholds[o])),
        )
        for f in ("n_draws", "n_legal", "steps_to_threshold", "best_energy"):
            assert np.array_equal(np.asarray(getattr(both, f))[o], np.asarray(getattr(one, f)))
    assert np.all(np.asarray(both.best_x)[1][:, 6 + 5] == lowers[1, 5])


def test_cuda_lanes_are_the_power_of_two_at_or_above_the_tries():
    got = [native.cuda_lanes(t) for t in (1, 2, 3, 8, 11, 16, 17, 40)]
    assert got == [1, 2, 4, 8, 16, 16, 32, 32]
    got = [native.cuda_lanes(11, split) for split in (1, 2, 4, 8, 32)]  # tries x split lanes
    assert got == [16, 32, 32, 32, 32]
    assert native.cuda_lanes(1, 8) == 8


def test_resolve_planner():
    assert planner.resolve_planner("xla") == "xla"
    assert planner.resolve_planner("auto") == "fused"  # the kernel builds here (module skip)
    assert planner.resolve_planner("fused") == "fused"
    with pytest.raises(ValueError, match="planner: must be one of"):
        planner.resolve_planner("fast")
    with pytest.raises(ValueError, match="PlanSettings.planner"):
        planner.PlanSettings(4, anneal.ChainSettings(n_steps=1), planner="auto")
    with pytest.raises(ValueError, match="energy_fn must come from"):
        native.run(jax.random.key(0), lambda x: (0.0, True), None, None, 0.0, None)


def test_resume_refuses_another_planner():
    """A run's rows record the planner; a resume that would plan with another one stops
    naming both (rows from before the field are the XLA planner's)."""
    from atr_jax.atr import checkpoint, config, loop

    cfg = config.PRESETS["smoke"]
    checkpoint.check_planner(
        loop.LoopState(rows=tuple([{"planner": "fused"}])), cfg.replace(planner="auto")
    )
    checkpoint.check_planner(loop.LoopState(rows=tuple([{}])), cfg.replace(planner="xla"))
    with pytest.raises(ValueError, match=r"planned with planner \['xla'\].*resolves to 'fused'"):
        checkpoint.check_planner(
            loop.LoopState(rows=tuple([{}, {"planner": "xla"}])), cfg.replace(planner="auto")
        )
    diff = config.result_differences(
        {**cfg.to_dict(), "planner": "xla"}, cfg.replace(planner="auto")
    )
    assert diff == ["planner: 'xla' -> 'fused'"]
    old = {k: v for k, v in cfg.to_dict().items() if k != "planner"}  # written before the field
    assert config.result_differences(old, cfg.replace(planner="xla")) == []


def test_fused_planner_is_not_sharded():
    from atr_jax.util import parallel

    mesh = parallel.chain_mesh(jax.devices()[:1])
    assert planner.resolve_planner("auto", mesh) == "fused"  # one device: nothing to shard
    # a mesh of two devices (a stand-in: this process has one CPU device)
    many = types.SimpleNamespace(devices=np.asarray(jax.devices() * 2), size=2)
    assert planner.resolve_planner("auto", many) == "xla"
    with pytest.raises(ValueError, match="does not shard"):
        planner.resolve_planner("fused", many)
