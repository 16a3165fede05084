"""Simulation-ready reduced hands and hand-object scenes of a run's designs (MJCF files).

For each design (ATR iteration ``NN``) of a run, :func:`write_iteration` writes into the run
folder:

* ``sim_hand_iterNN.xml``: the *reduced* hand. Its locked DOFs (range ``< 2 LOCK_EPS``) are
  gone: a locked hinge or slide that is the first remaining joint of its body is removed and
  its value baked into the body's pose (the kinematics are those of the joint at its value);
  any other locked joint stays, fixed at its value by a joint ``equality`` constraint. Every
  remaining DOF has a position actuator ``act/<joint>`` (gain ``kp``, ``ctrlrange`` = the
  design's range) and joint damping. With ``compliant=True`` (Sec. VI-A: DOFs with at most
  30 deg of motion are candidates for passive compliant flexures), every DOF of at most
  :data:`FLEXURE_MAX_DEG` degrees - locked ones included, kept as joints - is a passive
  stiff joint instead: no actuator, stiffness ``stiffness`` about the design's initial value
  (a locked DOF: ``+-FLEXURE_MAX_DEG / 2`` about its value, inside the hand's original
  range; a DOF that the original hand does not move stays rigid). The
  palm is a ``mocap`` body (placed by ``mocap_pos`` / ``mocap_quat``, MuJoCo's ``w x y z``);
  the hand's geoms collide with the world, not with each other (as in the planner's scene).
* ``scene_iterNN_<object>.xml``: that hand with the object (a free body with its mass, at
  the origin: the world frame is the object frame of ``grasps_iterNN.npz``) and its
  obstacles, gravity on, and one keyframe ``rank<R>`` per kept grasp of the object (``qpos``:
  the closed joint values, ``mpos``/``mquat``: the palm pose, ``ctrl``: the actuated joints'
  values). The object's geoms detect contacts ``CONTACT_MARGIN`` before touching (``margin``
  = ``gap``: reported in ``data.contact``, no force until they touch).
* ``coupling_iterNN.xml`` (where the design analysis suggests couplings): an include file
  (``<include file="coupling_iterNN.xml"/>`` inside a scene's ``<mujoco>``) with one joint
  ``equality`` per coupled DOF, ``q_follower = c0 + c1 q_leader`` fitted (least squares) to
  the design's kept grasps; the leader is the member with the largest PC loading.

Asset paths are relative and portable: a user hand's mesh, height-field and texture files
are copied into the run folder's ``assets/`` and referenced from there (no absolute
``meshdir``), so a copied or moved run folder still loads. Every file loads with
``mujoco.MjModel.from_xml_path`` and ``python -m mujoco.viewer --mjcf=FILE``.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import mujoco
import numpy as np

from atr_jax.model import hand as hand_lib
from atr_jax.model import hand_model, scene
from atr_jax.model.hand_model import ASSETS  # the run folder's copies of a hand's asset files
from atr_jax.reports import grasps
from atr_jax.util.fileio import atomic_write

CONTACT_MARGIN = 1e-3  # m: the object's geoms report contacts this close (margin = gap)
FLEXURE_MAX_DEG = 30.0  # Sec. VI-A: DOFs with at most this much motion could be flexures
KP = 2.0  # N m / rad: position-actuator gain (the physics check's, atr_jax.grasp.hold)
DAMPING = 0.1  # N m s / rad: joint damping
STIFFNESS = 2.0  # N m / rad: passive joints' stiffness (compliant=True)
# contact bits: the hand touches the object and obstacles, the object touches obstacles
_OBJECT_CONTYPE, _OBJECT_CONAFFINITY = 2, 1
_OBSTACLE_CONTYPE, _OBSTACLE_CONAFFINITY = 0, 3


def _file_name(name: str) -> str:
    """An object key as a file-name part (``scene_iterNN_<object>.xml``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def scene_file(index: int, obj_name: str) -> str:
    """``scene_iterNN_<object>.xml``."""
    return f"scene_iter{int(index):02d}_{_file_name(obj_name)}.xml"


# ----------------------------------------------------------------------------- reduced hand
def _quat_mul(a, b) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, np.float64), np.asarray(b, np.float64))
    return out


