"""Forward kinematics of the hand, read from the compiled :class:`mujoco.MjModel`'s arrays.

``mjx.kinematics`` computes every body, geom and site of the scene; the planner only needs the
hand's link frames and its virtual-contact sites, for one (wrist pose, 24 joint angles) at a
time, millions of times. This module builds a small pytree of the model's kinematic tables
(``body_pos``, ``body_quat``, ``jnt_axis``, ``jnt_pos``, ``site_pos``, ``site_quat``) and chains
3x3 rotation matrices (MEASURED.md: quaternion chains made XLA:CPU recompute the chain, 40x
slower). MuJoCo stays the source of truth: ``tests/test_kinematics.py`` compares every body and
site with ``mujoco.mj_kinematics`` in float64.

Kernels take ONE configuration; callers ``vmap``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from atr_jax.model import hand

HIGHEST = jax.lax.Precision.HIGHEST  # full float32 on GPUs too (XLA may default to TF32)


def matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a @ b`` in full float32: the one matmul of the kernels (kinematics, distance field,
    energy, epsilon). On GPUs XLA's default matmul precision may use TF32 (a 10-bit mantissa),
    which breaks epsilon's exact facet solves and ratio tests and blurs millimetre contacts."""
    return jnp.matmul(a, b, precision=HIGHEST)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> (3, 3) rotation matrix (numpy, float64)."""
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, np.float64))
    return m.reshape(3, 3)


def axis_angle_matrix(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rodrigues: rotation by ``angle`` about unit ``axis`` (3,) -> (3, 3)."""
    k = jnp.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]],
        dtype=angle.dtype,
    )
    eye = jnp.eye(3, dtype=angle.dtype)
    return eye + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * matmul(k, k)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class HandKinematics:
    """Kinematic tables of a hand model (bodies in MuJoCo's topological order, root = palm).

    Array fields (traced; float32): ``body_pos (B, 3)``, ``body_rot (B, 3, 3)`` (the body's
    fixed offset from its parent), ``joint_axis (B, 3)`` and ``joint_pos (B, 3)`` (the hinge of
    each body; zeros for the root), ``site_pos (S, 3)`` and ``site_normal (S, 3)`` (site origin
    and z axis in its body frame). Static fields: ``parent`` (B,), ``joint_dof`` (B,) index
    into the joint angles or -1, ``site_body`` (S,), names; ``joint_slide`` (B,) marks slide
    joints and ``joint_ref`` (B,) holds MuJoCo's ``qpos0`` of each body's joint (the joint
    moves by ``q - qpos0``); both are empty for a hand of hinges with zero reference (the
    paper hand), which skips them.

    A body with several joints (a 2-DOF knuckle) is a chain of entries, one joint each, as
    MuJoCo applies a body's joints one after the other: the first entry carries the body's
    offset and first joint and is named ``"body[joint]"``, each further one an identity offset
    and the next joint, and the last one the body's own name. ``body_mjid`` (B,) is the MuJoCo
    body id of each entry (a chain's entries share their body's).
    """

    body_pos: jax.Array
    body_rot: jax.Array
    joint_axis: jax.Array
    joint_pos: jax.Array
    site_pos: jax.Array
    site_normal: jax.Array
    parent: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    joint_dof: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    site_body: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    body_names: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))
    site_names: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))
    body_id_offset: int = dataclasses.field(default=0, metadata=dict(static=True))
    joint_slide: tuple[bool, ...] = dataclasses.field(default=(), metadata=dict(static=True))
    joint_ref: tuple[float, ...] = dataclasses.field(default=(), metadata=dict(static=True))
    body_mjid: tuple[int, ...] = dataclasses.field(default=(), metadata=dict(static=True))

    @property
    def n_bodies(self) -> int:
        return len(self.parent)

    def body_index(self, name: str) -> int:
        return self.body_names.index(name)


