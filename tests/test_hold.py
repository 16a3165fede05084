"""The MJX hold check (atr_jax/grasp/hold.py) against MuJoCo C, plus its physics cases.

Quick tests use the float64 MuJoCo C reference (:func:`hold.reference`, milliseconds per
grasp); the MJX tests compile MJX's step (a minute or more on a 2-core CPU) and are
slow-marked. The quick smoke run (tests/test_atr_run.py) runs the MJX check of every design.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np
import pytest
import trimesh

from atr_jax.atr import config
from atr_jax.grasp import hold
from atr_jax.model import hand, objects


class _Box(NamedTuple):
    """The fields of :class:`atr_jax.model.objects.GraspObject` that the hold check reads."""

    name: str
    mesh: trimesh.Trimesh
    mass: float
    com: np.ndarray
    friction: float
    pieces: list


def _box(mass=0.1):
    mesh = trimesh.creation.box(extents=[0.07, 0.04, 0.035])
    return _Box("box", mesh, mass, np.zeros(3), 1.0, [mesh])


def _clamp(height=-0.0225):
    """Middle and opposing fingers flexed 90 deg: their proximal pads face each other 70 mm
    apart (palm radius 45 mm - link radius 10 mm), clamping the 70 mm box standing on the
    palm. Returns ``(q (24,), wrist (3, 4))``, wrist = the palm pose in the box frame."""
    q = np.asarray(hand.paper_hand().init, np.float64).copy()
    q[[8, 20]] = math.pi / 2  # middle / opposing proximal flexion
    q[[10, 22]] = 0.0  # their distal flexion
    wrist = np.zeros((3, 4))
    wrist[:, :3] = np.eye(3)
    wrist[:, 3] = [0.0, 0.0, height]
    return q, wrist


def _reference_holds(hm, qpos, ctrl, params):
    out = [hold.reference(hm, qpos, ctrl, params, k) for k in range(6)]
    disp = np.array([o[2] for o in out])
    rot = np.array([o[3] for o in out])
    ok = (disp < params.max_displacement) & (rot < math.radians(params.max_rotation_deg))
    return bool(ok.all()), disp, rot


def test_clamp_of_a_light_box_holds_in_mujoco_c():
    params = hold.HoldParams()
    hm = hold.hold_model(hand.paper_hand(), _box(), params=params)
    qpos, ctrl = hold.initial_state(hm, *_clamp())
    ok, disp, rot = _reference_holds(hm, qpos, ctrl, params)
    assert ok, (disp, rot)
    assert disp.max() < 0.005


@pytest.mark.slow
def test_mjx_programs_are_dropped_near_the_memory_map_limit(monkeypatch):
    """Past half of vm.max_map_count, check() drops the compiled hold programs before compiling
    another (each maps thousands of regions; past the limit the next compilation segfaults),
    and its answers are unchanged."""
    from atr_jax.util import parallel

    params = hold.HoldParams(settle_steps=5, shake_steps=5)
    q, wrist = _clamp()
    qs, ws = np.stack([q, q]), np.stack([wrist, wrist])
    first = hold.check(hand.paper_hand(), _box(), qs[:1], ws[:1], params=params)
    assert hold.live_programs() >= 1
    n, limit = parallel.memory_maps()
    assert (n > 0 and limit > n) or (n, limit) == (0, 0)
    monkeypatch.setattr(parallel, "memory_maps", lambda: (40_000, 65_530))
    two = hold.check(hand.paper_hand(), _box(), qs, ws, params=params)  # another chunk shape
    assert hold.live_programs() == 1
    for k in ("holds", "displacement", "rotation"):
        np.testing.assert_allclose(two[k][0], first[k][0], atol=1e-5)


def test_hand_far_from_the_object_never_holds_in_mujoco_c():
    params = hold.HoldParams()
    hm = hold.hold_model(hand.paper_hand(), _box(), params=params)
    qpos, ctrl = hold.initial_state(hm, *_clamp(height=-0.3))
    ok, disp, _ = _reference_holds(hm, qpos, ctrl, params)
    assert not ok
    # every direction: the free box falls ~ g t^2 / 2 = 19.6 cm in 0.2 s
    assert np.all(disp > 0.1), disp


def test_hold_model_is_the_design_with_its_locked_joints_fixed():
    d = hand.paper_hand()
    lower = np.asarray(d.lower).copy()
    upper = np.asarray(d.upper).copy()
    lower[2], upper[2] = 0.3, 0.3  # lock left/proximal_flexion at 0.3
    lower[3], upper[3] = -0.1, 0.2  # demote left/proximal_twist
    init = np.clip(np.asarray(d.init), lower, upper)
    design = hand.design_from_arrays(lower, upper, init)
    hm = hold.hold_model(design, _box())
    ref = hand.hand_model(design)  # the MjSpec path of hand_iterNN.xml
    for name in hand.DOF_NAMES:
        j = mujoco.mj_name2id(hm.model, mujoco.mjtObj.mjOBJ_JOINT, name)
        k = mujoco.mj_name2id(ref, mujoco.mjtObj.mjOBJ_JOINT, name)
        np.testing.assert_allclose(hm.model.jnt_range[j], ref.jnt_range[k], atol=1e-7)
    assert hm.target_offset[2] == 0.0  # a locked flexion DOF is not squeezed
    assert hm.target_offset[8] > 0.0
    # the locked joint stays at its value while the hand squeezes the clamped box
    qpos, ctrl = hold.initial_state(hm, *_clamp())
    data = mujoco.MjData(hm.model)
    data.qpos[:], data.ctrl[:] = qpos, ctrl
    for _ in range(100):
        mujoco.mj_step(hm.model, data)
    assert abs(data.qpos[hm.hand_qadr[2]] - 0.3) < 1e-3


def test_every_design_shares_one_mjx_program():
    """The MJX models of two designs differ only in traced leaves (ranges, not static fields
    such as a keyframe), so :func:`hold.simulate` compiles once per object."""
    import jax
    from mujoco import mjx

    d = hand.paper_hand()
    lower, upper = np.asarray(d.lower).copy(), np.asarray(d.upper).copy()
    lower[2], upper[2] = 0.3, 0.3
    d2 = hand.design_from_arrays(lower, upper, np.clip(np.asarray(d.init), lower, upper))
    m1, m2 = (mjx.put_model(hold.hold_model(x, _box()).model, impl="jax") for x in (d, d2))
    assert jax.tree_util.tree_structure(m1) == jax.tree_util.tree_structure(m2)
    assert not np.array_equal(np.asarray(m1.jnt_range), np.asarray(m2.jnt_range))


def test_object_is_placed_at_the_inverse_of_the_palm_pose():
    hm = hold.hold_model(hand.paper_hand(), _box())
    rot = np.zeros(9)
    mujoco.mju_euler2Quat(q4 := np.zeros(4), np.array([0.3, -0.2, 1.1]), "xyz")
    mujoco.mju_quat2Mat(rot, q4)
    wrist = np.concatenate([rot.reshape(3, 3), [[0.01], [-0.02], [-0.1]]], axis=1)
    qpos, _ = hold.initial_state(hm, np.asarray(hand.paper_hand().init), wrist)
    data = mujoco.MjData(hm.model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(hm.model, data)
    b = hm.obj_body
    # object frame -> palm frame composed with palm -> object frame is the identity
    np.testing.assert_allclose(data.xmat[b].reshape(3, 3) @ wrist[:, :3], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(
        data.xmat[b].reshape(3, 3) @ wrist[:, 3] + data.xpos[b], 0, atol=1e-9
    )


@pytest.mark.parametrize("name", objects.NAMES)
def test_every_builtin_object_is_finite_in_mujoco_c(name):
    """Quick NaN check of every object's hold model (MuJoCo C; the MJX one is slow-marked)."""
    obj = objects.load(name)
    params = hold.HoldParams(settle_steps=20, shake_steps=30)
    hm = hold.hold_model(hand.paper_hand(), obj, params=params)
    q = np.asarray(hand.paper_hand().init, np.float64)
    wrist = np.zeros((3, 4))
    wrist[:, :3] = np.eye(3)
    wrist[:, 3] = np.asarray(obj.com) - [0, 0, obj.max_radius]  # palm under the object
    qpos, ctrl = hold.initial_state(hm, q, wrist)
    pos, quat, disp, rot = hold.reference(hm, qpos, ctrl, params, 5)
    assert np.isfinite(pos).all() and np.isfinite(quat).all() and math.isfinite(disp)