def _rotate(q, v) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, np.float64), np.asarray(q, np.float64))
    return out


def _bake(spec: mujoco.MjSpec, model: mujoco.MjModel, joint, value: float) -> None:
    """Remove ``joint`` (the first joint of its body) with its motion at ``value`` baked
    into the body's pose: ``body pose <- body pose * (the joint's transform at value)``."""
    body = joint.parent
    j = model.joint(joint.name).id
    delta = value - float(model.qpos0[model.jnt_qposadr[j]])  # from its reference
    axis, anchor = np.asarray(model.jnt_axis[j]), np.asarray(model.jnt_pos[j])
    quat = np.asarray(body.quat, np.float64)
    if body.alt.type != mujoco.mjtOrientation.mjORIENTATION_QUAT:
        quat = np.asarray(
            spec.resolve_orientation(spec.compiler.degree, spec.compiler.eulerseq, body.alt)
        )
    quat = quat / np.linalg.norm(quat)
    pos = np.asarray(body.pos, np.float64)
    if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
        q_a = np.zeros(4)
        mujoco.mju_axisAngle2Quat(q_a, axis, delta)
        p_a = anchor - _rotate(q_a, anchor)
    else:  # slide
        q_a, p_a = np.array([1.0, 0.0, 0.0, 0.0]), axis * delta
    body.pos = (pos + _rotate(quat, p_a)).tolist()
    body.quat = _quat_mul(quat, q_a).tolist()
    body.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
    spec.delete(joint)


def _bakeable(spec: mujoco.MjSpec, name: str) -> bool:
    joint = spec.joint(name)
    body = joint.parent
    first = body.joints[0] if len(body.joints) else None
    return (
        first is not None
        and first.name == name
        and joint.frame is None
        and joint.type in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
    )


def passive_mask(design, compliant: bool) -> np.ndarray:
    """``(n,)`` bool: the DOFs that are passive stiff joints (``compliant``: a motion range of
    at most :data:`FLEXURE_MAX_DEG` degrees; else none)."""
    rng = np.asarray(design.upper, np.float64) - np.asarray(design.lower, np.float64)
    tol = 1e-6
    return np.asarray(rng <= math.radians(FLEXURE_MAX_DEG) + tol) & bool(compliant)


def reduced_spec(hand, design, *, compliant: bool = False, out_dir=None) -> mujoco.MjSpec:
    """The reduced hand of ``design`` (see the module docstring) as an :class:`mujoco.MjSpec`
    with no keyframe; ``out_dir``: where its asset files go (``None``: left where they are,
    absolute)."""
    design = design.validate()
    lo, hi = np.asarray(design.lower, np.float64), np.asarray(design.upper, np.float64)
    init = np.asarray(design.init, np.float64)
    locked = hi - lo < 2 * hand_lib.LOCK_EPS
    b_lo = np.asarray(hand.design.lower, np.float64)
    b_hi = np.asarray(hand.design.upper, np.float64)
    # a DOF the hand itself never moves (e.g. the paper hand's middle abduction) stays rigid
    passive = passive_mask(design, compliant) & (b_hi - b_lo >= 2 * hand_lib.LOCK_EPS)
    spec = hand.spec(design, free_wrist=False, name=f"{hand.name}_reduced")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = spec.compile()
    for key in list(spec.keys):
        spec.delete(key)
    spec.body(hand.palm).mocap = True
    for k, name in enumerate(hand.dof_names):
        value = 0.5 * (lo[k] + hi[k]) if locked[k] else init[k]
        joint = spec.joint(name)
        slide = joint.type == mujoco.mjtJoint.mjJNT_SLIDE
        scale = 1.0 if slide or not spec.compiler.degree else 180.0 / math.pi
        if passive[k]:
            if locked[k]:  # a flexure about the locked value, inside the hand's bounds
                half = math.radians(FLEXURE_MAX_DEG) / 2
                a = max(value - half, min(b_lo[k], value))
                b = min(value + half, max(b_hi[k], value))
                joint.range = [a * scale, b * scale]
            joint.stiffness = [STIFFNESS, 0.0, 0.0]
            joint.springref = value * scale
            joint.damping = [DAMPING, 0.0, 0.0]
        elif locked[k] and _bakeable(spec, name):
            _bake(spec, model, joint, value)
        elif locked[k]:  # fixed at its value by a joint equality
            eq = spec.add_equality(name=f"lock/{name}")
            eq.type = mujoco.mjtEq.mjEQ_JOINT
            eq.objtype = mujoco.mjtObj.mjOBJ_JOINT
            eq.name1 = name
            eq.data[:5] = [value, 0.0, 0.0, 0.0, 0.0]
        else:
            joint.damping = [DAMPING, 0.0, 0.0]
            act = spec.add_actuator(name=f"act/{name}", target=name)
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.set_to_position(kp=KP)
            act.ctrlrange = [lo[k], hi[k]]  # radians (metres): actuator values are not converted
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    if out_dir is not None:
        hand_model.portable_assets(spec, Path(out_dir))
    return spec


