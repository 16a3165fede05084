"""Hand + object + obstacles as one MuJoCo model, and the planning kernels' pytree.

Hand + object + obstacles as one MuJoCo model, plus the pytree of everything the planning
kernels need (paper Sec. III-A/B).

:func:`compile_scene` returns a :class:`CompiledScene`:

* ``model``: the MuJoCo model (hand with a free wrist, the object's convex pieces and the
  obstacles as static geoms) - used by the autograsp reference and anything that wants
  MuJoCo's collision;
* ``scene``: a :class:`Scene` pytree - the hand's kinematic tables (read from ``model``), the
  object's exact distance field, the object-plus-obstacles field for penetration tests, the
  legality spheres and capsules, and the object's physical constants. Scenes of different
  objects have identical shapes, so a batch of objects is a stacked ``Scene``
  (:func:`stack_scenes`) and the kernels compile once for all objects;
* ``obj``: the :class:`~atr_jax.model.objects.GraspObject` they were built from.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from atr_jax.model import distance, hand_model, kinematics, sdf
from atr_jax.model import hand as hand_lib
from atr_jax.model.hand_model import HandModel
from atr_jax.model.objects import PLANE_MIN_EXTENT  # m: an obstacle this wide twice is a plane

if TYPE_CHECKING:
    from atr_jax.model.objects import GraspObject


def _static():
    return dataclasses.field(metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scene:
    """Traced data of one hand-object scene (float32 leaves; static index tables).

    Attributes:
      kin: the hand's kinematic tables.
      field: the object's distance grid with normals (energy, contacts; metres).
      collide_field: distance grid of the object and its bounded obstacles (penetration test).
      planes: unbounded obstacles (tables, the door) as exact half-spaces.
      exact_field: the object's exact field (:mod:`atr_jax.model.sdf`), for re-scoring planned grasps.
      sphere_pos, sphere_radius: ``(P, 3)`` body-local centres and ``(P,)`` radii of the
        legality spheres; ``sphere_body`` their body indices (static).
      capsule_a, capsule_b, capsule_radius: ``(C, 3)``, ``(C, 3)``, ``(C,)`` self-collision
        capsules (the paper hand: its 8 finger links); ``capsule_body`` their bodies and
        ``capsule_pairs`` the pairs tested (static).
      palm_radius, palm_thickness: the paper hand's palm cylinder (distal-link/palm test of
        ``distal_spheres``; unused by MJCF hands).
      com: ``(3,)`` object centre of mass; friction, max_radius: scalars (m).
      close_velocity: ``(J,)`` autograsp's closing velocity of each closing joint
        (``closing``: their DOF indices, static; ``closing_finger`` their fingers).
      finger_lever: ``(F,)`` point-speed bound per unit closing time of each finger (m).
      sphere_link, capsule_link: link (contact slot) of each sphere / capsule, -1 on the palm;
      link_finger: finger of each link; link_joints: ``(L, J)`` bools, closing joint ``j``
        moves link ``l``; palm_sector: palm contact slot of each sphere (-1 off the palm);
      approach: autograsp's approach direction in the palm frame (static).
      See :mod:`atr_jax.model.hand_model`.
    """

    kin: kinematics.HandKinematics
    field: distance.DistanceGrid
    collide_field: distance.CellGrid
    planes: distance.HalfSpaces
    exact_field: object
    sphere_pos: jax.Array
    sphere_radius: jax.Array
    capsule_a: jax.Array
    capsule_b: jax.Array
    capsule_radius: jax.Array
    palm_radius: jax.Array
    palm_thickness: jax.Array
    com: jax.Array
    friction: jax.Array
    max_radius: jax.Array
    close_velocity: jax.Array
    finger_lever: jax.Array
    sphere_body: tuple[int, ...] = _static()
    capsule_body: tuple[int, ...] = _static()
    capsule_pairs: tuple[tuple[int, int], ...] = _static()
    distal_spheres: tuple[int, ...] = _static()
    palm_sector: tuple[int, ...] = _static()
    sphere_link: tuple[int, ...] = _static()
    capsule_link: tuple[int, ...] = _static()
    link_finger: tuple[int, ...] = _static()
    link_joints: tuple[tuple[bool, ...], ...] = _static()
    closing: tuple[int, ...] = _static()
    closing_finger: tuple[int, ...] = _static()
    approach: tuple[float, float, float] = _static()

    @property
    def n_links(self) -> int:
        return len(self.link_finger)

    @property
    def n_fingers(self) -> int:
        return self.finger_lever.shape[-1]


@dataclasses.dataclass(frozen=True)
class CompiledScene:
    """A compiled scene: the MuJoCo model, the kernel pytree and the object they hold."""

    model: mujoco.MjModel
    scene: Scene
    obj: GraspObject


def add_pieces(spec: mujoco.MjSpec, body, obj: GraspObject, **geom_kw) -> None:
    """Add ``obj``'s convex pieces to ``body`` as mesh geoms ``object_piece{k}`` that collide
    with the hand, with the object's friction; ``geom_kw`` adds or overrides geom attributes
    (e.g. ``condim``, ``mass``)."""
    for k, piece in enumerate(obj.pieces):
        name = f"object_piece{k}"
        spec.add_mesh(name=name, uservert=np.asarray(piece.vertices, np.float64).ravel().tolist())
        kw = {
            "rgba": [0.3, 0.6, 0.35, 1.0],
            "contype": hand_lib.WORLD_CONTYPE,
            "conaffinity": hand_lib.WORLD_CONAFFINITY,
            "friction": [obj.friction, 0.005, 0.0001],
            **geom_kw,
        }
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, **kw)


def add_object(spec: mujoco.MjSpec, obj: GraspObject) -> None:
    """Add ``obj``'s convex pieces and its obstacles to ``spec`` as static geoms (world frame =
    object frame)."""
    add_pieces(spec, spec.worldbody.add_body(name="object"), obj)
    add_obstacles(spec, obj)


def add_obstacles(spec: mujoco.MjSpec, obj: GraspObject, **geom_kw) -> None:
    """Add ``obj``'s obstacles to ``spec``'s world body as static convex mesh geoms
    ``obstacle{k}``; ``geom_kw`` adds or overrides geom attributes (e.g. contact bits)."""
    for k, obstacle in enumerate(obj.obstacles):
        name = f"obstacle{k}"
        # MJX collides meshes as convex hulls; obstacles are convex by construction.
        hull = obstacle.convex_hull
        spec.add_mesh(name=name, uservert=np.asarray(hull.vertices, np.float64).ravel().tolist())
        kw = {
            "rgba": [0.7, 0.3, 0.3, 0.35],
            "contype": hand_lib.WORLD_CONTYPE,
            "conaffinity": hand_lib.WORLD_CONAFFINITY,
            **geom_kw,
        }
        spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, **kw)


@functools.cache
def _exact_fns():
    def dn(field, p):
        d, n = sdf.distance_and_normal(field, p)
        return jnp.concatenate([d[None], n])

    return (
        jax.jit(jax.vmap(dn, in_axes=(None, 0))),
        jax.jit(jax.vmap(lambda f, p: sdf.signed_distance(f, p)[None], in_axes=(None, 0))),
    )


def object_grids(obj: GraspObject, shape=distance.GRID_SHAPE):
    """``(field, collide_field)`` distance grids of an object (cached on disk by geometry)."""
    dn, sd = _exact_fns()
    lo, hi = np.asarray(obj.mesh.bounds[0]), np.asarray(obj.mesh.bounds[1])
    key = (
        f"{obj.name}:"
        + hashlib.sha256(
            np.ascontiguousarray(np.asarray(obj.mesh.vertices, np.float64)).tobytes()
            + np.ascontiguousarray(np.asarray(obj.mesh.faces, np.int64)).tobytes()
        ).hexdigest()
    )
    field = distance.build_grid(lambda p: dn(obj.field, p), lo, hi, key=key + ":dn", shape=shape)
    planes, bounded = split_obstacles(obj)
    for mesh in bounded:
        lo = np.minimum(lo, mesh.bounds[0])
        hi = np.maximum(hi, mesh.bounds[1])
    if isinstance(obj.field, sdf.EdgeField) and isinstance(obj.obstacle_field, sdf.EdgeField):
        both = sdf.union(obj.field, obj.obstacle_field)
        collide = distance.build_grid(
            lambda p: sd(both, p), lo, hi, key=key + ":collide", shape=shape
        )
    else:  # a user mesh (GridField) with edge-field obstacles: min of the two

        def both_fn(p):
            return np.minimum(np.asarray(sd(obj.field, p)), np.asarray(sd(obj.obstacle_field, p)))

        collide = distance.build_grid(both_fn, lo, hi, key=key + ":collide", shape=shape)
    return field, collide


def split_obstacles(obj: GraspObject):
    """``(planes, bounded)``: large flat obstacles (tables, the door) as half-spaces
    ``(normal, offset)`` - solid on the side away from the object - and the rest (plugs) as
    meshes. A grid cannot hold an unbounded plane; inside the grid both representations agree."""
    planes, bounded = [], []
    com = np.asarray(obj.com, np.float64)
    for mesh in obj.obstacles:
        lo, hi = mesh.bounds
        ext = hi - lo
        thin = int(np.argmin(ext))
        if np.sort(ext)[1] >= PLANE_MIN_EXTENT:
            normal = np.zeros(3)
            if com[thin] >= hi[thin]:  # object above the slab: solid below its top face
                normal[thin] = 1.0
                planes.append((normal, hi[thin]))
            else:
                normal[thin] = -1.0
                planes.append((normal, -lo[thin]))
        else:
            bounded.append(mesh)
    return planes, bounded


def make_scene(model: mujoco.MjModel, obj: GraspObject, hand: HandModel) -> Scene:
    """Build the :class:`Scene` pytree from a compiled model holding ``hand``."""
    kin = kinematics.from_model(model, hand.palm, joints=hand.dof_names, sites=hand.sites)
    field, collide = object_grids(obj)
    lay = hand.layout
    body = {name: i for i, name in enumerate(kin.body_names)}
    link = {name: k for k, name in enumerate(lay.links)}
    closing = tuple(int(k) for k in np.nonzero(hand.close_velocity)[0])
    f32 = lambda x: jnp.asarray(np.asarray(x, np.float64), jnp.float32)  # noqa: E731
    a = [float(x) for x in hand.approach]
    return Scene(
        kin=kin,
        field=field,
        collide_field=distance.to_cells(collide),
        planes=distance.half_spaces(split_obstacles(obj)[0]),
        exact_field=obj.field,
        sphere_pos=f32(lay.sphere_pos),
        sphere_radius=f32(lay.sphere_radius),
        capsule_a=f32(lay.capsule_a),
        capsule_b=f32(lay.capsule_b),
        capsule_radius=f32(lay.capsule_radius),
        palm_radius=f32(lay.palm_radius),
        palm_thickness=f32(lay.palm_thickness),
        com=f32(obj.com),
        friction=f32(obj.friction),
        max_radius=f32(obj.max_radius),
        close_velocity=f32(hand.close_velocity[list(closing)]),
        finger_lever=jnp.asarray(np.asarray(lay.lever), jnp.float32),
        sphere_body=tuple(body[b] for b in lay.sphere_body),
        capsule_body=tuple(body[b] for b in lay.capsule_body),
        capsule_pairs=tuple(lay.capsule_pairs),
        distal_spheres=tuple(lay.distal_spheres),
        palm_sector=tuple(lay.palm_sector),
        sphere_link=tuple(link.get(b, -1) for b in lay.sphere_body),
        capsule_link=tuple(link.get(b, -1) for b in lay.capsule_body),
        link_finger=tuple(lay.link_finger),
        link_joints=tuple(
            tuple(bool(lay.link_joints[li, k]) for k in closing) for li in range(len(lay.links))
        ),
        closing=closing,
        closing_finger=tuple(int(lay.joint_finger[k]) for k in closing),
        approach=tuple(a),
    )


def compile_scene(
    design: hand_lib.HandDesign | None,
    obj: GraspObject,
    hand: HandModel | None = None,
) -> CompiledScene:
    """Compile hand + object + obstacles (MuJoCo) and the kernel pytree. ``hand`` is the
    :class:`~atr_jax.model.hand_model.HandModel` (default: the paper's hand); ``design`` sets the
    joint limits in the MuJoCo model (default: the hand's own; the kernels take limits as
    arguments, so one scene serves every design of an ATR run)."""
    hand = hand_model.paper() if hand is None else hand
    design = hand.design if design is None else design
    spec = hand.spec(design, name=f"atr_hand_{obj.name}")
    add_object(spec, obj)
    model = spec.compile()
    return CompiledScene(model, make_scene(model, obj, hand), obj)


def stack_scenes(scenes: list[Scene]) -> Scene:
    """Stack same-shaped scenes along a new leading (object) axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *scenes)