def test_bad_parameters_name_the_field():
    with pytest.raises(ValueError, match="HoldParams.shake_steps"):
        hold.HoldParams(shake_steps=0).validate()
    with pytest.raises(ValueError, match="HoldParams.max_rotation_deg"):
        hold.HoldParams(max_rotation_deg=float("nan")).validate()
    with pytest.raises(ValueError, match=r"^config\.hold\.max_displacement: .*-1\.0"):
        config.RunConfig(hold=config.HoldSettings(max_displacement=-1.0)).validate()
    with pytest.raises(ValueError, match=r"^config\.hold\.prune: .*True"):
        config.RunConfig(hold=config.HoldSettings(check=False, prune=True)).validate()
    with pytest.raises(ValueError, match=r"^config\.hold\.check: .*1"):
        config.RunConfig(hold=config.HoldSettings(check=1)).validate()
    hm = hold.hold_model(hand.paper_hand(), _box())
    with pytest.raises(ValueError, match="wrist"):
        hold.initial_state(hm, np.zeros((2, 24)), np.zeros((3, 3, 4)))
    with pytest.raises(ValueError, match="chunk_size"):
        hold.check(hand.paper_hand(), _box(), np.zeros((1, 24)), np.zeros((1, 3, 4)), chunk_size=0)


