"""The exported grasps and simulation files, on small inputs (no planning): the reduced hand's
kinematics against the full hand in MuJoCo, its actuators and compliant option, the
quaternion and preshape conventions of ``grasps_iterNN.npz`` against MuJoCo and the planner,
the coupling include, and :func:`atr_jax.load_grasps`' refusals. (The files of whole runs:
tests/test_atr_run.py for the paper hand, tests/test_user_hand_run.py for a user's hand.)"""

import json
import types
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import atr_jax
from atr_jax.atr import checkpoint, loop
from atr_jax.atr.config import RunConfig
from atr_jax.model import hand, hand_model, mjcf_hand, objects
from atr_jax.model.hand import paper_hand
from atr_jax.planning import anneal
from atr_jax.reports import grasps, sim

ROOT = Path(__file__).resolve().parents[1]
GRIPPER = ROOT / "examples" / "gripper" / "gripper.xml"
GRIPPER_SPEC = mjcf_hand.HandSpec(
    GRIPPER.absolute(), close={"*_prox": 1.0, "*_dist": 0.5}, sag=0.004
)


def _locked(h, values: dict):
    """``h``'s original design with the DOFs of ``values`` locked there."""
    d = h.design
    lo, hi = np.array(d.lower, np.float64), np.array(d.upper, np.float64)
    for name, v in values.items():
        k = h.dof_names.index(name)
        lo[k] = hi[k] = v
    init = np.clip(np.asarray(d.init, np.float64), lo, hi)
    return hand.design_from_arrays(
        lo, hi, init, np.asarray(d.bound_lower), np.asarray(d.bound_upper), names=h.dof_names
    )


def _poses(model, names, values):
    d = mujoco.MjData(model)
    for n, v in zip(names, values, strict=True):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
        if j >= 0:
            d.qpos[model.jnt_qposadr[j]] = v
    mujoco.mj_forward(model, d)
    return d.xpos.copy(), d.xmat.copy()


@pytest.mark.parametrize("which", ["paper", pytest.param("gripper", marks=pytest.mark.slow)])
def test_reduced_hand_removes_locked_joints_with_the_same_kinematics(which):
    h = hand_model.paper() if which == "paper" else hand_model.from_spec(GRIPPER_SPEC)
    lock = (
        {"left/proximal_flexion": 0.7, "right/distal_twist": -0.1}
        if which == "paper"
        else {"f0_prox": 0.6, "f2_dist": 0.4}
    )
    design = _locked(h, lock)
    locked = np.asarray(design.upper) - np.asarray(design.lower) < 2 * hand.LOCK_EPS
    m = sim.reduced_spec(h, design).compile()
    full = h.spec(design, free_wrist=False).compile()
    assert m.nq == full.nq - int(locked.sum()) and m.neq == 0
    assert m.nu == int((~locked).sum()) and m.nmocap == 1 and m.nkey == 0
    for k, name in enumerate(h.dof_names):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert (j < 0) == bool(locked[k]), name
        if j >= 0:
            a = m.actuator(f"act/{name}")
            assert a.trnid[0] == j and m.actuator_gainprm[a.id, 0] == sim.KP
            np.testing.assert_allclose(a.ctrlrange, [design.lower[k], design.upper[k]], atol=1e-6)
    rng = np.random.default_rng(0)
    q = rng.uniform(np.asarray(design.lower), np.asarray(design.upper))
    q[locked] = 0.5 * (np.asarray(design.lower) + np.asarray(design.upper))[locked]
    pos_r, mat_r = _poses(m, h.dof_names, q)
    pos_f, mat_f = _poses(full, h.dof_names, q)
    np.testing.assert_allclose(pos_r, pos_f, atol=1e-9)
    np.testing.assert_allclose(mat_r, mat_f, atol=1e-9)


@pytest.mark.slow  # 13 s: a new MJCF hand's self-collision matrix
def test_a_locked_joint_that_is_not_first_on_its_body_is_fixed_by_an_equality(tmp_path):
    text = GRIPPER.read_text()
    # a second (twist) joint after f0_prox on its body
    text = text.replace(
        '<joint name="f0_prox"',
        '<joint name="f0_twist" axis="0 0 1" range="-0.3 0.3"/>\n        <joint name="f0_prox"',
        1,
    )
    (tmp_path / "g.xml").write_text(text)
    spec = mjcf_hand.HandSpec(tmp_path / "g.xml", close={"*_prox": 1.0, "*_dist": 0.5}, sag=0.004)
    h = hand_model.from_spec(spec)
    assert "f0_twist" in h.dof_names, "the gripper's f0_prox line changed: edit this test"
    m = sim.reduced_spec(h, _locked(h, {"f0_prox": 0.5})).compile()
    assert m.neq == 1 and m.eq_type[0] == mujoco.mjtEq.mjEQ_JOINT
    assert m.eq_data[0, 0] == pytest.approx(0.5)
    assert m.joint("f0_prox").id >= 0 and m.nu == len(h.dof_names) - 1


