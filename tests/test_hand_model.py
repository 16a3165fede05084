"""The HandModel: the paper hand's instance reproduces the geometry the paper preset
was recorded with, and an MJCF hand's derived geometry is checked against MuJoCo (C, float64):
self-collision primitives inside their geoms, the closing lever bound, the standalone spec,
and autograsp closing the gripper onto an object without entering it."""

from __future__ import annotations

import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import PROBE, probe_model

from atr_jax.grasp import autograsp
from atr_jax.model import hand, hand_model, mjcf_hand, objects, scene
from atr_jax.planning import energy

ROOT = Path(__file__).resolve().parents[1]
GRIPPER = ROOT / "examples" / "gripper" / "gripper.xml"
CLOSE = {"*_prox": 1.0, "*_dist": 0.5}


@pytest.fixture(scope="module")
def gripper():
    spec = mjcf_hand.HandSpec(GRIPPER, close=CLOSE, keyframe="preshape", sag=0.004)
    return hand_model.from_spec(spec)


def test_paper_hand_model_is_the_recorded_paper_geometry():
    """The legacy scene: finger-finger capsule pairs, the float32 lever of the old kernel,
    palm quadrants, flexion joints closing at 1 and 0.5, one link per capsule."""
    h = hand_model.paper()
    lay = hand_model.paper_layout()
    assert h.dof_names == hand.DOF_NAMES and h.is_paper
    want_pairs = tuple(
        (i, j)
        for i, j in itertools.combinations(range(8), 2)
        if lay.link_finger[i] != lay.link_finger[j]
    )
    assert h.layout.capsule_pairs == want_pairs
    cb = jnp.asarray(lay.capsule_b, jnp.float32)
    r = jnp.asarray(lay.capsule_radius, jnp.float32)
    g = cb[0::2, 0] + cb[1::2, 0] + r[0::2]
    old_lever = np.asarray(g + (cb[1::2, 0] + r[1::2]) * jnp.float32(0.5))
    np.testing.assert_array_equal(np.asarray(h.layout.lever, np.float32), old_lever)
    assert tuple(np.nonzero(h.close_velocity)[0]) == hand.FLEXION
    np.testing.assert_array_equal(h.close_velocity[list(hand.DISTAL_FLEXION)], 0.5)
    assert h.layout.links == lay.capsule_body
    sc = scene.make_scene(
        scene.compile_scene(None, objects.load("aerosol_can")).model,
        objects.load("aerosol_can"),
        h,
    )
    assert sc.closing == hand.FLEXION and sc.n_links == 8 and sc.n_fingers == 4
    assert sc.capsule_link == tuple(range(8)) and sc.approach == (0.0, 0.0, 1.0)
    # the proximal link is moved by the proximal flexion only, the distal one by both
    assert sc.link_joints[0] == (True, False, False, False, False, False, False, False)
    assert sc.link_joints[1] == (True, True, False, False, False, False, False, False)


def test_gripper_layout_links_fingers_groups(gripper):
    lay = gripper.layout
    assert gripper.n_dof == 6 and gripper.name == "three_finger_gripper"
    assert [label for label, _ in gripper.groups] == ["f0_base", "f1_base", "f2_base"]
    assert lay.links[:3] == ("f0_base", "f0_proximal", "f0_distal")
    assert lay.link_finger == (0, 0, 0, 1, 1, 1, 2, 2, 2)
    assert lay.joint_finger == (0, 0, 1, 1, 2, 2)
    # the knuckle has no joint, the proximal link moves with f0_prox, the distal with both
    np.testing.assert_array_equal(lay.link_joints[:3, :2], [[0, 0], [1, 0], [1, 1]])
    assert not lay.link_joints[:3, 2:].any()
    assert lay.distal_spheres == () and lay.capsule_pairs
    bodies = {
        b for p in lay.capsule_pairs for b in (lay.capsule_body[p[0]], lay.capsule_body[p[1]])
    }
    assert "palm" in bodies  # the palm is tested against the fingers it may touch
    for i, j in lay.capsule_pairs:  # never a body against itself or its welded knuckle
        a, b = lay.capsule_body[i], lay.capsule_body[j]
        assert a != b and {a, b} != {"palm", "f0_base"}