def test_no_grasps_compiles_nothing():
    res = hold.check(hand.paper_hand(), _box(), np.zeros((0, 24)), np.zeros((0, 3, 4)))
    assert res["holds"].shape == (0,) and res["displacement"].shape == (0, 6)


# ---------------------------------------------------------------------------------------------
# MJX (compiles mjx.step: slow on a CPU)
# ---------------------------------------------------------------------------------------------


def _cases():
    """Clamp, clamp slightly off-centre and tilted, and far: ``(q (3, 24), wrist (3, 3, 4))``."""
    q0, w0 = _clamp()
    q1, w1 = _clamp()
    w1[:, 3] += [0.002, 0.003, 0.0]
    c, s = math.cos(0.1), math.sin(0.1)
    w1[:, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    q2, w2 = _clamp(height=-0.3)
    return np.stack([q0, q1, q2]), np.stack([w0, w1, w2])


@pytest.mark.slow
def test_mjx_trajectory_matches_mujoco_c():
    """The object's position over the first 30 steps (settling then gravity -z) agrees with
    float64 MuJoCo C to 0.5 mm, its orientation to 0.5 deg (MJX float32, its own convex
    collision; the reference's contacts differ slightly)."""
    params = hold.HoldParams(settle_steps=15, shake_steps=15)
    hm = hold.hold_model(hand.paper_hand(), _box(), params=params)
    q, w = _cases()
    qpos, ctrl = hold.initial_state(hm, q, w)
    traj = hold.trajectory(hm, qpos, ctrl, params, direction=5)
    for g in range(len(q)):
        pos, quat, _, _ = hold.reference(hm, qpos[g], ctrl[g], params, 5)
        np.testing.assert_allclose(traj[0][g], pos, atol=5e-4)
        ang = 2 * np.arccos(np.clip(np.abs(np.sum(traj[1][g] * quat, axis=-1)), 0, 1))
        assert np.degrees(ang).max() < 0.5


@pytest.mark.slow
def test_mjx_clamp_holds_far_does_not_and_batched_equals_one_at_a_time():
    params = hold.HoldParams()
    q, w = _cases()
    res = hold.check(hand.paper_hand(), _box(), q, w, params=params, chunk_size=3)
    assert res["holds"].tolist() == [True, True, False], res
    assert res["finite"].all()
    one = [
        hold.check(hand.paper_hand(), _box(), q[i : i + 1], w[i : i + 1], params=params)
        for i in range(3)
    ]
    for i in range(3):
        assert bool(one[i]["holds"][0]) == bool(res["holds"][i])
        np.testing.assert_allclose(one[i]["displacement"][0], res["displacement"][i], atol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("name", objects.NAMES)
def test_mjx_every_builtin_object_is_finite(name):
    obj = objects.load(name)
    params = hold.HoldParams(settle_steps=10, shake_steps=10)
    q = np.asarray(hand.paper_hand().init, np.float64)[None].repeat(2, 0)
    wrist = np.zeros((2, 3, 4))
    wrist[:, :, :3] = np.eye(3)
    wrist[:, :, 3] = np.asarray(obj.com) - [0, 0, obj.max_radius]
    wrist[1, :, 3] += [0.0, 0.0, 0.02]  # pressed into the object
    res = hold.check(hand.paper_hand(), obj, q, wrist, params=params)
    assert res["finite"].all(), res
    assert np.isfinite(res["displacement"]).all()


class _Result(NamedTuple):
    """The fields of :class:`atr_jax.grasp.evaluate.ObjectResult` that check_design reads."""

    kept_index: np.ndarray
    force_closure: np.ndarray
    energies: np.ndarray
    grasp_q: np.ndarray
    grasp_wrist: np.ndarray


def _design_case():
    """Kept: clamp (holds), far (fails); not kept, no force closure: clamp (holds) and one
    with no legal state (inf energy: not simulated)."""
    q, w = _cases()
    r = _Result(
        kept_index=np.array([0, 2, -1]),
        force_closure=np.array([True, False, True, False]),
        energies=np.array([1.0, 2.0, 3.0, np.inf]),
        grasp_q=np.stack([q[0], q[0], q[2], q[0]]),
        grasp_wrist=np.stack([w[0], w[0], w[2], w[0]]),
    )
    return r


def test_check_design_counts_kept_grasps_and_the_epsilon_table():
    cfg = config.RunConfig(top_k=3, hold=config.HoldSettings(backend="c"))
    summary, holds = hold.check_design(hand.paper_hand(), [_box()], [_design_case()], cfg)
    assert holds[0].tolist() == [True, False, False]
    assert summary["hold_fraction"] == 0.5 and summary["n_kept"] == 2
    assert summary["objects"]["box"]["holds"] == [True, False]
    assert summary["objects"]["box"]["n_checked"] == 3
    assert summary["epsilon_vs_hold"] == {
        "fc_holds": 1,
        "fc_fails": 1,
        "no_fc_holds": 1,
        "no_fc_fails": 0,
    }
    assert summary["backend"] == "c"


@pytest.mark.slow
def test_check_design_mjx_gives_the_c_verdicts():
    """The MJX backend (padded to 2 * top_k grasps) reaches MuJoCo C's verdicts."""
    r = _design_case()
    c = hold.check_design(
        hand.paper_hand(),
        [_box()],
        [r],
        config.RunConfig(top_k=3, hold=config.HoldSettings(backend="c")),
    )
    m = hold.check_design(
        hand.paper_hand(),
        [_box()],
        [r],
        config.RunConfig(top_k=3, hold=config.HoldSettings(backend="mjx")),
    )
    assert m[0]["backend"] == "mjx"
    assert m[0]["objects"] == c[0]["objects"]
    assert m[0]["epsilon_vs_hold"] == c[0]["epsilon_vs_hold"]


def test_c_backend_equals_the_reference_loop():
    """check(backend="c") (one mujoco.rollout, threaded) = :func:`hold.reference` per grasp
    and direction (the same float64 steps)."""
    params = hold.HoldParams(settle_steps=20, shake_steps=40)
    q, w = _cases()
    res = hold.check(hand.paper_hand(), _box(), q, w, params=params, backend="c")
    hm = hold.hold_model(hand.paper_hand(), _box(), params=params)
    qpos, ctrl = hold.initial_state(hm, q, w)
    for g in range(len(q)):
        for k in range(6):
            _, _, disp, rot = hold.reference(hm, qpos[g], ctrl[g], params, k)
            assert abs(res["displacement"][g, k] - disp) < 1e-9
            assert abs(res["rotation"][g, k] - rot) < 1e-7
    assert res["holds"].tolist() == [True, True, False]
