"""The native energy kernel (atr_jax/native.py, csrc/) against the JAX kernel it reimplements:
energies to float rounding and identical legality on 1e5 random states and 1e5 planner-like
states (neighbours of legal states), stacked scenes under vmap (the broadcast batch), an MJCF
hand with slide joints and joint references, planning decisions, and the build's errors."""

import os
import shutil
import subprocess
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax import anneal, evaluate, hand, hand_model, mjcf_hand, native, objects, planner, scene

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
    text = text.replace("0.2 0.3  0.2 0.3  0.2 0.3", "0.2 0.3  0.2 0.3  0.2 0.01")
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


@pytest.mark.skipif(shutil.which("nvcc") is None, reason="nvcc not installed")
def test_cuda_source_compiles(tmp_path):
    """The CUDA handler builds (CI has no GPU to run it: the device benchmark runs it)."""
    import jax.ffi

    cmd = [
        "nvcc", "-O3", "-std=c++17", "-shared", "-Xcompiler", "-fPIC", "-arch=sm_90",
        f"-I{jax.ffi.include_dir()}", str(ROOT / "atr_jax" / "csrc" / "cuda.cu"),
        "-o", str(tmp_path / "k.so"),
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, env=os.environ)
    assert res.returncode == 0, res.stderr[-2000:]