def from_model(
    model: mujoco.MjModel,
    root: str = "palm",
    dtype=jnp.float32,
    *,
    joints: tuple[str, ...] | None = None,
    sites: tuple[str, ...] | None = None,
) -> HandKinematics:
    """Read the tables of the subtree at body ``root`` of a compiled model (hand or scene).

    The root's pose is an input of :func:`forward` (the wrist pose), so the root's own joints
    (a free joint, or the hinges of an arm above it) are skipped; every other body of the
    subtree carries hinge or slide joints only (none, one, or a chain of them; see
    :class:`HandKinematics`), each of which must be named in ``joints``.

    Args:
      model: the compiled model.
      root: the palm body.
      dtype: float dtype of the tables.
      joints: the DOF order by joint name (default :data:`atr_jax.model.hand.DOF_NAMES`); joint
        ``joints[i]`` is moved by ``q[i]``.
      sites: the sites to read, in this order (default: every site of the subtree).
    """
    root_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root)
    if root_id < 0:
        raise ValueError(f"from_model: no body named {root!r}")
    order = hand.DOF_NAMES if joints is None else tuple(joints)
    dof_of = {name: i for i, name in enumerate(order)}
    ids = [root_id]
    for b in range(root_id + 1, model.nbody):
        if model.body_parentid[b] in ids:
            ids.append(b)
    local = {}  # MuJoCo body id -> its (last) entry
    parent, joint_dof, slide, ref, names, mjid = [], [], [], [], [], []
    body_pos, body_rot, joint_axis, joint_pos = [], [], [], []
    moving = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    for b in ids:
        jnts = range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b])
        hinges = [j for j in jnts if int(model.jnt_type[j]) in moving]
        if b != root_id and hinges and len(hinges) != model.body_jntnum[b]:
            raise ValueError(f"from_model: body {model.body(b).name!r} mixes joint types")
        chain = [None] if b == root_id or not hinges else hinges
        up = -1 if b == root_id else local[int(model.body_parentid[b])]
        for k, j in enumerate(chain):
            last = k == len(chain) - 1
            parent.append(up)
            up = len(parent) - 1
            first = k == 0 and b != root_id
            body_pos.append(model.body_pos[b] if first else np.zeros(3))
            body_rot.append(quat_to_mat(model.body_quat[b]) if first else np.eye(3))
            names.append(
                model.body(b).name if last else f"{model.body(b).name}[{model.joint(j).name}]"
            )
            mjid.append(b)
            if j is None:
                joint_dof.append(-1)
                joint_axis.append(np.zeros(3))
                joint_pos.append(np.zeros(3))
                slide.append(False)
                ref.append(0.0)
                continue
            name = model.joint(j).name
            if name not in dof_of:
                raise ValueError(f"from_model: joint {name!r} is not in the DOF list")
            joint_dof.append(dof_of[name])
            joint_axis.append(model.jnt_axis[j])
            joint_pos.append(model.jnt_pos[j])
            slide.append(bool(model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE))
            ref.append(float(model.qpos0[model.jnt_qposadr[j]]))
        local[b] = up
    if sites is None:
        site_ids = [s for s in range(model.nsite) if model.site_bodyid[s] in local]
    else:
        site_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in sites]
        for n, s in zip(sites, site_ids, strict=True):
            if s < 0 or model.site_bodyid[s] not in local:
                raise ValueError(f"from_model: no site {n!r} in the subtree of {root!r}")
    site_rot = [quat_to_mat(model.site_quat[s]) for s in site_ids]
    arr = lambda x: jnp.asarray(np.asarray(x, np.float64).reshape(-1, 3), dtype)  # noqa: E731
    plain = not any(slide) and not any(ref)  # the paper hand's fast path
    return HandKinematics(
        body_pos=arr(body_pos),
        body_rot=jnp.asarray(np.asarray(body_rot, np.float64), dtype),
        joint_axis=arr(joint_axis),
        joint_pos=arr(joint_pos),
        site_pos=arr([model.site_pos[s] for s in site_ids]),
        site_normal=arr([r[:, 2] for r in site_rot]),
        parent=tuple(parent),
        joint_dof=tuple(joint_dof),
        site_body=tuple(local[int(model.site_bodyid[s])] for s in site_ids),
        body_names=tuple(names),
        site_names=tuple(model.site(s).name for s in site_ids),
        body_id_offset=root_id,
        joint_slide=() if plain else tuple(slide),
        joint_ref=() if plain else tuple(ref),
        body_mjid=tuple(mjid),
    )


def forward(
    kin: HandKinematics, wrist_pos: jax.Array, wrist_rot: jax.Array, q: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Body frames for one configuration.

    Args:
      kin: tables from :func:`from_model`.
      wrist_pos: ``(3,)`` palm origin in the object frame (metres).
      wrist_rot: ``(3, 3)`` palm orientation (columns = palm axes in the object frame).
      q: ``(n,)`` joint angles (radians; metres for slide joints), DOF order.

    Returns:
      ``xpos (B, 3)`` and ``xmat (B, 3, 3)``, MuJoCo's ``xpos``/``xmat`` for the subtree.
    """
    xpos, xmat = [wrist_pos], [wrist_rot]
    for b in range(1, kin.n_bodies):
        p = kin.parent[b]
        pos = xpos[p] + matmul(xmat[p], kin.body_pos[b])
        mat = matmul(xmat[p], kin.body_rot[b])
        dof = kin.joint_dof[b]
        if dof >= 0 and kin.joint_ref:  # general joints (hands read from MJCF)
            angle = q[dof] - kin.joint_ref[b] if kin.joint_ref[b] else q[dof]
            if kin.joint_slide[b]:
                pos = pos + matmul(mat, kin.joint_axis[b]) * angle
            else:
                anchor = pos + matmul(mat, kin.joint_pos[b])
                mat = matmul(mat, axis_angle_matrix(kin.joint_axis[b], angle))
                pos = anchor - matmul(mat, kin.joint_pos[b])
        elif dof >= 0:
            anchor = pos + matmul(mat, kin.joint_pos[b])
            mat = matmul(mat, axis_angle_matrix(kin.joint_axis[b], q[dof]))
            pos = anchor - matmul(mat, kin.joint_pos[b])
        xpos.append(pos)
        xmat.append(mat)
    return jnp.stack(xpos), jnp.stack(xmat)


def body_points(xpos: jax.Array, xmat: jax.Array, body: tuple[int, ...], local: jax.Array):
    """World positions of points fixed in bodies: ``local (P, 3)`` in ``body`` (P,) frames."""
    idx = np.asarray(body)
    return xpos[idx] + jnp.einsum("pij,pj->pi", xmat[idx], local, precision=HIGHEST)


def body_vectors(xmat: jax.Array, body: tuple[int, ...], local: jax.Array):
    """World directions of vectors fixed in bodies: ``local (P, 3)``."""
    return jnp.einsum("pij,pj->pi", xmat[np.asarray(body)], local, precision=HIGHEST)


def sites(kin: HandKinematics, xpos: jax.Array, xmat: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Virtual-contact sites: positions ``(S, 3)`` and unit pad normals ``(S, 3)``."""
    return (
        body_points(xpos, xmat, kin.site_body, kin.site_pos),
        body_vectors(xmat, kin.site_body, kin.site_normal),
    )