def test_compliant_option_makes_small_range_dofs_passive_stiff_joints():
    h = hand_model.paper()
    design = _locked(h, {"left/distal_twist": 0.05})
    passive = sim.passive_mask(design, True)
    assert passive[h.dof_names.index("left/distal_twist")]
    assert not sim.passive_mask(design, False).any()
    m = sim.reduced_spec(h, design, compliant=True).compile()
    rigid = np.asarray(h.design.upper) - np.asarray(h.design.lower) < 2 * hand.LOCK_EPS
    assert m.nu == int((~passive).sum()) and m.nq == h.n_dof - int((passive & rigid).sum())
    j = m.joint("left/distal_twist")
    assert m.jnt_stiffness[j.id] == sim.STIFFNESS and m.qpos_spring[j.qposadr[0]] == pytest.approx(
        0.05
    )
    assert j.range[1] - j.range[0] > np.deg2rad(sim.FLEXURE_MAX_DEG) / 2  # no longer locked


def test_quaternions_are_mujocos_w_x_y_z():
    rng = np.random.default_rng(1)
    axes = rng.normal(size=(128, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [rng.uniform(-3.1, 3.1, 120), [np.pi, -np.pi, 0.0, 3.14159, 1e-9, 2, 3, 3.1]]
    )
    rots = grasps.axis_angle_matrix(axes, angles)
    quats = grasps.matrix_to_quat(rots)
    for r, q in zip(rots, quats, strict=True):
        ref = np.zeros(4)
        mujoco.mju_mat2Quat(ref, r.ravel())
        ref = -ref if ref[0] < 0 else ref
        np.testing.assert_allclose(q, ref, atol=1e-12)
        back = np.zeros(9)
        mujoco.mju_quat2Mat(back, q)
        np.testing.assert_allclose(back.reshape(3, 3), r, atol=1e-12)
    np.testing.assert_allclose(grasps.quat_to_matrix(quats), rots, atol=1e-12)


def test_preshape_pose_is_the_planners():
    rng = np.random.default_rng(2)
    x = np.concatenate(
        [rng.normal(size=(16, 3)) * 0.1, rng.uniform(0, 3, (16, 3)), rng.normal(size=(16, 24))], 1
    )
    com = np.array([0.01, -0.02, 0.1])
    pos, rot = grasps.preshape_pose(x, com)
    for i in range(len(x)):
        p, r = anneal.wrist_pose(jnp.asarray(x[i], jnp.float32))
        np.testing.assert_allclose(pos[i], np.asarray(p) + com, atol=1e-6)
        np.testing.assert_allclose(rot[i], np.asarray(r), atol=1e-5)


def test_coupling_include_fits_the_kept_grasps():
    rng = np.random.default_rng(3)
    lead = rng.uniform(0, 1, 20)
    sols = np.stack([lead, 0.2 + 0.5 * lead, rng.uniform(0, 1, 20)], 1)
    s = types.SimpleNamespace(dof_index=(0, 1), loadings=(0.9, 0.8))
    text = sim.coupling_xml([s], sols, ["a", "b", "c"])
    assert 'joint1="b" joint2="a"' in text
    c0, c1 = (float(v) for v in text.split('polycoef="')[1].split()[:2])
    assert c0 == pytest.approx(0.2) and c1 == pytest.approx(0.5)
    assert sim.coupling_xml([], sols, ["a", "b", "c"]) is None
    # a DOF in two suggestions is coupled once (MuJoCo refuses a repeated equality name)
    t = types.SimpleNamespace(dof_index=(1, 2), loadings=(0.3, 0.9))
    text = sim.coupling_xml([s, t], sols, ["a", "b", "c"])
    assert text.count('joint1="b"') == 1 and 'joint1="c"' not in text


def test_scene_holds_the_free_object_and_a_keyframe_per_kept_grasp():
    h = hand_model.paper()
    obj = objects.load("two_liter_bottle")
    spec = sim.scene_spec(h, h.design, obj, None)
    m = spec.compile()
    assert m.nkey == 0 and m.body("object").mass == pytest.approx(obj.mass)
    assert m.jnt_type[m.joint("object").id] == mujoco.mjtJoint.mjJNT_FREE
    assert sim.scene_file(3, "my mug") == "scene_iter03_my_mug.xml"


# ------------------------------------------------------------------------------ load_grasps
def test_load_grasps_refuses_what_it_cannot_trust(tmp_path):
    with pytest.raises(ValueError, match="no run folder"):
        atr_jax.load_grasps(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="has no checkpoint.json"):
        atr_jax.load_grasps(tmp_path)
    (tmp_path / "checkpoint.json").write_text(json.dumps({"state": {"rows": [{}]}}))
    with pytest.raises(ValueError, match="checkpoint.json' cannot be read"):
        atr_jax.load_grasps(tmp_path)  # the checkpoint is verified (it says which grasps exist)
    checkpoint.save(tmp_path / "checkpoint.json", RunConfig(), loop.new_state(paper_hand()))
    with pytest.raises(ValueError, match="iteration 0 is not in .* holds no iteration"):
        atr_jax.load_grasps(tmp_path, 0)
    with pytest.raises(ValueError, match="iteration must be an int"):
        atr_jax.load_grasps(tmp_path, "0")