def test_gripper_self_collision_primitives_lie_inside_their_geoms(gripper):
    """Every self-collision primitive (segment-swept sphere) is inside the union of its
    body's collision geoms (MuJoCo's signed distance <= 0 on its surface samples), so a
    primitive overlap is always a true geom overlap: no false self-collision."""
    model, probe = probe_model(GRIPPER)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    lay, rng = gripper.layout, np.random.default_rng(0)
    mh = gripper.source
    worst = -np.inf
    for k, body in enumerate(lay.capsule_body):
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        geoms = [g for g in mh.geom_ids if model.geom_bodyid[g] == b]
        xpos, xmat = data.xpos[b], data.xmat[b].reshape(3, 3)
        u = rng.normal(size=(24, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        t = rng.uniform(0, 1, (24, 1))
        local = (
            lay.capsule_a[k]
            + t * (lay.capsule_b[k] - lay.capsule_a[k])
            + 0.999 * lay.capsule_radius[k] * u
        )
        for x in local:
            data.mocap_pos[0] = xpos + xmat @ x
            mujoco.mj_kinematics(model, data)
            d = min(mujoco.mj_geomDistance(model, data, probe, int(g), 1.0, None) for g in geoms)
            worst = max(worst, d + PROBE)
    assert worst <= 2e-5, worst


def _random_q(model, adr, rng):
    q = np.zeros(model.nq)
    q[:7] = [0, 0, 0, 1, 0, 0, 0]
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
            q[model.jnt_qposadr[j]] = rng.uniform(*model.jnt_range[j])
    return q


def test_gripper_lever_bounds_the_speed_of_every_link_point(gripper):
    """Moving the closing joints by ``v dt`` moves no sphere centre or capsule end point of a
    finger farther than ``lever dt`` (MuJoCo forward kinematics, float64)."""
    model = gripper.spec().compile()
    data = mujoco.MjData(model)
    lay, rng, dt = gripper.layout, np.random.default_rng(1), 1e-4
    adr = [
        model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]
        for n in gripper.dof_names
    ]
    body_id = {
        n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in set(lay.sphere_body)
    }
    finger_of = dict(zip(lay.links, lay.link_finger, strict=True))

    def points(q):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out = []
        for name, pos in zip(lay.sphere_body, lay.sphere_pos, strict=True):
            b = body_id[name]
            out.append(data.xpos[b] + data.xmat[b].reshape(3, 3) @ pos)
        return np.asarray(out)

    fingers = np.asarray([finger_of.get(n, -1) for n in lay.sphere_body])
    ratio = 0.0
    for _ in range(20):
        q = _random_q(model, adr, rng)
        q2 = q.copy()
        q2[adr] += gripper.close_velocity * dt
        moved = np.linalg.norm(points(q2) - points(q), axis=1)
        for f in range(lay.n_fingers):
            sel = fingers == f
            ratio = max(ratio, moved[sel].max() / (lay.lever[f] * dt))
    assert 0.3 < ratio <= 1.0 + 1e-3, ratio  # a bound, and not a loose one


def test_gripper_spec_has_the_design_ranges_free_wrist_and_init(gripper):
    d = gripper.design
    lower = np.asarray(d.lower, np.float64).copy()
    upper = np.asarray(d.upper, np.float64).copy()
    lower[1] = upper[1] = 0.7  # lock f0_dist
    design = hand.design_from_arrays(
        lower, upper, np.clip(d.init, lower, upper), d.bound_lower, d.bound_upper, d.names
    )
    model = gripper.spec(design).compile()
    assert model.nq == 7 + 6 and model.nu == 0
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    for k, n in enumerate(d.names):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
        lo, hi = model.jnt_range[j]
        if k == 1:
            np.testing.assert_allclose(
                [lo, hi], [0.7 - hand.LOCK_EPS, 0.7 + hand.LOCK_EPS], atol=1e-12
            )
        else:
            np.testing.assert_allclose([lo, hi], [lower[k], upper[k]], atol=1e-7)
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "init")
    np.testing.assert_allclose(model.key_qpos[key][7:], np.asarray(design.init), atol=1e-7)
    welded = gripper.spec(free_wrist=False).compile()
    assert welded.nq == 6
    # every hand geom collides with the world's geoms, visual ones stay visual
    g = mujoco.mj_name2id(welded, mujoco.mjtObj.mjOBJ_GEOM, "palm_visual")
    assert welded.geom_contype[g] == 0 and welded.geom_conaffinity[g] == 0
    g = mujoco.mj_name2id(welded, mujoco.mjtObj.mjOBJ_GEOM, "f0_tip")
    assert welded.geom_contype[g] == hand.HAND_CONTYPE


