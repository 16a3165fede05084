"""Forward kinematics vs MuJoCo C (float64)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from atr_jax.model import hand, kinematics


def _random_configs(rng, design, n):
    lo, hi = np.asarray(design.lower, np.float64), np.asarray(design.upper, np.float64)
    q = rng.uniform(lo, hi, size=(n, 24))
    pos = rng.uniform(-0.3, 0.3, size=(n, 3))
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return pos, quat, q


def test_fk_matches_mujoco_float64():
    design = hand.paper_hand()
    model = hand.hand_model(design)
    data = mujoco.MjData(model)
    with jax.enable_x64(True):
        kin = kinematics.from_model(model, dtype=jnp.float64)
        fk = jax.jit(jax.vmap(kinematics.forward, in_axes=(None, 0, 0, 0)))
        site_fn = jax.jit(jax.vmap(kinematics.sites, in_axes=(None, 0, 0)))
        rng = np.random.default_rng(0)
        pos, quat, q = _random_configs(rng, design, 64)
        rot = np.stack([kinematics.quat_to_mat(x) for x in quat])
        xpos, xmat = fk(kin, jnp.asarray(pos), jnp.asarray(rot), jnp.asarray(q))
        spos, snorm = site_fn(kin, xpos, xmat)
        xpos, xmat, spos, snorm = map(np.asarray, (xpos, xmat, spos, snorm))
    err_pos = err_mat = err_site = 0.0
    for i in range(len(q)):
        data.qpos[:] = np.concatenate([pos[i], quat[i], q[i]])
        mujoco.mj_kinematics(model, data)
        ids = np.arange(kin.n_bodies) + kin.body_id_offset
        err_pos = max(err_pos, np.abs(data.xpos[ids] - xpos[i]).max())
        err_mat = max(err_mat, np.abs(data.xmat[ids].reshape(-1, 3, 3) - xmat[i]).max())
        err_site = max(err_site, np.abs(data.site_xpos - spos[i]).max())
        zaxes = data.site_xmat.reshape(-1, 3, 3)[:, :, 2]
        err_site = max(err_site, np.abs(zaxes - snorm[i]).max())
    print(
        f"FK max error vs mj_kinematics: pos {err_pos:.2e} m, mat {err_mat:.2e}, site {err_site:.2e}"
    )
    assert err_pos < 1e-12 and err_mat < 1e-12 and err_site < 1e-12


def test_fk_float32_close_to_float64():
    design = hand.paper_hand()
    model = hand.hand_model(design)
    kin = kinematics.from_model(model)
    rng = np.random.default_rng(1)
    pos, quat, q = _random_configs(rng, design, 16)
    rot = np.stack([kinematics.quat_to_mat(x) for x in quat])
    fk = jax.vmap(kinematics.forward, in_axes=(None, 0, 0, 0))
    xpos, _ = fk(
        kin,
        jnp.asarray(pos, jnp.float32),
        jnp.asarray(rot, jnp.float32),
        jnp.asarray(q, jnp.float32),
    )
    data = mujoco.MjData(model)
    data.qpos[:] = np.concatenate([pos[0], quat[0], q[0]])
    mujoco.mj_kinematics(model, data)
    assert xpos.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(xpos[0]), data.xpos[1:], atol=2e-6)


def test_site_normals_unit_and_pads():
    kin = kinematics.from_model(hand.hand_model())
    n = np.asarray(kin.site_normal)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    assert len(kin.site_names) >= 27
    # every pad (palm + 8 links) carries >= 3 sites
    pads = {}
    for name in kin.site_names:
        pads.setdefault(name.rsplit("/", 1)[0], []).append(name)
    assert len(pads) == 9 and all(len(v) >= 3 for v in pads.values())
