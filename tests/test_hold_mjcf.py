"""The hold test for an MJCF hand: the gripper's hold model (one position actuator
per DOF, the closing joints squeezed in their closing direction, cylinders and ellipsoids as
inscribed meshes with the mass unchanged), its shape checks, and verdicts of autograsped
grasps in MuJoCo C against MJX (slow)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from atr_jax.grasp import autograsp, hold
from atr_jax.model import hand, hand_model, mjcf_hand, objects, scene

ROOT = Path(__file__).resolve().parents[1]
GRIPPER = ROOT / "examples" / "gripper" / "gripper.xml"


@pytest.fixture(scope="module")
def gripper():
    spec = mjcf_hand.HandSpec(GRIPPER, close={"*_prox": 1.0, "*_dist": 0.5}, sag=0.004)
    return hand_model.from_spec(spec)


@pytest.fixture(scope="module")
def stapler():
    return objects.load("stapler")


def _locked(design, k: int, value: float):
    lo, hi = np.asarray(design.lower).copy(), np.asarray(design.upper).copy()
    lo[k] = hi[k] = value
    init = np.clip(np.asarray(design.init), lo, hi)
    return hand.design_from_arrays(
        lo, hi, init, design.bound_lower, design.bound_upper, design.names
    )


def test_gripper_hold_model_actuators_squeeze_and_weld(gripper, stapler):
    design = _locked(gripper.design, 3, 0.4)  # f1_dist locked
    params = hold.HoldParams()
    hm = hold.hold_model(design, stapler, hand=gripper)
    m = hm.model
    assert m.nu == 6 and m.nq == 6 + 7  # the hand's hinges (palm welded) + the object
    for k, name in enumerate(gripper.dof_names):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert m.actuator_trnid[k, 0] == j and m.actuator_gainprm[k, 0] == params.kp
        assert hm.hand_qadr[k] == m.jnt_qposadr[j]
    # closing joints squeezed towards their closing side, the locked one held
    want = np.where(gripper.close_velocity > 0, params.squeeze, 0.0)
    want[3] = 0.0
    np.testing.assert_array_equal(hm.target_offset, want)
    assert not any(
        m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE and m.jnt_bodyid[j] != hm.obj_body
        for j in range(m.njnt)
    )
    assert m.opt.gravity.tolist() == [0.0, 0.0, 0.0]


def test_cylinders_and_ellipsoids_collide_as_inscribed_meshes(gripper, stapler):
    hm = hold.hold_model(gripper.design, stapler, hand=gripper)
    m = hm.model
    plain = gripper.spec(free_wrist=False).compile()
    # the same bodies with the same masses and inertias
    for b in range(1, plain.nbody):
        name = plain.body(b).name
        bm = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        np.testing.assert_allclose(m.body_mass[bm], plain.body_mass[b], rtol=1e-12)
        np.testing.assert_allclose(m.body_inertia[bm], plain.body_inertia[b], rtol=1e-9, atol=1e-15)
    palm = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "palm")
    cyl = [
        g
        for g in range(m.ngeom)
        if m.geom_bodyid[g] == palm and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER
    ]
    assert cyl and all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in cyl)
    radius, half = m.geom_size[cyl[0], 0], m.geom_size[cyl[0], 1]
    centre, rot = m.geom_pos[cyl[0]], np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.geom_quat[cyl[0]])
    meshed = [
        g
        for g in range(m.ngeom)
        if m.geom_bodyid[g] == palm
        and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
        and m.geom_contype[g]
    ]
    inside = False
    for g in meshed:
        mid = m.geom_dataid[g]
        v = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        gr = np.zeros(9)
        mujoco.mju_quat2Mat(gr, m.geom_quat[g])
        body_pts = m.geom_pos[g] + v @ gr.reshape(3, 3).T
        local = (body_pts - centre) @ rot.reshape(3, 3)  # in the cylinder's frame
        if np.allclose(np.abs(local[:, 2]).max(), half, atol=1e-6):
            inside = True
            assert np.linalg.norm(local[:, :2], axis=1).max() <= radius * (
                1 + 1e-6
            )  # float32 mesh vertices
            assert np.linalg.norm(local[:, :2], axis=1).min() >= radius * 0.98
    assert inside, "no mesh stands in for the palm cylinder"


def test_shapes_are_checked_against_the_hands_dofs(gripper, stapler):
    d = gripper.design
    wrist = np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1)[None]
    with pytest.raises(ValueError, match=r"^q: expected shape \(N, 6\)"):
        hold.check(d, stapler, np.zeros((1, 24)), wrist, hand=gripper, backend="c")
    with pytest.raises(ValueError, match=r"^wrist: expected 1 poses, got 2"):
        hold.check(d, stapler, np.zeros((1, 6)), np.repeat(wrist, 2, 0), hand=gripper, backend="c")
    with pytest.raises(ValueError, match=r"^design"):
        hold.hold_model(hand.paper_hand(), stapler, hand=gripper)


def _grasps(gripper, stapler):
    """Two autograsped top grasps of the stapler and the same two lifted 10 cm off it."""
    sc, d = scene.compile_scene(None, stapler, gripper).scene, gripper.design
    rot = np.diag([1.0, -1.0, -1.0])  # approach (+z of the palm) pointing down
    run = jax.jit(autograsp.autograsp)
    qs, wrists = [], []
    for dx in (0.0, 0.03):
        pos = np.asarray(stapler.com) + np.array([dx, 0.0, 0.12])
        g = run(
            sc,
            jnp.asarray(pos, jnp.float32),
            jnp.asarray(rot, jnp.float32),
            jnp.asarray(d.lower),
            d.lower,
            d.upper,
        )
        assert bool(g.approached)
        qs.append(np.asarray(g.q, np.float64))
        wrists.append(
            np.concatenate([np.asarray(g.wrist_rot), np.asarray(g.wrist_pos)[:, None]], axis=1)
        )
    far = [w + np.concatenate([np.zeros((3, 3)), [[0.0], [0.0], [0.1]]], axis=1) for w in wrists]
    return np.stack(qs + qs), np.stack(wrists + far).astype(np.float64)


def test_a_grasp_that_does_not_touch_the_object_does_not_hold(gripper, stapler):
    q, wrist = _grasps(gripper, stapler)
    r = hold.check(gripper.design, stapler, q, wrist, hand=gripper, backend="c")
    assert r["finite"].all()
    assert not r["holds"][2:].any()  # 10 cm off the object: it falls
    assert (r["displacement"][2:].max(axis=1) > 0.02).all()
    assert (r["settle_displacement"][2:] == 0).all()  # nothing touched it while squeezing
    # a verdict is the thresholds applied to the motion
    params = hold.HoldParams()
    ok = (r["displacement"].max(axis=1) < params.max_displacement) & (
        np.degrees(r["rotation"].max(axis=1)) < params.max_rotation_deg
    )
    np.testing.assert_array_equal(r["holds"], ok & r["finite"])


@pytest.mark.slow
def test_mjx_gives_the_verdicts_of_mujoco_c(gripper, stapler):
    q, wrist = _grasps(gripper, stapler)
    c = hold.check(gripper.design, stapler, q, wrist, hand=gripper, backend="c")
    x = hold.check(gripper.design, stapler, q, wrist, hand=gripper, backend="mjx")
    np.testing.assert_array_equal(x["holds"], c["holds"])
    np.testing.assert_allclose(x["displacement"], c["displacement"], atol=5e-3)
