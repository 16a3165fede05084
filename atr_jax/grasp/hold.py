"""Physics check of grasps in MJX: does the closed hand hold the object under gravity?

For each grasp (a closed posture ``q (n,)`` of the hand's ``n`` DOFs and the palm's pose in
the object frame, as :mod:`atr_jax.grasp.autograsp` returns them) :func:`check` simulates, in MJX:

* the **hand** (a :class:`~atr_jax.model.hand_model.HandModel`: the paper's 24-DOF hand by default,
  or a user's MJCF hand) of the design being evaluated, built by the same MjSpec path as the
  hand MJCF the ATR loop writes (:meth:`HandModel.spec <atr_jax.model.hand_model.HandModel.spec>`),
  with the palm welded to the world (the world frame *is* the palm frame) and the design's
  ranges as joint limits; a locked DOF keeps its ``+-LOCK_EPS`` range, as in
  ``hand_iterNN.xml``, so it is fixed at its value (the joint structure, hence the compiled
  program, is then the same for every design: only the ranges, traced model leaves, change).
  Every DOF of ``hand.dof_names`` has a position actuator (gain ``kp``; a user MJCF's own
  actuators are gone) holding the grasp posture; the free closing DOFs' targets (those with
  ``hand.close_velocity != 0``: the paper hand's flexion DOFs) are ``squeeze`` radians further
  closed, in the sign of their closing velocity, as GraspIt's autograsp would keep pushing. A
  slide joint's actuator is the hinge's seen at a lever arm ``slide_arm``: gain
  ``kp / slide_arm**2``, damping ``damping / slide_arm**2``, squeeze ``squeeze * slide_arm``
  metres;
* the **object** as a free body with its mass, centre of mass, inertia (uniform density over
  its envelope, scaled to its mass) and friction, its convex pieces as collision geometry
  (obstacles off).

Protocol (times in simulated seconds, ``HoldParams``): ``settle_steps`` without gravity, so
the fingers press in; then, from that settled state, gravity (``9.81 m/s^2`` as a force
``mass * g`` at the object's centre of mass) along each of the six palm-frame directions
``+x, -x, +y, -y, +z, -z`` for ``shake_steps`` each. The six directions are six independent
simulations (a batch axis, not six sequential phases: on a GPU they run in parallel, a failure
is attributed to one direction, and a direction is not judged on an object already loosened
by the previous ones). Each repeats the identical settling phase, so that one ``lax.scan``
with ONE ``mjx.step`` serves both phases: sharing the settled state would trace and compile
MJX's step twice, and compiling it costs more than the 50 of 150 steps per direction that
sharing would save. The grasp **holds** when, in all six, the object's largest displacement from its settled pose stays under
``max_displacement`` (2 cm) and its largest rotation under ``max_rotation_deg`` (30 deg), and
the state stays finite.

One grasp is one example: :func:`simulate` is ``vmap`` over grasps (x 6 directions) of a
``lax.scan`` over steps, jitted once per object structure (the MJX model is a traced argument,
so every design of a run reuses the program); :func:`check` runs it in fixed-size chunks (the
last padded), as the planner does.

Backends (:func:`check`'s ``backend``, ``RunConfig.hold.backend``): ``"mjx"`` (the batched
device path) and ``"c"``, the same model and protocol on float64 MuJoCo C (:func:`reference`),
the source of truth that the MJX path is tested against (tests/test_hold.py). ``"auto"``
picks C on every device: a design's hold check is a few hundred grasps, which C's threaded
rollout simulates on the host's cores with nothing to compile, while MJX must first trace and
compile its step for every object, and on a CPU it also steps slower per core than C
(benchmarks/RESULTS.md has both backends' timings). ``"mjx"`` runs the batched device path.

Solver settings (:class:`HoldParams`): Newton, 4 iterations, 4 line-search iterations,
pyramidal friction cones, ``condim`` 3, 2 ms steps, no gravity on the hand (the palm is
welded; the actuators hold the fingers). They are the protocol's, whatever the hand: every
other MuJoCo option is its default (a user MJCF's ``<option>`` block is not used), and the
hand's collision geoms get the object's friction and MuJoCo's default contact parameters
(``solref``, ``solimp``, no ``margin``/``gap``, priority 0), as the paper hand has them.

**MJCF hands in MJX.** MJX has no cylinder-mesh or ellipsoid-mesh collision (the object's
pieces are meshes), so a collision cylinder or ellipsoid of the hand is replaced, in the hold
model of both backends (one model: C stays the reference of MJX), by a convex mesh inscribed
in it (:data:`CYLINDER_SEGMENTS` facets around a cylinder: its sides at most
``1 - cos(pi / 20)`` = 1.2 % of the radius inside, its caps exact; an ellipsoid by
:data:`ELLIPSOID_SEGMENTS` meridians and :data:`ELLIPSOID_RINGS` latitude bands: at most
``1 - cos(pi / 12)**2`` = 6.7 % of its semi-axes inside); the original geom stays for its mass
and inertia, without collisions. Any other hand geom that MJX cannot collide with a mesh (an SDF
geom, say) makes the MJX backend raise a ``ValueError`` naming it (use ``hold.backend = "c"``);
MuJoCo C takes every geom. Hand meshes are collided as their convex hulls in both backends,
at a cost in MJX that grows with their vertex count.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from atr_jax.model import hand_model, scene
from atr_jax.util import parallel

DIRECTIONS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float64
)
DIRECTION_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
GRAVITY = 9.81
BACKENDS = ("mjx", "c")
CYLINDER_SEGMENTS = 20  # facets around a meshed cylinder (MJX: faces of <= 20 vertices)
ELLIPSOID_SEGMENTS = 12  # facets around a meshed ellipsoid ...
ELLIPSOID_RINGS = 6  # ... and its latitude bands: 12 x 5 + 2 = 62 vertices (<= 64, as objects)
_MJX_MESH_PARTNERS = frozenset(  # hand geom types MJX collides with a mesh (collision_driver)
    int(t)
    for t in (
        mujoco.mjtGeom.mjGEOM_PLANE,
        mujoco.mjtGeom.mjGEOM_HFIELD,
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_BOX,
        mujoco.mjtGeom.mjGEOM_MESH,
    )
)
_MESHED = (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_ELLIPSOID)


@dataclasses.dataclass(frozen=True)
class HoldParams:
    """Settings of the physics check (validated by :meth:`validate`).

    Attributes:
      timestep: simulation step (s). 2 ms: contact time constant 0.02 s = 10 steps.
      settle_steps: steps without gravity while the actuators squeeze (0.1 s at 2 ms).
      shake_steps: steps under gravity per direction (0.2 s: a free object falls 20 cm, past
        the 2 cm threshold after 64 ms; an object sliding slower than ~10 cm/s passes).
      max_displacement: largest object displacement from the settled pose that still holds (m).
      max_rotation_deg: largest object rotation from the settled pose that still holds (deg).
      squeeze: extra closing of the flexion DOFs' actuator targets (rad).
      kp: position-actuator gain (N m / rad); joint damping ``damping`` (N m s / rad).
      slide_arm: a slide joint's actuator is a hinge's at this lever arm (m): gain
        ``kp / slide_arm**2`` (N / m), damping ``damping / slide_arm**2``, squeeze
        ``squeeze * slide_arm`` (m). 5 cm: a paper-hand finger's proximal link.
      iterations, ls_iterations: constraint solver (Newton) and line-search iterations.
      condim: contact dimensionality (3: sliding friction; 4 adds torsional friction).
    """

    timestep: float = 0.002
    settle_steps: int = 50
    shake_steps: int = 100
    max_displacement: float = 0.02
    max_rotation_deg: float = 30.0
    squeeze: float = 0.15
    kp: float = 2.0
    damping: float = 0.1
    slide_arm: float = 0.05
    iterations: int = 4
    ls_iterations: int = 4
    condim: int = 3

    def validate(self) -> HoldParams:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"HoldParams.{f.name}: expected a number, got {v!r}")
        checks = {
            "timestep": 0 < self.timestep <= 0.01,
            "settle_steps": isinstance(self.settle_steps, int) and self.settle_steps >= 0,
            "shake_steps": isinstance(self.shake_steps, int) and self.shake_steps >= 1,
            "max_displacement": self.max_displacement > 0,
            "max_rotation_deg": 0 < self.max_rotation_deg <= 180,
            "squeeze": self.squeeze >= 0,
            "kp": self.kp > 0,
            "damping": self.damping >= 0,
            "slide_arm": self.slide_arm > 0,
            "iterations": isinstance(self.iterations, int) and self.iterations >= 1,
            "ls_iterations": isinstance(self.ls_iterations, int) and self.ls_iterations >= 1,
            "condim": self.condim in (1, 3, 4, 6),
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not ok or not math.isfinite(float(value)):
                raise ValueError(f"HoldParams.{name}: invalid value {value!r}")
        return self


class HoldModel(NamedTuple):
    """A compiled hold-check model of one design and one object.

    ``model``: the MuJoCo model (float64, the reference); ``spec``: its MjSpec; ``hand_qadr``:
    the ``(n,)`` qpos addresses of the hand's DOFs (in DOF and actuator order);
    ``obj_qadr``: the object's free-joint qpos address; ``obj_body``: its body id; ``mass``:
    its mass (kg); ``target_offset``: ``(n,)`` added to the grasp posture to get the actuator
    targets; ``lower``, ``upper``: ``(n,)`` the design's limits (a grasp posture is clipped to
    them).
    """

    model: mujoco.MjModel
    spec: mujoco.MjSpec
    hand_qadr: np.ndarray
    obj_qadr: int
    obj_body: int
    mass: float
    target_offset: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def _resolve_hand(hand, geometry) -> hand_model.HandModel:
    """``hand``, or the paper hand (of ``geometry``) when ``hand`` is ``None``."""
    if hand is None:
        return hand_model.paper(geometry)
    if not isinstance(hand, hand_model.HandModel):
        raise ValueError(f"hand: expected a hand_model.HandModel, got {type(hand).__name__}")
    if geometry is not None and geometry != hand.geometry:
        raise ValueError(
            "geometry: not the hand's; pass either hand=hand_model.paper(geometry) or geometry"
        )
    return hand


def _check_design(design, hand: hand_model.HandModel):
    design = design.validate()
    if tuple(design.names) != tuple(hand.dof_names):
        raise ValueError(
            f"design: its {len(design.names)} DOFs {tuple(design.names)[:3]}... are not the "
            f"hand {hand.name!r}'s {hand.n_dof} DOFs {tuple(hand.dof_names)[:3]}..."
        )
    return design


def _is_slide(spec: mujoco.MjSpec, name: str) -> bool:
    return spec.joint(name).type == mujoco.mjtJoint.mjJNT_SLIDE


def _mesh_vertices(kind, size) -> np.ndarray:
    """Vertices (geom frame) of the convex mesh inscribed in a cylinder or an ellipsoid."""
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        r, h = float(size[0]), float(size[1])
        phi = 2 * np.pi * np.arange(CYLINDER_SEGMENTS) / CYLINDER_SEGMENTS
        ring = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
        return np.concatenate(
            [np.c_[ring, np.full(len(ring), -h)], np.c_[ring, np.full(len(ring), h)]]
        )
    phi = 2 * np.pi * np.arange(ELLIPSOID_SEGMENTS) / ELLIPSOID_SEGMENTS
    lat = np.pi * (np.arange(1, ELLIPSOID_RINGS) / ELLIPSOID_RINGS - 0.5)
    c, p = np.meshgrid(lat, phi, indexing="ij")
    unit = np.stack([np.cos(c) * np.cos(p), np.cos(c) * np.sin(p), np.sin(c)], -1).reshape(-1, 3)
    unit = np.concatenate([unit, [[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]])
    return unit * np.asarray(size[:3], np.float64)


def _mesh_unsupported_geoms(spec: mujoco.MjSpec) -> None:
    """Replace every collision cylinder and ellipsoid of the hand by an inscribed convex mesh
    with the same contact settings (MJX has no cylinder-mesh or ellipsoid-mesh collision; see
    the module docstring); the original stays for its mass and inertia, collision off."""
    meshed = [g for g in spec.geoms if (g.contype or g.conaffinity) and g.type in _MESHED]
    if not meshed:
        return
    model = spec.compile()  # the geoms' sizes and body-frame poses (fromto, defaults resolved)
    ids = [model.bind(geom).id for geom in meshed]  # (before the spec changes)
    for k, (geom, g) in enumerate(zip(meshed, ids, strict=True)):
        name = f"hold_hull{k}" + (f"/{geom.name}" if geom.name else "")
        verts = _mesh_vertices(geom.type, np.asarray(model.geom_size[g], np.float64))
        spec.add_mesh(name=name, uservert=verts.ravel().tolist())
        geom.parent.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=name,
            pos=np.asarray(model.geom_pos[g], np.float64).tolist(),
            quat=np.asarray(model.geom_quat[g], np.float64).tolist(),
            mass=0.0,  # the original geom keeps the body's mass and inertia
            contype=geom.contype,
            conaffinity=geom.conaffinity,
            condim=geom.condim,
            group=3,
            rgba=[0.0, 0.0, 0.0, 0.0],
        )
        geom.contype, geom.conaffinity = 0, 0


def hold_spec(
    design, obj, geometry=None, params: HoldParams = HoldParams(), *, hand=None
) -> mujoco.MjSpec:
    """The MjSpec of the hold check (see the module docstring). ``hand``: the
    :class:`~atr_jax.model.hand_model.HandModel` of ``design`` (default: the paper hand of
    ``geometry``)."""
    params = params.validate()
    hand = _resolve_hand(hand, geometry)
    design = _check_design(design, hand)
    spec = hand.spec(design, free_wrist=False, name=f"hold_{obj.name}")
    defaults = mujoco.MjSpec().option
    for key in dir(defaults):  # the protocol's options, not a user MJCF's <option>
        if not key.startswith("_") and not callable(getattr(defaults, key)):
            setattr(spec.option, key, getattr(defaults, key))
    spec.option.timestep = params.timestep
    spec.option.iterations = params.iterations
    spec.option.ls_iterations = params.ls_iterations
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.gravity = [0.0, 0.0, 0.0]  # gravity is an applied force on the object only
    for key in list(spec.keys):
        # the "init" keyframe holds design.init: a static MJX field, so it would make every
        # design compile its own program (the grasp posture sets the state instead)
        spec.delete(key)
    for name in hand.dof_names:
        # locked DOFs keep their +-LOCK_EPS range (as in hand_iterNN.xml) and an actuator
        # holding their value; the joint structure (and the compiled program) is the same for
        # every design, only the ranges (traced model leaves) change
        scale = params.slide_arm**-2 if _is_slide(spec, name) else 1.0
        spec.joint(name).damping = [params.damping * scale, 0.0, 0.0]
        act = spec.add_actuator(name=f"act/{name}", target=name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=params.kp * scale)
    _mesh_unsupported_geoms(spec)
    contact = mujoco.MjSpec().worldbody.add_geom()  # MuJoCo's default contact parameters
    for geom in spec.geoms:
        if geom.contype:  # hand geoms
            geom.condim = params.condim
            geom.friction = [obj.friction, 0.005, 0.0001]
            geom.solref, geom.solimp = contact.solref, contact.solimp
            geom.margin, geom.gap, geom.priority = contact.margin, contact.gap, contact.priority
    body = spec.worldbody.add_body(name="object")
    body.add_freejoint(name="object")
    body.explicitinertial = True
    body.mass = float(obj.mass)
    body.ipos = np.asarray(obj.com, np.float64)
    body.fullinertia = object_inertia(obj)
    scene.add_pieces(spec, body, obj, condim=params.condim, mass=0.0)
    return spec


def object_inertia(obj) -> list[float]:
    """Full inertia ``[ixx, iyy, izz, ixy, ixz, iyz]`` about the centre of mass: the envelope's
    uniform-density inertia scaled to the object's mass."""
    mesh = obj.mesh
    inertia = np.asarray(mesh.moment_inertia, np.float64)  # about the mesh's centre of mass
    vol_mass = float(mesh.mass) if mesh.mass > 0 else 1.0
    inertia = inertia * (obj.mass / vol_mass)
    floor = 1e-7  # keep it positive definite for flat pieces
    inertia = inertia + floor * np.eye(3)
    return [
        inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]
    ]  # fmt: skip