def test_gripper_autograsp_closes_onto_the_object_without_entering_it(gripper):
    """A side grasp of the aerosol can: the approach stops at contact, the fingers close and
    stop, and MuJoCo's distances between the closed hand's geoms and the object's pieces are
    no deeper than the sphere sag plus the grid error."""
    obj = objects.load("aerosol_can")
    cs = scene.compile_scene(None, obj, gripper)
    sc, d = cs.scene, gripper.design
    # palm on the +x side of the can, its approach axis (+z) pointing at the can (-x)
    rot = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    com = np.asarray(obj.com)
    pos = com + np.array([0.12, 0.0, 0.0])
    q0 = np.asarray(d.lower, np.float32)  # fingers spread open: the can fits between them
    g = jax.jit(autograsp.autograsp)(
        sc,
        jnp.asarray(pos, jnp.float32),
        jnp.asarray(rot, jnp.float32),
        jnp.asarray(q0),
        d.lower,
        d.upper,
    )
    assert bool(g.approached)
    assert np.all(np.asarray(g.finger_done))
    q = np.asarray(g.q, np.float64)
    assert np.all(q >= np.asarray(d.lower) - 1e-5) and np.all(q <= np.asarray(d.upper) + 1e-5)
    assert np.any(q - q0 > 0.05)  # the fingers moved
    assert int(np.asarray(g.contact_valid).sum()) >= 1
    assert g.contact_valid.shape == (sc.n_links + autograsp.N_PALM_SLOTS,)
    model, data = cs.model, mujoco.MjData(cs.model)
    data.qpos[:3] = np.asarray(g.wrist_pos, np.float64)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.ravel())
    data.qpos[3:7] = quat
    for k, n in enumerate(d.names):
        data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]] = q[k]
    mujoco.mj_kinematics(model, data)
    pieces = [i for i in range(model.ngeom) if model.geom(i).name.startswith("object_piece")]
    hand_geoms = [int(x) for x in gripper.source.geom_ids]
    hand_geoms = [
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, gripper.source.model.geom(x).name)
        for x in hand_geoms
    ]
    deepest = min(
        mujoco.mj_geomDistance(model, data, a, b, 1.0, None) for a in hand_geoms for b in pieces
    )
    assert deepest >= -(gripper.layout.max_sag + 1e-3), deepest
    assert deepest <= 1e-3  # and it touches
    legal = energy.legality(
        sc, energy.hand_points(sc, g.wrist_pos, g.wrist_rot, g.q), g.q, d.lower, d.upper
    )
    assert bool(legal.self_collision) and bool(legal.limits)


def test_an_mjcf_in_degrees_gets_the_designs_ranges(tmp_path):
    """``spec()`` writes hinge ranges in the file's own angle unit (MJCF's default is
    degrees), so the compiled model has the design's ranges in radians."""
    text = GRIPPER.read_text().replace('angle="radian"', 'angle="degree"')
    for rad in ("-0.3 1.4", "0 1.5"):
        deg = " ".join(repr(float(np.degrees(float(x)))) for x in rad.split())
        text = text.replace(f'range="{rad}"', f'range="{deg}"')
    text = text.replace('euler="0 0 2.0943951"', 'euler="0 0 120"')
    text = text.replace('euler="0 0 -2.0943951"', 'euler="0 0 -120"')
    path = tmp_path / "gripper_deg.xml"
    path.write_text(text.replace('file="', f'file="{GRIPPER.parent}/'))
    h = hand_model.from_spec(mjcf_hand.HandSpec(path, close=CLOSE, sag=0.004))
    np.testing.assert_allclose(np.asarray(h.design.upper), [1.4, 1.5] * 3, atol=1e-6)
    model = h.spec().compile()
    for k, n in enumerate(h.dof_names):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
        np.testing.assert_allclose(
            model.jnt_range[j], [h.design.lower[k], h.design.upper[k]], atol=1e-6
        )