# ----------------------------------------------------------------------------- scenes
def add_free_object(spec: mujoco.MjSpec, obj) -> None:
    """The object as a free body ``object`` at the origin (its mass, centre of mass and
    inertia as in the physics check, contacts reported ``CONTACT_MARGIN`` early) and its
    obstacles as static geoms."""
    from atr_jax.grasp import hold

    body = spec.worldbody.add_body(name="object")
    body.add_freejoint(name="object")
    body.explicitinertial = True
    body.mass = float(obj.mass)
    body.ipos = np.asarray(obj.com, np.float64).tolist()
    body.fullinertia = hold.object_inertia(obj)
    scene.add_pieces(
        spec,
        body,
        obj,
        mass=0.0,
        contype=_OBJECT_CONTYPE,
        conaffinity=_OBJECT_CONAFFINITY,
        margin=CONTACT_MARGIN,
        gap=CONTACT_MARGIN,
    )
    scene.add_obstacles(spec, obj, contype=_OBSTACLE_CONTYPE, conaffinity=_OBSTACLE_CONAFFINITY)


def grasp_keyframe(model: mujoco.MjModel, g: grasps.Grasps, k: int) -> dict:
    """``qpos``, ``ctrl``, ``mpos``, ``mquat`` of grasp ``k`` of ``g`` in a scene ``model``
    (:func:`scene_spec`): the closed joint values (clipped to the model's ranges), the object
    at rest at the origin, the palm pose."""
    qpos = np.array(model.qpos0, np.float64)
    for name, value in zip(g.joint_names, g.q[k], strict=True):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j >= 0:  # a removed (locked) joint has no coordinate
            lo, hi = model.jnt_range[j] if model.jnt_limited[j] else (-np.inf, np.inf)
            qpos[model.jnt_qposadr[j]] = float(np.clip(value, lo, hi))
    ctrl = np.zeros(model.nu)
    for a in range(model.nu):
        j = int(model.actuator_trnid[a, 0])
        lo, hi = model.actuator_ctrlrange[a]
        ctrl[a] = float(np.clip(qpos[model.jnt_qposadr[j]], lo, hi))
    return {"qpos": qpos, "ctrl": ctrl, "mpos": g.wrist_pos[k], "mquat": g.wrist_quat[k]}