def hold_model(
    design, obj, geometry=None, params: HoldParams = HoldParams(), *, hand=None
) -> HoldModel:
    """Compile :func:`hold_spec` and index it (see :class:`HoldModel`)."""
    params = params.validate()
    hand = _resolve_hand(hand, geometry)
    spec = hold_spec(design, obj, params=params, hand=hand)
    model = spec.compile()
    qadr, offset = [], []
    locked = np.asarray(design.locked)
    for k, name in enumerate(hand.dof_names):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        qadr.append(int(model.jnt_qposadr[j]))
        squeeze = params.squeeze * (params.slide_arm if _is_slide(spec, name) else 1.0)
        v = float(hand.close_velocity[k])
        offset.append(math.copysign(squeeze, v) if v != 0 and not locked[k] else 0.0)
    jo = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "object")
    return HoldModel(
        model=model,
        spec=spec,
        hand_qadr=np.asarray(qadr, np.int64),
        obj_qadr=int(model.jnt_qposadr[jo]),
        obj_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object"),
        mass=float(obj.mass),
        target_offset=np.asarray(offset, np.float64),
        lower=np.asarray(design.lower, np.float64),
        upper=np.asarray(design.upper, np.float64),
    )


def initial_state(hm: HoldModel, q, wrist) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos (nq,), ctrl (nu,))`` of grasps, float64 numpy; batched over leading axes.

    ``q (..., n)``: closed joint values of the hand's ``n`` DOFs; ``wrist (..., 3, 4)``: the
    palm's pose in the object frame ``[rot | pos]``. The object is placed at the inverse pose
    in the palm (world) frame; joints of the model that are not DOFs stay at ``qpos0``.
    """
    q = np.asarray(q, np.float64)
    wrist = np.asarray(wrist, np.float64)
    n = len(hm.hand_qadr)
    if q.shape[-1:] != (n,):
        raise ValueError(f"q: expected shape (..., {n}) (the hand's {n} DOFs), got {q.shape}")
    if wrist.shape[-2:] != (3, 4) or wrist.shape[:-2] != q.shape[:-1]:
        raise ValueError(f"wrist: expected shape {q.shape[:-1] + (3, 4)}, got {wrist.shape}")
    q = np.clip(q, hm.lower, hm.upper)  # (float32 rounding of a locked DOF's value)
    rot, pos = wrist[..., :3], wrist[..., 3]
    rot_o = np.swapaxes(rot, -1, -2)  # object in the palm frame
    pos_o = -np.einsum("...ij,...j->...i", rot_o, pos)
    quat = np.zeros(rot_o.shape[:-2] + (4,))
    for idx in np.ndindex(rot_o.shape[:-2]):
        mujoco.mju_mat2Quat(quat[idx], np.ascontiguousarray(rot_o[idx]).ravel())
    batch = q.shape[:-1]
    qpos = np.broadcast_to(np.asarray(hm.model.qpos0, np.float64), batch + (hm.model.nq,)).copy()
    qpos[..., hm.hand_qadr] = q
    qpos[..., hm.obj_qadr : hm.obj_qadr + 3] = pos_o
    qpos[..., hm.obj_qadr + 3 : hm.obj_qadr + 7] = quat
    ctrl = q + hm.target_offset
    return qpos, ctrl


class HoldResult(NamedTuple):
    """Per grasp: ``holds ()`` bool; ``displacement (6,)`` m and ``rotation (6,)`` rad, the
    largest per gravity direction (from the settled pose); ``settle_displacement ()`` m, how
    far the squeeze moved the object from its planned pose; ``finite ()`` bool."""

    holds: jax.Array
    displacement: jax.Array
    rotation: jax.Array
    settle_displacement: jax.Array
    finite: jax.Array


def _quat_angle(q0, q1):
    dot = jnp.abs(jnp.sum(q0 * q1, axis=-1))
    return 2.0 * jnp.arccos(jnp.clip(dot, 0.0, 1.0))


class Protocol(NamedTuple):
    """The static half of a hold simulation (hashable: one program per protocol): steps
    without gravity, steps per gravity direction, the object's free-joint qpos address and its
    body id."""

    settle_steps: int
    shake_steps: int
    obj_qadr: int
    obj_body: int


def protocol(hm: HoldModel, params: HoldParams) -> Protocol:
    """The :class:`Protocol` of ``params``' steps on ``hm``'s object."""
    return Protocol(params.settle_steps, params.shake_steps, hm.obj_qadr, hm.obj_body)


def _simulate_one(m, qpos, ctrl, forces, limits, protocol: Protocol):
    """One grasp: ``(6,)`` directions vmapped over one scan of settle + shake steps."""
    from mujoco import mjx

    a, obj_body = protocol.obj_qadr, protocol.obj_body
    settle_steps, shake_steps = protocol.settle_steps, protocol.shake_steps
    max_disp, max_rot = limits[0], limits[1]
    d0 = mjx.forward(m, mjx.make_data(m).replace(qpos=qpos, ctrl=ctrl))
    unit = lambda r: r / jnp.linalg.norm(r)  # noqa: E731

    def direction(force):
        xfrc = jnp.zeros_like(d0.xfrc_applied)

        def step(carry, t):
            d, p0, r0, disp, rot = carry
            on = t >= settle_steps
            d = d.replace(xfrc_applied=xfrc.at[obj_body, :3].set(jnp.where(on, force, 0.0)))
            d = mjx.step(m, d)
            p, r = d.qpos[a : a + 3], unit(d.qpos[a + 3 : a + 7])
            settled = t == settle_steps - 1
            p0 = jnp.where(settled, p, p0)
            r0 = jnp.where(settled, r, r0)
            disp = jnp.where(on, jnp.maximum(disp, jnp.linalg.norm(p - p0)), disp)
            rot = jnp.where(on, jnp.maximum(rot, _quat_angle(r, r0)), rot)
            return (d, p0, r0, disp, rot), None

        zero = jnp.zeros((), qpos.dtype)
        init = (d0, qpos[a : a + 3], unit(qpos[a + 3 : a + 7]), zero, zero)
        (d, p0, _, disp, rot), _ = jax.lax.scan(step, init, jnp.arange(settle_steps + shake_steps))
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.isfinite(disp) & jnp.isfinite(rot)
        return disp, rot, finite, jnp.linalg.norm(p0 - qpos[a : a + 3])

    disp, rot, finite, settle = jax.vmap(direction)(forces)
    finite = finite.all()
    holds = finite & jnp.all(disp < max_disp) & jnp.all(rot < max_rot)
    return HoldResult(holds, disp, rot, settle[0], finite)


@functools.partial(jax.jit, static_argnames=("protocol",))
def simulate(m, qpos, ctrl, forces, limits, *, protocol: Protocol):
    """Batched hold simulation: ``m`` an MJX model (traced: designs of one object share the
    program), ``qpos (B, nq)``, ``ctrl (B, nu)``, ``forces (6, 3)`` the gravity forces (N),
    ``limits (2,)`` = (max displacement m, max rotation rad), ``protocol`` its steps and the
    object's addresses -> :class:`HoldResult` (B,). A settled direction's displacement is
    measured from the pose at the end of settling."""
    fn = functools.partial(_simulate_one, protocol=protocol)
    with jax.numpy_rank_promotion("allow"):  # MJX's own code relies on rank promotion
        return jax.vmap(fn, in_axes=(None, 0, 0, None, None))(m, qpos, ctrl, forces, limits)


def mjx_model(hm: HoldModel):
    """``hm``'s MJX model (``impl="jax"``). Raises ``ValueError`` naming the first hand geom
    that MJX cannot collide with the object's mesh pieces (see the module docstring), and
    for anything else of the model that MJX does not implement, with the way out: the
    MuJoCo C backend (``hold.backend = "c"``)."""
    from mujoco import mjx

    m = hm.model
    hint = 'run the hold check on MuJoCo C instead (hold.backend = "c", backend="c")'
    for g in range(m.ngeom):
        if m.geom_bodyid[g] == hm.obj_body or not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue
        if int(m.geom_type[g]) not in _MJX_MESH_PARTNERS:
            name = m.geom(g).name or f"#{g} of body {m.body(int(m.geom_bodyid[g])).name!r}"
            kind = mujoco.mjtGeom(int(m.geom_type[g])).name.removeprefix("mjGEOM_").lower()
            raise ValueError(
                f"hold: hand geom {name!r} is a {kind}, which MJX cannot collide with the "
                f"object's mesh pieces; {hint}"
            )
    try:
        return mjx.put_model(m, impl="jax")
    except NotImplementedError as e:
        raise ValueError(f"hold: MJX cannot simulate {hm.spec.modelname!r}: {e}; {hint}") from e


def simulator(hm: HoldModel, params: HoldParams = HoldParams()):
    """``(qpos (B, nq), ctrl (B, nu)) -> HoldResult`` for one compiled :class:`HoldModel`
    (float32 on the device; the program is shared by every model of the same structure)."""
    params = params.validate()
    m = mjx_model(hm)
    forces = jnp.asarray(hm.mass * GRAVITY * DIRECTIONS, jnp.float32)
    limits = jnp.asarray([params.max_displacement, math.radians(params.max_rotation_deg)])
    limits = limits.astype(jnp.float32)
    proto = protocol(hm, params)

    def run(qpos, ctrl):
        return simulate(
            m,
            jnp.asarray(qpos, jnp.float32),
            jnp.asarray(ctrl, jnp.float32),
            forces,
            limits,
            protocol=proto,
        )

    return run


def live_programs() -> int:
    """The MJX hold programs compiled and kept alive in this process (one per model structure
    and chunk shape). :func:`check` drops them before compiling once the process holds over
    half of Linux's memory maps (:func:`atr_jax.util.parallel.memory_maps`): a notebook that checks
    many hands or objects on a CPU then recompiles instead of crashing."""
    return simulate._cache_size()


def check(
    design,
    obj,
    q,
    wrist,
    *,
    params: HoldParams = HoldParams(),
    hand=None,
    chunk_size: int = 64,
    backend: str = "mjx",
) -> dict:
    """Hold check of grasps ``q (N, n)``, ``wrist (N, 3, 4)`` on ``design`` of ``hand`` (a
    :class:`~atr_jax.model.hand_model.HandModel` with ``n`` DOFs; default: the paper hand) and
    ``obj``.

    Returns numpy arrays ``{"holds": (N,) bool, "displacement": (N, 6), "rotation": (N, 6),
    "settle_displacement": (N,), "finite": (N,)}``. ``N = 0`` returns empty arrays without
    compiling. ``backend="mjx"``: :func:`simulate` in chunks of ``min(chunk_size, N)`` grasps
    (the last padded), one compilation per object structure and chunk shape
    (:func:`check_design` pads to ``2 * top_k`` so that a run compiles one per object); ``backend="c"``: the same protocol on
    MuJoCo C (float64, ``mujoco.rollout`` over the host's cores; steps as :func:`reference`)
    - faster per core than MJX on a CPU and nothing to compile (benchmarks/RESULTS.md).
    """
    params = params.validate()
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size: expected a positive integer, got {chunk_size!r}")
    hand = _resolve_hand(hand, None)
    q = np.asarray(q, np.float64)
    if q.ndim < 1 or q.shape[-1] != hand.n_dof:
        raise ValueError(
            f"q: expected shape (N, {hand.n_dof}) (the hand's {hand.n_dof} DOFs), got {q.shape}"
        )
    q = q.reshape(-1, hand.n_dof)
    wrist = np.asarray(wrist, np.float64)
    if wrist.shape[-2:] != (3, 4):
        raise ValueError(f"wrist: expected shape (N, 3, 4), got {wrist.shape}")
    wrist = wrist.reshape(-1, 3, 4)
    n = q.shape[0]
    if wrist.shape[0] != n:
        raise ValueError(f"wrist: expected {n} poses, got {wrist.shape[0]}")
    if n == 0:
        return {
            "holds": np.zeros(0, bool),
            "displacement": np.zeros((0, 6)),
            "rotation": np.zeros((0, 6)),
            "settle_displacement": np.zeros(0),
            "finite": np.zeros(0, bool),
        }
    hm = hold_model(design, obj, params=params, hand=hand)
    qpos, ctrl = initial_state(hm, q, wrist)
    if backend == "c":
        return _check_c(hm, qpos, ctrl, params)
    n_maps, limit = parallel.memory_maps()
    if limit and n_maps > limit // 2:  # a new program could take the process past the limit
        simulate.clear_cache()
    sim = simulator(hm, params)
    c = min(chunk_size, n)
    outs = []
    for s in range(0, n, c):
        qp, ct = qpos[s : s + c], ctrl[s : s + c]
        if qp.shape[0] < c:
            pad = c - qp.shape[0]
            qp = np.concatenate([qp, np.repeat(qp[-1:], pad, 0)])
            ct = np.concatenate([ct, np.repeat(ct[-1:], pad, 0)])
        r = sim(qp, ct)
        outs.append(jax.tree.map(np.asarray, r))
    r = jax.tree.map(lambda *x: np.concatenate(x)[:n], *outs)
    return {
        "holds": r.holds.astype(bool),
        "displacement": r.displacement.astype(np.float64),
        "rotation": r.rotation.astype(np.float64),
        "settle_displacement": r.settle_displacement.astype(np.float64),
        "finite": r.finite.astype(bool),
    }


def reference(hm: HoldModel, qpos, ctrl, params: HoldParams = HoldParams(), direction: int = 0):
    """MuJoCo C (float64 ``mj_step``) run of ONE grasp and ONE gravity direction, the
    reference of the MJX path: returns ``(object positions (T, 3), quaternions (T, 4),
    max displacement, max rotation)`` over the ``settle_steps + shake_steps`` steps."""
    params = params.validate()
    model, data = hm.model, mujoco.MjData(hm.model)
    data.qpos[:] = np.asarray(qpos, np.float64)
    data.ctrl[:] = np.asarray(ctrl, np.float64)
    mujoco.mj_forward(model, data)
    a = hm.obj_qadr
    force = hm.mass * GRAVITY * DIRECTIONS[direction]
    pos, quat = [], []
    # the pose that displacements are measured from: the planned one, then the settled one
    # (as in :func:`simulate`)
    p0 = np.asarray(qpos[a : a + 3], np.float64)
    r0 = np.asarray(qpos[a + 3 : a + 7], np.float64)
    r0 = r0 / np.linalg.norm(r0)
    disp = rot = 0.0
    for t in range(params.settle_steps + params.shake_steps):
        on = t >= params.settle_steps
        data.xfrc_applied[hm.obj_body, :3] = force if on else 0.0
        mujoco.mj_step(model, data)
        p = data.qpos[a : a + 3].copy()
        r = data.qpos[a + 3 : a + 7] / np.linalg.norm(data.qpos[a + 3 : a + 7])
        if t == params.settle_steps - 1:
            p0, r0 = p, r
        if on:
            disp = max(disp, float(np.linalg.norm(p - p0)))
            rot = max(rot, 2 * math.acos(min(1.0, abs(float(np.dot(r, r0))))))
        pos.append(p)
        quat.append(r)
    return np.asarray(pos), np.asarray(quat), disp, rot


def params_from_config(config) -> HoldParams:
    """:class:`HoldParams` from a :class:`atr_jax.atr.config.RunConfig`'s ``hold`` settings
    (:class:`atr_jax.atr.config.HoldSettings`)."""
    h = config.hold
    return HoldParams(
        settle_steps=h.settle_steps,
        shake_steps=h.shake_steps,
        max_displacement=h.max_displacement,
        max_rotation_deg=h.max_rotation_deg,
    ).validate()


def check_design(design, objs, results, config, *, hand=None) -> tuple[dict, list[np.ndarray]]:
    """Hold check of one design's evaluation (:func:`atr_jax.runs.driver.run`) of ``hand`` (a
    :class:`~atr_jax.model.hand_model.HandModel`; default: the paper hand).

    Per object it simulates the kept grasps and, for the epsilon-vs-hold table, up to as many
    planned grasps without force closure (lowest energy first), padded to ``2 * top_k`` rows
    so that every design shares one program per object. Returns ``(summary, kept_holds)``:
    ``summary`` is the report row's ``"hold"`` entry (schema in :mod:`atr_jax.reports.report`) and
    ``kept_holds[o]`` is a ``(top_k,)`` bool mask aligned with ``results[o].kept_mask``.
    """
    import time

    params = params_from_config(config)
    backend = resolve_backend(config.hold.backend)
    hand = _resolve_hand(hand, None)
    t0 = time.perf_counter()
    per_object, kept_holds = {}, []
    table = {"fc_holds": 0, "fc_fails": 0, "no_fc_holds": 0, "no_fc_fails": 0}
    n_kept = n_kept_hold = 0
    for obj, r in zip(objs, results, strict=True):
        kept = r.kept_index[r.kept_index >= 0]
        others = np.nonzero(~r.force_closure & np.isfinite(r.energies))[0]
        others = others[np.argsort(r.energies[others], kind="stable")][: config.top_k]
        idx = np.concatenate([kept, others]).astype(np.int64)
        run = idx
        if backend == "mjx" and 0 < len(idx) < 2 * config.top_k:
            # one shape for every design and object: pad with copies of the last grasp
            run = np.concatenate([idx, np.repeat(idx[-1:], 2 * config.top_k - len(idx))])
        res = check(
            design,
            obj,
            r.grasp_q[run],
            r.grasp_wrist[run],
            params=params,
            hand=hand,
            chunk_size=2 * config.top_k,
            backend=backend,
        )
        holds = res["holds"][: len(idx)]
        fc = r.force_closure[idx]
        mask = np.zeros(r.kept_index.shape, bool)
        mask[np.nonzero(r.kept_index >= 0)[0]] = holds[: len(kept)]
        kept_holds.append(mask)
        table["fc_holds"] += int((fc & holds).sum())
        table["fc_fails"] += int((fc & ~holds).sum())
        table["no_fc_holds"] += int((~fc & holds).sum())
        table["no_fc_fails"] += int((~fc & ~holds).sum())
        n_kept += len(kept)
        n_kept_hold += int(holds[: len(kept)].sum())
        per_object[obj.name] = {
            "n_kept": int(len(kept)),
            "n_hold": int(holds[: len(kept)].sum()),
            "hold_fraction": float(holds[: len(kept)].mean()) if len(kept) else None,
            "n_checked": int(len(idx)),
            "holds": holds[: len(kept)].tolist(),  # the kept grasps, in rank order
        }
    summary = {
        "hold_fraction": n_kept_hold / n_kept if n_kept else None,
        "n_kept": n_kept,
        "n_hold": n_kept_hold,
        "objects": per_object,
        "epsilon_vs_hold": table,
        "seconds": time.perf_counter() - t0,
        "backend": backend,
    }
    return summary, kept_holds


@functools.partial(jax.jit, static_argnames=("protocol",))
def _trajectory(m, qpos, ctrl, force, *, protocol: Protocol):
    from mujoco import mjx

    a, obj_body, settle_steps = protocol.obj_qadr, protocol.obj_body, protocol.settle_steps
    n_steps = protocol.settle_steps + protocol.shake_steps

    def one(qpos, ctrl):
        d0 = mjx.forward(m, mjx.make_data(m).replace(qpos=qpos, ctrl=ctrl))
        xfrc = jnp.zeros_like(d0.xfrc_applied)

        def step(d, t):
            f = jnp.where(t >= settle_steps, force, 0.0)
            d = mjx.step(m, d.replace(xfrc_applied=xfrc.at[obj_body, :3].set(f)))
            r = d.qpos[a + 3 : a + 7]
            return d, (d.qpos[a : a + 3], r / jnp.linalg.norm(r))

        return jax.lax.scan(step, d0, jnp.arange(n_steps))[1]

    with jax.numpy_rank_promotion("allow"):  # MJX's own code relies on rank promotion
        return jax.vmap(one)(qpos, ctrl)


def trajectory(hm: HoldModel, qpos, ctrl, params: HoldParams = HoldParams(), direction=0):
    """MJX object trajectory of grasps ``qpos (B, nq)``, ``ctrl (B, nu)`` under gravity
    direction ``direction`` after settling, as :func:`reference` computes it: numpy
    ``(positions (B, T, 3), quaternions (B, T, 4))``, ``T = settle_steps + shake_steps``."""
    params = params.validate()
    force = jnp.asarray(hm.mass * GRAVITY * DIRECTIONS[direction], jnp.float32)
    pos, quat = _trajectory(
        mjx_model(hm),
        jnp.asarray(qpos, jnp.float32),
        jnp.asarray(ctrl, jnp.float32),
        force,
        protocol=protocol(hm, params),
    )
    return np.asarray(pos, np.float64), np.asarray(quat, np.float64)


def _check_c(hm: HoldModel, qpos, ctrl, params: HoldParams, n_threads: int | None = None) -> dict:
    """:func:`check`'s result on MuJoCo C: every grasp x direction as one open-loop
    ``mujoco.rollout`` (threads: the usable cores), the same steps as :func:`reference`."""
    import os

    from mujoco import rollout

    model, n = hm.model, qpos.shape[0]
    n_steps = params.settle_steps + params.shake_steps
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(model)
    init = np.zeros((n, mujoco.mj_stateSize(model, full)))
    for g in range(n):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = qpos[g]
        mujoco.mj_getState(model, data, init[g], full)
    spec = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED
    nu, b = model.nu, hm.obj_body
    control = np.zeros((n, 6, n_steps, nu + 6 * model.nbody))
    control[..., :nu] = np.asarray(ctrl, np.float64)[:, None, None, :]
    force = hm.mass * GRAVITY * DIRECTIONS  # (6, 3)
    control[:, :, params.settle_steps :, nu + 6 * b : nu + 6 * b + 3] = force[None, :, None, :]
    threads = n_threads or len(os.sched_getaffinity(0))
    datas = [mujoco.MjData(model) for _ in range(max(1, min(threads, 6 * n)))]
    state, _ = rollout.rollout(
        model,
        datas,
        np.repeat(init, 6, axis=0),
        control.reshape(6 * n, n_steps, -1),
        control_spec=spec,
    )
    a = 1 + hm.obj_qadr  # the state starts with the time
    pos = state[:, :, a : a + 3].reshape(n, 6, n_steps, 3)
    quat = state[:, :, a + 3 : a + 7].reshape(n, 6, n_steps, 4)
    quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    if params.settle_steps > 0:
        p0, r0 = pos[:, :, params.settle_steps - 1], quat[:, :, params.settle_steps - 1]
    else:
        p0 = np.broadcast_to(qpos[:, None, hm.obj_qadr : hm.obj_qadr + 3], (n, 6, 3))
        r0 = qpos[:, None, hm.obj_qadr + 3 : hm.obj_qadr + 7]
        r0 = np.broadcast_to(r0 / np.linalg.norm(r0, axis=-1, keepdims=True), (n, 6, 4))
    on = slice(params.settle_steps, n_steps)
    with np.errstate(invalid="ignore"):
        disp = np.linalg.norm(pos[:, :, on] - p0[:, :, None], axis=-1).max(-1)
        dot = np.abs(np.sum(quat[:, :, on] * r0[:, :, None], axis=-1))
        rot = (2 * np.arccos(np.clip(dot, 0.0, 1.0))).max(-1)
    finite = np.isfinite(state).all(axis=(1, 2)).reshape(n, 6).all(1)
    finite &= np.isfinite(disp).all(1) & np.isfinite(rot).all(1)
    holds = (
        finite
        & (disp < params.max_displacement).all(1)
        & (rot < math.radians(params.max_rotation_deg)).all(1)
    )
    settle = (
        np.linalg.norm(p0[:, 0] - qpos[:, hm.obj_qadr : hm.obj_qadr + 3], axis=-1)
        if params.settle_steps > 0
        else np.zeros(n)
    )
    return {
        "holds": holds,
        "displacement": disp,
        "rotation": rot,
        "settle_displacement": settle,
        "finite": finite,
    }


def resolve_backend(backend: str) -> str:
    """``"auto"``: MuJoCo C (see the module docstring: no compilation, and the check's few
    hundred grasps per design leave little for a device to batch); else ``backend``."""
    if backend == "auto":
        return "c"
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected 'auto' or one of {BACKENDS}, got {backend!r}")
    return backend
