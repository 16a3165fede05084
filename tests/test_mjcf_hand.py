"""A hand read from MJCF: design, checks, kinematics and legality spheres, against
MuJoCo's own ``mj_kinematics`` and ``mj_geomDistance``."""

from __future__ import annotations

import importlib.util
import re
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import PROBE, paper_hand_xml, probe_model

from atr_jax.model import hand, kinematics, mjcf_hand
from atr_jax.reports import mjcf

ROOT = Path(__file__).resolve().parents[1]
GRIPPER = ROOT / "examples" / "gripper" / "gripper.xml"
CLOSE = {"*_prox": 1.0, "*_dist": 0.5}


def _shadow_make():
    path = ROOT / "examples" / "shadow_hand" / "make.py"
    spec = importlib.util.spec_from_file_location("shadow_make", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def gripper():
    return mjcf_hand.from_mjcf(GRIPPER, close=CLOSE, keyframe="preshape")


@pytest.fixture(scope="module")
def shadow_xml(tmp_path_factory):
    return _shadow_make().write(tmp_path_factory.mktemp("shadow") / "shadow_with_contacts.xml")


def test_gripper_design_names_ranges_init_from_the_mjcf(gripper):
    m = mujoco.MjModel.from_xml_path(str(GRIPPER))
    names = tuple(m.joint(j).name for j in range(1, m.njnt))
    assert gripper.design.names == names == gripper.joint_names
    f32 = np.float32  # designs are float32, as the paper hand's
    np.testing.assert_array_equal(np.asarray(gripper.design.lower), m.jnt_range[1:, 0].astype(f32))
    np.testing.assert_array_equal(np.asarray(gripper.design.upper), m.jnt_range[1:, 1].astype(f32))
    key = m.key_qpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "preshape")]
    np.testing.assert_allclose(np.asarray(gripper.design.init), key[7:], atol=1e-7)
    np.testing.assert_array_equal(gripper.qpos_adr, np.arange(7, 13))
    assert gripper.palm == "palm" and gripper.body_names[0] == "palm"
    assert gripper.site_names[0] == "contact_palm" and len(gripper.site_names) == 7
    np.testing.assert_allclose(gripper.site_normal[0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(gripper.site_normal[1], [-1, 0, 0], atol=1e-12)  # f0's pad
    np.testing.assert_array_equal(gripper.close_velocity, [1.0, 0.5] * 3)
    np.testing.assert_array_equal(gripper.approach, [0, 0, 1])
    # qpos0 when no keyframe is named
    design = mjcf_hand.check(GRIPPER, close=CLOSE)
    np.testing.assert_array_equal(np.asarray(design.init), np.zeros(6))


def test_gripper_geometry_skips_visual_geoms_and_pairs_skip_neighbours(gripper):
    m = gripper.model
    names = {m.geom(int(g)).name for g in gripper.geom_ids}
    assert "palm_visual" not in names and {"palm", "plate", "bump", "f0_tip"} <= names
    assert gripper.max_sag <= mjcf_hand.DEFAULT_SAG + 1e-9
    pairs = {tuple(gripper.body_names[i] for i in p) for p in gripper.self_pairs}
    assert ("f0_proximal", "f1_proximal") in pairs
    assert ("f0_proximal", "f0_distal") not in pairs  # parent and child
    assert ("palm", "f0_proximal") not in pairs  # f0_base is welded to the palm
    assert ("palm", "f0_distal") in pairs
    assert ("palm", "f0_base") not in pairs  # one rigid body


def test_paper_hand_read_back_through_mjcf_is_paper_hand(tmp_path):
    path = tmp_path / "paper.xml"
    mjcf.write_hand(hand.paper_hand(), path)
    close = {"*/proximal_flexion": 1.0, "*/distal_flexion": 0.5}
    design = mjcf_hand.check(path, contacts="*/c*", close=close, keyframe="init")
    ref = hand.paper_hand()
    assert design.names == hand.DOF_NAMES
    for f in ("lower", "upper", "init", "bound_lower", "bound_upper"):
        np.testing.assert_array_equal(np.asarray(getattr(design, f)), np.asarray(getattr(ref, f)))


def _broken(tmp_path, old, new, count=1):
    text = GRIPPER.read_text()
    assert old in text
    path = tmp_path / "my_hand.xml"
    path.write_text(text.replace(old, new, count))
    return path


BAD = [
    (dict(contacts="pad*"), None, "hand.contacts: no site matches 'pad*' in gripper.xml"),
    (dict(close={"*_knuckle": 1.0}), None, "hand.close: no joint matches '*_knuckle'"),
    (dict(close={}), None, "hand.close: no closing joints given"),
    (dict(close={"*_prox": 0.0}), None, "hand.close: every matched joint has velocity 0"),
    (dict(palm="plam"), None, "hand.palm: 'plam' is not a body (bodies: palm, f0_base, "),
    (dict(keyframe="open"), None, "hand.keyframe: no keyframe 'open' in gripper.xml"),
    (dict(approach=(0, 0, 0)), None, "hand.approach: [0.0, 0.0, 0.0] is not a direction"),
    (dict(approach=(0, 1)), None, "hand.approach: expected 3 numbers"),
    (dict(sag=0.0), None, "hand.sag: must be a length in"),
    (
        {},
        (
            '<joint name="f1_dist" type="hinge" axis="0 -1 0" range="0 1.5"/>',
            '<joint name="f1_dist" type="hinge" axis="0 -1 0"/>',
        ),
        "hand.mjcf: joint 'f1_dist' has no range",
    ),
    (
        {},
        (
            '<joint name="f2_prox" type="hinge" axis="0 -1 0" range="-0.3 1.4"/>',
            '<joint name="f2_prox" type="ball" range="0 1"/>',
        ),
        "hand.mjcf: joint 'f2_prox' is a ball joint",
    ),
    (
        {},
        (
            "</worldbody>",
            '</worldbody><equality><joint name="c" joint1="f0_prox" joint2="f0_dist"/></equality>',
        ),
        "hand.mjcf: equality constraint 'c' (mjEQ_JOINT) couples the hand's joints",
    ),
    (
        {},
        (
            "</worldbody>",
            '</worldbody><tendon><fixed name="t" range="-1 1"><joint joint="f0_prox" coef="1"/>'
            '<joint joint="f0_dist" coef="-1"/></fixed></tendon>',
        ),
        "hand.mjcf: tendon 't' couples 'f0_prox', 'f0_dist'",
    ),
    ({}, ("<mujoco model", "<mujoco modl"), "hand.mjcf: cannot load"),
    (dict(collision_samples=0), None, "hand.collision_samples: expected an integer >= 1"),
    (dict(collision_seed=-1), None, "hand.collision_seed: expected an integer >= 0"),
    (dict(drop_pairs=[["palm"]]), None, "hand.drop_pairs: expected [[body glob, body glob]"),
    (dict(drop_pairs=[["palm", "f9*"]]), None, "hand.drop_pairs: ['palm', 'f9*'] matches no"),
    (
        dict(drop_pairs=[["f0_*", "f1_*"]], keep_pairs=[["f0_distal", "f1_distal"]]),
        None,
        "hand.keep_pairs: ['f0_distal', 'f1_distal'] is in hand.drop_pairs too",
    ),
]


@pytest.mark.parametrize(
    "fields, edit, message", BAD, ids=[m.split(":")[0] + str(i) for i, (_, _, m) in enumerate(BAD)]
)
def test_bad_hand_fields_name_the_field_and_value(tmp_path, fields, edit, message):
    path = _broken(tmp_path, *edit) if edit else GRIPPER
    if "keyframe" in fields or "contacts" in fields:
        message = message.replace("gripper.xml", path.name)
    kw = {"close": CLOSE, **fields}
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        mjcf_hand.check(path, **kw)


def test_missing_file_and_unlimited_tendon(tmp_path):
    with pytest.raises(ValueError, match=r"^hand\.mjcf: no file '.*nope\.xml'"):
        mjcf_hand.check(tmp_path / "nope.xml", close=CLOSE)
    free = (
        "</worldbody>",
        '</worldbody><tendon><fixed name="t"><joint joint="f0_prox" coef="1"/></fixed></tendon>',
    )
    assert len(mjcf_hand.check(_broken(tmp_path, *free), close=CLOSE).names) == 6


def test_hand_table_of_a_config_file(tmp_path):
    text = """
[hand]
mjcf = "gripper.xml"
palm = "palm"
contacts = "contact_f*"
approach = [0, 0, 2]
close = { "*_prox" = 1.0, "*_dist" = 0.5 }
"""
    spec = mjcf_hand.spec_from_table(tomllib.loads(text)["hand"], GRIPPER.parent)
    assert spec.mjcf == GRIPPER and spec.close == (("*_prox", 1.0), ("*_dist", 0.5))
    design = mjcf_hand.check(spec)
    assert len(design.names) == 6
    for table, message in [
        ({"mjcf": "g.xml", "plam": "x"}, "hand.plam: unknown key"),
        ({"palm": "palm"}, "hand.mjcf: missing"),
        ({"mjcf": "g.xml", "approach": "up"}, "hand.approach: wrong type str"),
        ({"mjcf": "g.xml", "close": {"*": "fast"}}, "hand.close: '*' = 'fast' is not a number"),
    ]:
        with pytest.raises(ValueError, match="^" + re.escape(message)):
            mjcf_hand.spec_from_table(table, tmp_path)


def test_slide_joints_and_joint_refs_follow_mujoco(tmp_path):
    """qpos0 != 0 (a hinge's ``ref``) and a slide joint: the tables move each joint by
    ``q - qpos0`` along or about its axis, as MuJoCo does."""
    path = _broken(
        tmp_path,
        '<joint name="f2_dist" type="hinge" axis="0 -1 0" range="0 1.5"/>',
        '<joint name="f2_dist" type="slide" axis="0.3 0 1" range="-0.01 0.02" ref="0.005"/>',
    )
    text = path.read_text().replace(
        '<joint name="f0_prox" type="hinge" axis="0 -1 0" range="-0.3 1.4"/>',
        '<joint name="f0_prox" type="hinge" axis="0 -1 0" range="-0.3 1.4" ref="0.4"/>',
    )
    path.write_text(text.replace("0.1 0.2  0.1 0.2  0.1 0.2", "0.1 0.2  0.1 0.2  0.1 0.01"))
    design = mjcf_hand.check(path, close=CLOSE)
    np.testing.assert_allclose(np.asarray(design.init)[[0, 5]], [0.4, 0.005], atol=1e-7)
    model = mujoco.MjModel.from_xml_path(str(path))
    sites = tuple(model.site(s).name for s in range(model.nsite))
    _check_fk(model, "palm", design.names, sites)


def _fk_errors(model, palm, joints, sites, dtype, n=16, seed=0):
    """Max |xpos|, |xmat|, |site pos|, |site z| errors of kinematics.forward vs mj_kinematics
    over random postures of every joint of the model (the palm's pose read from MuJoCo)."""
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(model)
    kin = kinematics.from_model(model, palm, dtype, joints=joints, sites=sites)
    fk = kinematics.forward  # eager: compiling costs more than a few postures
    adr = [
        model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in joints
    ]
    # a body with several joints is a chain of entries: its last one is the body's frame
    real = [i for i, n in enumerate(kin.body_names) if n == model.body(kin.body_mjid[i]).name]
    ids = np.asarray(kin.body_mjid)[real]
    sids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in sites]
    err = np.zeros(4)
    for _ in range(n):
        q = np.zeros(model.nq)
        for j in range(model.njnt):
            a = model.jnt_qposadr[j]
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                quat = rng.normal(size=4)
                q[a : a + 7] = np.concatenate(
                    [rng.uniform(-0.2, 0.2, 3), quat / np.linalg.norm(quat)]
                )
            else:
                lo, hi = model.jnt_range[j] if model.jnt_limited[j] else (-1.0, 1.0)
                q[a] = rng.uniform(lo, hi)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        b = kin.body_id_offset
        xpos, xmat = fk(
            kin,
            jnp.asarray(data.xpos[b], dtype),
            jnp.asarray(data.xmat[b].reshape(3, 3), dtype),
            jnp.asarray(q[adr], dtype),
        )
        spos, snorm = kinematics.sites(kin, xpos, xmat)
        err = np.maximum(
            err,
            [
                np.abs(np.asarray(xpos)[real] - data.xpos[ids]).max(),
                np.abs(np.asarray(xmat)[real] - data.xmat[ids].reshape(-1, 3, 3)).max(),
                np.abs(np.asarray(spos) - data.site_xpos[sids]).max(),
                np.abs(np.asarray(snorm) - data.site_xmat[sids].reshape(-1, 3, 3)[:, :, 2]).max(),
            ],
        )
    return err


def _check_fk(model, palm, joints, sites):
    with jax.enable_x64(True):
        err64 = _fk_errors(model, palm, joints, sites, jnp.float64)
    err32 = _fk_errors(model, palm, joints, sites, jnp.float32, n=4)
    print(f"FK max error vs mj_kinematics: float64 {err64.max():.1e}, float32 {err32.max():.1e}")
    assert err64.max() < 1e-9 and err32.max() < 1e-5


def test_gripper_fk_matches_mujoco(gripper):
    _check_fk(gripper.model, gripper.palm, gripper.joint_names, gripper.site_names)


def test_shadow_hand_fk_matches_mujoco(shadow_xml):
    _check_fk(*_shadow_tables(shadow_xml))


def _shadow_tables(path):
    spec = mjcf_hand.HandSpec(path, palm="rh_palm", close=_shadow_make().CLOSE)
    design = mjcf_hand.check(spec)
    model = mujoco.MjModel.from_xml_path(str(path))
    sites = tuple(
        model.site(s).name for s in range(model.nsite) if model.site(s).name.startswith("contact")
    )
    return model, "rh_palm", design.names, sites


def test_shadow_hand_reads(shadow_xml):
    """The issue's failure (``tuple.index(x): x not in tuple``) is gone: 22 DOFs below the
    palm (the wrist joints are skipped), ranges from the MJCF, 18 contact sites."""
    model, _, names, sites = _shadow_tables(shadow_xml)
    assert len(names) == 22 and names[0] == "rh_FFJ4" and "rh_WRJ1" not in names
    assert len(sites) == 18
    with pytest.raises(ValueError, match="from_model: joint 'rh_FFJ4' is not in the DOF list"):
        kinematics.from_model(model, "rh_palm")  # the paper hand's DOF names
    # the whole arm from the forearm: the two wrist joints are DOFs too
    design = mjcf_hand.check(shadow_xml, close=_shadow_make().CLOSE)
    assert len(design.names) == 24 and design.names[:2] == ("rh_WRJ2", "rh_WRJ1")


def _random_posture(model, data, rng):
    for j in range(model.njnt):
        a = model.jnt_qposadr[j]
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            data.qpos[a : a + 7] = [0, 0, 0, 1, 0, 0, 0]
        else:
            data.qpos[a] = rng.uniform(*model.jnt_range[j])
    mujoco.mj_kinematics(model, data)


def _world_spheres(h, data):
    s = h.spheres
    b = h.body_ids[s.body]
    return data.xpos[b] + np.einsum("pij,pj->pi", data.xmat[b].reshape(-1, 3, 3), s.pos)


def check_spheres_against_mujoco(h, path, n_postures, n_points, seed=0):
    """Distances of probe points to the sphere union and sphere-sphere distances of the
    self-collision pairs lie within ``[d_true - tol, d_true + sag]`` of MuJoCo's distances to
    (between) the true collision geoms. Returns the largest excess over d_true seen."""
    model, probe = probe_model(path)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    tol = 2e-5
    worst_point = worst_pair = 0.0
    n_points_checked = n_pairs_checked = 0
    geoms_of = {
        b: [g for g in h.geom_ids if model.geom_bodyid[g] == h.body_ids[b]]
        for b in range(len(h.body_ids))
    }
    sag_of = {
        b: max([h.geom_sag[list(h.geom_ids).index(g)] for g in gs], default=0.0)
        for b, gs in geoms_of.items()
    }
    for _ in range(n_postures):
        _random_posture(model, data, rng)
        centres = _world_spheres(h, data)
        rad = h.spheres.radius
        k = rng.integers(len(rad), size=n_points)
        u = rng.normal(size=(n_points, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        points = centres[k] + u * (rad[k] + rng.uniform(0.0005, 0.015, n_points))[:, None]
        for x in points:
            data.mocap_pos[0] = x
            mujoco.mj_kinematics(model, data)
            d_true = (
                min(
                    mujoco.mj_geomDistance(model, data, probe, int(g), 1.0, None)
                    for g in h.geom_ids
                )
                + PROBE
            )
            d_union = float(np.min(np.linalg.norm(centres - x, axis=1) - rad))
            if d_true > 1e-4:
                assert d_union >= d_true - tol, (x, d_true, d_union)
                assert d_union <= d_true + h.max_sag + tol, (x, d_true, d_union)
                worst_point = max(worst_point, d_union - d_true)
                n_points_checked += 1
        for a, b in h.self_pairs:
            d_true = min(
                mujoco.mj_geomDistance(model, data, int(ga), int(gb), 1.0, None)
                for ga in geoms_of[a]
                for gb in geoms_of[b]
            )
            ia, ib = np.nonzero(h.spheres.body == a)[0], np.nonzero(h.spheres.body == b)[0]
            gap = np.linalg.norm(centres[ia][:, None] - centres[ib][None], axis=-1)
            d_sph = float(np.min(gap - rad[ia][:, None] - rad[ib][None]))
            if d_true > 1e-4:
                assert d_sph >= d_true - tol, (a, b, d_true, d_sph)
                assert d_sph <= d_true + sag_of[a] + sag_of[b] + tol, (a, b, d_true, d_sph)
                worst_pair = max(worst_pair, d_sph - d_true)
                n_pairs_checked += 1
    print(
        f"max_sag {h.max_sag * 1e3:.3f} mm, {len(h.spheres.radius)} spheres; worst excess over "
        f"d_true: {worst_point * 1e3:.3f} mm ({n_points_checked} points), "
        f"{worst_pair * 1e3:.3f} mm ({n_pairs_checked} pairs)"
    )
    assert n_points_checked > n_postures * n_points // 4 and n_pairs_checked > 0


def test_gripper_spheres_against_mj_geom_distance(gripper):
    check_spheres_against_mujoco(gripper, GRIPPER, n_postures=20, n_points=100)


@pytest.mark.slow
def test_shadow_hand_spheres_against_mj_geom_distance(shadow_xml):
    h = mjcf_hand.from_mjcf(shadow_xml, palm="rh_palm", close=_shadow_make().CLOSE)
    assert h.max_sag <= mjcf_hand.DEFAULT_SAG + 1e-9
    check_spheres_against_mujoco(h, shadow_xml, n_postures=6, n_points=100)


@pytest.mark.slow
def test_paper_hand_spheres_against_mj_geom_distance(tmp_path):
    path = paper_hand_xml(tmp_path / "paper.xml")
    close = {"*/proximal_flexion": 1.0, "*/distal_flexion": 0.5}
    h = mjcf_hand.from_mjcf(path, contacts="*/c*", close=close, keyframe="init")
    check_spheres_against_mujoco(h, path, n_postures=4, n_points=60)