def scene_spec(hand, design, obj, g: grasps.Grasps | None, **kw) -> mujoco.MjSpec:
    """The reduced hand of ``design`` (:func:`reduced_spec`; ``kw``: its options) with
    ``obj`` (:func:`add_free_object`) and one keyframe ``rank<R>`` per kept grasp of ``obj``
    in ``g`` (none when ``g`` is ``None``)."""
    spec = reduced_spec(hand, design, **kw)
    spec.modelname = f"{hand.name}_{_file_name(obj.name)}"
    add_free_object(spec, obj)
    if g is None or obj.name not in g.object_names:
        return spec
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = spec.compile()
    o = g.object_names.index(obj.name)
    kept = np.flatnonzero(g.kept & (g.object_index == o))
    for k in kept[np.argsort(g.rank[kept])]:
        key = grasp_keyframe(model, g, int(k))
        spec.add_key(
            name=f"rank{int(g.rank[k])}",
            qpos=key["qpos"].tolist(),
            ctrl=key["ctrl"].tolist(),
            mpos=np.asarray(key["mpos"], np.float64).tolist(),
            mquat=np.asarray(key["mquat"], np.float64).tolist(),
        )
    return spec


def _xml(spec: mujoco.MjSpec) -> str:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        spec.compile()  # refuse a model that does not compile before writing it
        return spec.to_xml()


def coupling_xml(suggestions, solutions, names) -> str | None:
    """The coupling include file (see the module docstring) of
    :func:`atr_jax.reports.analysis.coupling_suggestions`' suggestions, fitted to ``solutions (m, n)``
    (the design's kept grasps, DOF order ``names``); ``None`` without suggestions."""
    sols = np.asarray(solutions, np.float64)
    lines, coupled = [], set()
    for s in suggestions:
        lead = s.dof_index[int(np.argmax(np.abs(s.loadings)))]
        for member in s.dof_index:
            if member == lead or member in coupled:  # a DOF of two suggestions: the first's
                continue
            coupled.add(member)
            c1, c0 = np.polyfit(sols[:, lead], sols[:, member], 1)
            lines.append(
                f'    <joint name="couple/{names[member]}" joint1="{names[member]}" '
                f'joint2="{names[lead]}" polycoef="{float(c0)!r} {float(c1)!r} 0 0 0"/>'
            )
    if not lines:
        return None
    body = "\n".join(lines)
    return f"<mujoco>\n  <equality>\n{body}\n  </equality>\n</mujoco>\n"


def write_iteration(out_dir, index: int, design, hand, objs, g, **kw) -> dict[str, Path]:
    """Write ``sim_hand_iterNN.xml`` and one ``scene_iterNN_<object>.xml`` per object of
    ``objs`` (keyframes from ``g``, the design's :class:`~atr_jax.reports.grasps.Grasps`, or none
    when ``None``) into ``out_dir``; ``kw``: :func:`reduced_spec`'s ``compliant``. Returns
    ``{file name: path}``."""
    out_dir = Path(out_dir)
    written = {}
    name = f"sim_hand_iter{int(index):02d}.xml"
    spec = reduced_spec(hand, design, out_dir=out_dir, **kw)
    written[name] = atomic_write(out_dir / name, _xml(spec))
    for obj in objs:
        name = scene_file(index, obj.name)
        spec = scene_spec(hand, design, obj, g, out_dir=out_dir, **kw)
        written[name] = atomic_write(out_dir / name, _xml(spec))
    return written


def write_coupling(out_dir, index: int, suggestions, solutions, names) -> Path | None:
    """Write ``coupling_iterNN.xml`` (:func:`coupling_xml`) into ``out_dir`` where there are
    suggestions; returns its path or ``None``."""
    text = coupling_xml(suggestions, solutions, names)
    if text is None:
        return None
    return atomic_write(Path(out_dir) / f"coupling_iter{int(index):02d}.xml", text)


__all__ = [
    "ASSETS",
    "CONTACT_MARGIN",
    "DAMPING",
    "FLEXURE_MAX_DEG",
    "KP",
    "STIFFNESS",
    "add_free_object",
    "coupling_xml",
    "grasp_keyframe",
    "passive_mask",
    "reduced_spec",
    "scene_file",
    "scene_spec",
    "write_coupling",
    "write_iteration",
]
