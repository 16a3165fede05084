"""A hand read from an MJCF file plus a few facts: :class:`HandSpec` and :func:`from_mjcf`.

:class:`HandSpec` names the file and the facts the planner needs that MJCF does not hold: the
palm (the body the wrist pose moves), the virtual contacts (a glob over site names; a site's z
axis is its pad's outward normal), autograsp's approach direction (palm frame) and its closing
velocities (joint-name globs). :func:`from_mjcf` checks it and returns a :class:`MjcfHand`:
the compiled model, a :class:`~atr_jax.model.hand.HandDesign` read from the MJCF (joint names, ranges,
initial posture), the kinematic tables, the contact sites, the closing velocities, the
planner's legality geometry (spheres per body) and the self-collision matrix
(:mod:`atr_jax.model.self_collision`). What a hand file must contain: ``docs/hands.md``.

What counts, read from the MJCF:

* **The hand** is the palm's subtree. Its DOFs are the hinge and slide joints of the bodies
  strictly below the palm, in MuJoCo's joint order; joints on the palm or above it (a free
  wrist, an arm) are the wrist pose's business and are skipped. A body may carry several
  joints (a 2-DOF knuckle; MuJoCo applies them in order, and so do the kinematic tables); ball
  and free joints below the palm are rejected.
* **Ranges** are the joints' ``range``; a joint without one (``limited="false"``, or no range
  under ``autolimits``) is an error naming it. A range narrower than ``2 * hand.LOCK_EPS``
  (how atr-jax writes a locked DOF, since MuJoCo needs ``range[0] < range[1]``) reads back as a
  locked DOF at its midpoint.
* **The initial posture** is ``qpos0`` (the joints' ``ref``), or the keyframe named by
  ``keyframe``.
* **Couplings are rejected**, not followed: an equality constraint that involves a hand joint,
  body or tendon, or a limited tendon through hand joints or sites, is an error naming it.
  Tendons without limits (e.g. for actuation only) do not couple the kinematics and pass.
* **Collision geoms** are the geoms of the palm subtree with ``contype | conaffinity != 0``
  (MuJoCo's own test for whether a geom can collide with anything); ``group`` is only a
  rendering convention and is ignored, so visual-only geoms (``contype = conaffinity = 0``)
  are skipped whatever their group. Planes and height fields are rejected.

**Legality spheres.** Each collision geom becomes spheres inside it (so the union never
reports a collision the true geom would not have): a sphere is itself; a capsule is spheres of
its radius along its axis, spaced so the dip between two neighbours is at most ``sag``; a box,
cylinder, ellipsoid or mesh (MuJoCo collides a mesh as its convex hull, and so does this) is
covered greedily by maximal inscribed spheres (radius = depth of the centre) on a grid of
spacing ``min(sag, inradius)``, the sphere reaching most uncovered surface samples first, until
every sample lies within ``5 sag / 6`` of the union. The **sag** of a geom is the largest
distance from a point of its surface to the sphere union, the amount by which something
outside the union can still overlap the true geom; it is measured (exactly) on surface samples
of covering radius ``delta = sag / 6``, and ``delta`` is added (distance is 1-Lipschitz), so
``MjcfHand.geom_sag`` is a bound, and ``MjcfHand.max_sag`` the hand's largest. It can exceed
the target ``sag`` at edges and corners sharper than a box's (a sphere tangent to both faces
of an edge of interior angle ``a`` leaves ``r (1 / sin(a / 2) - 1)`` there), which is why it is
measured, not assumed. A capsule's sag is exact: ``r - sqrt(r^2 - (step / 2)^2)``. For points outside the hand the distance
``d_union`` to the spheres satisfies ``d_true <= d_union <= d_true + max_sag``
(``tests/test_mjcf_hand.py`` checks both against ``mujoco.mj_geomDistance``).

**Self-collision pairs** are the tested pairs of the self-collision matrix
(:func:`atr_jax.model.self_collision.build`): bodies with collision geoms that MuJoCo's filters let
collide (not rigidly joined, not parent and child after welding, not ``<exclude>``-d, a geom
pair passing ``contype``/``conaffinity``, or an explicit ``<pair>``), less the pairs in contact
at almost every sampled posture and those of ``hand.drop_pairs``. A hand with no legal sampled
posture, or with a tested pair in contact at its initial posture, is refused
(:func:`atr_jax.model.self_collision.refuse`).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
from collections.abc import Mapping
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np

from atr_jax.model import hand, kinematics, self_collision

DEFAULT_SAG = 0.002  # m: the target sag of the legality spheres
MIN_SAG, MAX_SAG = 2e-4, 0.05  # m: finer covers need millions of spheres; coarser covers nothing
# bounds of what a hand's numbers can mean (beyond them the hold simulation turns NaN)
MAX_HINGE = 4 * math.pi  # rad: a hinge's limits, two turns either way
MAX_SLIDE = 1.0  # m: a slide joint's limits (a hand-sized travel)
MAX_CLOSE_VELOCITY = 100.0  # |closing velocity| (rad/s or m/s) of a joint
_REACH = 5.0 / 6.0  # greedy cover: every surface sample within _REACH * sag of a sphere
_DELTA = 1.0 / 6.0  # surface samples' covering radius, in units of sag
_GT = mujoco.mjtGeom
_JT = mujoco.mjtJoint


@dataclasses.dataclass(frozen=True)
class HandSpec:
    """A hand: an MJCF file plus the facts the planner needs (the ``[hand]`` config table).

    Attributes:
      mjcf: path of the MJCF file (a config file's path is relative to the config file).
      palm: the body the wrist pose moves (default: the first body of the worldbody).
      contacts: glob over site names selecting the virtual contacts.
      approach: autograsp's approach direction in the palm frame (normalised).
      close: ``{joint-name glob: closing velocity}``; a joint takes the velocity of the first
        glob that matches it, other joints hold still. A mapping or ``(glob, value)`` pairs.
      keyframe: the keyframe holding the initial posture (default: ``qpos0``).
      sag: target sag of the legality spheres (m; see the module docstring).
      drop_pairs: ``((body glob, body glob), ...)``: body pairs left out of the
        self-collision test (:mod:`atr_jax.model.self_collision`).
      keep_pairs: body pairs tested although always in contact on the sampled postures.
      collision_samples: postures sampled for the self-collision matrix.
      collision_seed: their seed.
    """

    mjcf: str | Path
    palm: str | None = None
    contacts: str = "contact*"
    approach: tuple[float, float, float] = (0.0, 0.0, 1.0)
    close: tuple[tuple[str, float], ...] = ()
    keyframe: str | None = None
    sag: float = DEFAULT_SAG
    drop_pairs: tuple[tuple[str, str], ...] = ()
    keep_pairs: tuple[tuple[str, str], ...] = ()
    collision_samples: int = self_collision.DEFAULT_SAMPLES
    collision_seed: int = 0

    def __post_init__(self):
        for field in ("drop_pairs", "keep_pairs"):
            object.__setattr__(self, field, _glob_pairs(field, getattr(self, field)))
        close = self.close.items() if isinstance(self.close, Mapping) else self.close
        try:
            pairs = tuple((str(k), float(v)) for k, v in close)
        except (TypeError, ValueError):
            raise ValueError(
                f"hand.close: expected {{glob: velocity}}, got {self.close!r}"
            ) from None
        object.__setattr__(self, "close", pairs)
        object.__setattr__(self, "mjcf", Path(self.mjcf))
        try:
            approach = tuple(float(x) for x in self.approach)
        except (TypeError, ValueError):
            approach = ()
        if len(approach) != 3:
            raise ValueError(f"hand.approach: expected 3 numbers, got {self.approach!r}")
        object.__setattr__(self, "approach", approach)


def _glob_pairs(field: str, value) -> tuple[tuple[str, str], ...]:
    """``value`` as ``((glob, glob), ...)``; anything else is a ``ValueError`` naming ``field``."""
    try:
        pairs = tuple(tuple(p) for p in value)
    except TypeError:
        pairs = ((),)
    for p in pairs:
        if len(p) != 2 or not all(isinstance(x, str) for x in p):
            raise ValueError(f"hand.{field}: expected [[body glob, body glob], ...], got {value!r}")
    return pairs


_TABLE_KEYS = (
    "mjcf",
    "palm",
    "contacts",
    "approach",
    "close",
    "keyframe",
    "sag",
    "drop_pairs",
    "keep_pairs",
    "collision_samples",
    "collision_seed",
)


def spec_from_table(table: Mapping, base_dir: str | Path = ".") -> HandSpec:
    """The :class:`HandSpec` of a config file's ``[hand]`` table (``tomllib`` output);
    ``mjcf`` is relative to ``base_dir`` (the config file's folder). Unknown keys, wrong types
    and a missing ``mjcf`` are ``ValueError`` naming the field (``hand.<key>: ...``)."""
    if not isinstance(table, Mapping):
        raise ValueError(f"hand: expected a table, got {type(table).__name__}")
    for key in table:
        if key not in _TABLE_KEYS:
            raise ValueError(f"hand.{key}: unknown key (known: {', '.join(_TABLE_KEYS)})")
    if "mjcf" not in table:
        raise ValueError("hand.mjcf: missing (the hand's MJCF file)")
    types = {
        "mjcf": str,
        "palm": str,
        "contacts": str,
        "keyframe": str,
        "approach": list,
        "close": Mapping,
        "sag": float | int,
        "drop_pairs": list,
        "keep_pairs": list,
        "collision_samples": int,
        "collision_seed": int,
    }
    for key, value in table.items():
        if not isinstance(value, types[key]) or isinstance(value, bool):
            raise ValueError(f"hand.{key}: wrong type {type(value).__name__} ({value!r})")
    for glob, v in table.get("close", {}).items():
        if not isinstance(v, float | int) or isinstance(v, bool):
            raise ValueError(f"hand.close: {glob!r} = {v!r} is not a number")
    kw = dict(table)
    kw["mjcf"] = Path(base_dir) / table["mjcf"]
    return HandSpec(**kw)


@dataclasses.dataclass(frozen=True)
class Spheres:
    """Legality spheres: ``body (P,)`` indices into the kinematic bodies, ``pos (P, 3)``
    centres in the body frame, ``radius (P,)``, ``geom (P,)`` the MuJoCo geom each fills."""

    body: np.ndarray
    pos: np.ndarray
    radius: np.ndarray
    geom: np.ndarray


@dataclasses.dataclass(frozen=True)
class MjcfHand:
    """A hand read by :func:`from_mjcf` (numpy / MuJoCo; see the module docstring).

    Attributes:
      spec: the :class:`HandSpec` it was read with.
      model: the compiled :class:`mujoco.MjModel` of the file.
      design: joint ranges and initial posture (names = joint names).
      joint_ids, qpos_adr, dof_adr: ``(n,)`` MuJoCo joint ids and qpos / qvel addresses.
      palm: the palm body's name; ``palm_id`` its MuJoCo id.
      body_names: the hand's bodies (the palm's subtree) in kinematic order; ``body_ids``
        their MuJoCo ids.
      site_names: the contact sites; ``site_body`` their kinematic body indices, ``site_pos``
        ``(S, 3)`` and ``site_normal`` ``(S, 3)`` (z axis) in the body frame.
      close_velocity: ``(n,)`` autograsp's closing velocity per joint (0 = holds still).
      approach: ``(3,)`` unit approach direction in the palm frame.
      spheres: the legality spheres; ``geom_ids`` the collision geoms, ``geom_sag`` the sag
        bound of each (m) and ``max_sag`` the largest.
      self_pairs: ``(K, 2)`` kinematic body indices of the self-collision pairs (the tested
        pairs of ``collision``).
      collision: the self-collision matrix (:mod:`atr_jax.model.self_collision`).
    """

    spec: HandSpec
    model: mujoco.MjModel
    design: hand.HandDesign
    joint_ids: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    palm: str
    palm_id: int
    body_names: tuple[str, ...]
    body_ids: np.ndarray
    site_names: tuple[str, ...]
    site_body: np.ndarray
    site_pos: np.ndarray
    site_normal: np.ndarray
    close_velocity: np.ndarray
    approach: np.ndarray
    spheres: Spheres
    geom_ids: np.ndarray
    geom_sag: np.ndarray
    max_sag: float
    self_pairs: np.ndarray
    collision: self_collision.Matrix

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.design.names

    @property
    def n_dof(self) -> int:
        return len(self.design.names)

    def kinematics(self, dtype=jnp.float32) -> kinematics.HandKinematics:
        """The kinematic tables (:mod:`atr_jax.model.kinematics`) of the hand, contact sites only."""
        return kinematics.from_model(
            self.model, self.palm, dtype, joints=self.joint_names, sites=self.site_names
        )


# --------------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------------


def _names(model, objtype, n) -> list[str]:
    return [mujoco.mj_id2name(model, objtype, i) or f"#{i}" for i in range(n)]


def _load(path: Path) -> mujoco.MjModel:
    if not path.is_file():
        raise ValueError(f"hand.mjcf: no file {str(path)!r}")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:  # MuJoCo's XML and compile errors
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"hand.mjcf: cannot load {str(path)!r}: {first}") from None


def _palm(model, palm: str | None) -> int:
    if palm is None:
        roots = [b for b in range(1, model.nbody) if model.body_parentid[b] == 0]
        if not roots:
            raise ValueError("hand.palm: the MJCF has no body")
        return roots[0]
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, palm)
    if b <= 0:
        bodies = ", ".join(_names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody)[1:])
        raise ValueError(f"hand.palm: {palm!r} is not a body (bodies: {bodies})")
    return b


def _subtree(model, root: int) -> list[int]:
    ids = [root]
    for b in range(root + 1, model.nbody):
        if model.body_parentid[b] in ids:
            ids.append(b)
    return ids


def _joints(model, bodies: list[int], root: int) -> list[int]:
    out = []
    for b in bodies:
        if b == root:
            continue
        jnts = list(range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]))
        name = model.body(b).name
        for j in jnts:
            jname = model.joint(j).name or f"#{j}"
            if int(model.jnt_type[j]) not in (int(_JT.mjJNT_HINGE), int(_JT.mjJNT_SLIDE)):
                kind = "ball" if model.jnt_type[j] == _JT.mjJNT_BALL else "free"
                raise ValueError(
                    f"hand.mjcf: joint {jname!r} is a {kind} joint (only hinge and slide joints "
                    "are supported below the palm)"
                )
            if not model.joint(j).name:
                raise ValueError(f"hand.mjcf: a joint of body {name!r} has no name")
            if not model.jnt_limited[j]:
                raise ValueError(f"hand.mjcf: joint {jname!r} has no range")
            out.append(j)
    if not out:
        raise ValueError("hand.mjcf: no hinge or slide joint below the palm")
    return out


def _couplings(model, joints: list[int], bodies: list[int]) -> None:
    """Reject equality constraints and limited tendons that couple the hand's joints."""
    jset, bset = set(joints), set(bodies)
    hand_tendons = set()
    for t in range(model.ntendon):
        wraps = range(model.tendon_adr[t], model.tendon_adr[t] + model.tendon_num[t])
        touches = []
        for w in wraps:
            kind, obj = model.wrap_type[w], model.wrap_objid[w]
            if kind == mujoco.mjtWrap.mjWRAP_JOINT and obj in jset:
                touches.append(model.joint(obj).name)
            elif kind == mujoco.mjtWrap.mjWRAP_SITE and model.site_bodyid[obj] in bset:
                touches.append(model.site(obj).name)
        if touches:
            hand_tendons.add(t)
            if model.tendon_limited[t]:
                tname = model.tendon(t).name or f"#{t}"
                raise ValueError(
                    f"hand.mjcf: tendon {tname!r} couples {', '.join(map(repr, touches))} "
                    "(coupled joints are not supported yet: remove the tendon's range)"
                )
    obj_sets = {
        mujoco.mjtEq.mjEQ_JOINT: (jset, "joint"),
        mujoco.mjtEq.mjEQ_TENDON: (hand_tendons, "tendon"),
        mujoco.mjtEq.mjEQ_CONNECT: (bset, "body"),
        mujoco.mjtEq.mjEQ_WELD: (bset, "body"),
    }
    for e in range(model.neq):
        kind = mujoco.mjtEq(model.eq_type[e])
        ids, what = obj_sets.get(kind, (set(), ""))
        objs = [int(model.eq_obj1id[e]), int(model.eq_obj2id[e])]
        if what == "body" and model.eq_objtype[e] == mujoco.mjtObj.mjOBJ_SITE:
            objs = [int(model.site_bodyid[s]) if s >= 0 else -1 for s in objs]
        if any(o in ids for o in objs):
            ename = model.eq(e).name or f"#{e}"
            raise ValueError(
                f"hand.mjcf: equality constraint {ename!r} ({kind.name}) couples the hand's "
                f"{what}s (coupled joints are not supported yet: remove the constraint)"
            )


def _design(model, joints: list[int], keyframe: str | None, path: Path) -> hand.HandDesign:
    names = tuple(model.joint(j).name for j in joints)
    rng = np.asarray(model.jnt_range[joints], np.float64)
    lo, hi = rng[:, 0].copy(), rng[:, 1].copy()
    for i, j in enumerate(joints):
        slide = model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE
        bound, unit = (MAX_SLIDE, "m") if slide else (MAX_HINGE, "rad")
        if not (abs(lo[i]) <= bound and abs(hi[i]) <= bound):
            raise ValueError(
                f"hand.mjcf: joint {names[i]!r} has range [{lo[i]:g}, {hi[i]:g}] {unit}, outside "
                f"[-{bound:g}, {bound:g}] {unit} in {path.name}"
            )
    locked = hi - lo < 2 * hand.LOCK_EPS * (1 + 1e-6)
    mid = 0.5 * (lo + hi)
    lo, hi = np.where(locked, mid, lo), np.where(locked, mid, hi)
    adr = model.jnt_qposadr[joints]
    if keyframe is None:
        init, field = np.asarray(model.qpos0[adr], np.float64), "hand.mjcf"
    else:
        k = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, keyframe)
        if k < 0:
            keys = ", ".join(_names(model, mujoco.mjtObj.mjOBJ_KEY, model.nkey)) or "none"
            raise ValueError(
                f"hand.keyframe: no keyframe {keyframe!r} in {path.name} (keyframes: {keys})"
            )
        init, field = np.asarray(model.key_qpos[k][adr], np.float64), "hand.keyframe"
    init = np.where(locked, mid, init)
    tol = 1e-6
    for i, n in enumerate(names):
        if not lo[i] - tol <= init[i] <= hi[i] + tol:
            what = "qpos0 (the joint's ref)" if keyframe is None else f"keyframe {keyframe!r}"
            raise ValueError(
                f"{field}: joint {n!r} starts at {init[i]:g} ({what}), outside its range "
                f"[{lo[i]:g}, {hi[i]:g}]"
            )
    init = np.clip(init, lo, hi)
    return hand.design_from_arrays(lo, hi, init, names=names)


def _contacts(model, glob: str, bodies: list[int], path: Path) -> list[int]:
    bset = set(bodies)
    sites = [
        s
        for s in range(model.nsite)
        if model.site_bodyid[s] in bset and fnmatch.fnmatchcase(model.site(s).name, glob)
    ]
    if not sites:
        raise ValueError(f"hand.contacts: no site matches {glob!r} in {path.name}")
    return sites


def _close(names: tuple[str, ...], close: tuple[tuple[str, float], ...]) -> np.ndarray:
    if not close:
        raise ValueError("hand.close: no closing joints given (e.g. close = { '*' = 1.0 })")
    vel = np.zeros(len(names))
    done = np.zeros(len(names), bool)
    for glob, v in close:
        if not (math.isfinite(v) and abs(v) <= MAX_CLOSE_VELOCITY):
            raise ValueError(
                f"hand.close: {glob!r} = {v} is not a closing velocity in "
                f"[-{MAX_CLOSE_VELOCITY:g}, {MAX_CLOSE_VELOCITY:g}]"
            )
        hit = np.array([fnmatch.fnmatchcase(n, glob) for n in names])
        if not hit.any():
            raise ValueError(f"hand.close: no joint matches {glob!r}")
        vel[hit & ~done] = v
        done |= hit
    if not np.any(vel != 0):
        raise ValueError("hand.close: every matched joint has velocity 0 (nothing closes)")
    return vel


def _approach(approach) -> np.ndarray:
    a = np.asarray(approach, np.float64)
    n = float(np.linalg.norm(a)) if np.all(np.isfinite(a)) else 0.0
    if not n > 0:
        raise ValueError(f"hand.approach: {list(approach)} is not a direction")
    return a / n


# --------------------------------------------------------------------------------------------
# Legality spheres
# --------------------------------------------------------------------------------------------


def _capsule(r: float, h: float, sag: float):
    """Spheres of radius ``r`` along z in [-h, h]; the dip between neighbours is <= ``sag``."""
    t = min(sag, r)
    step = 2.0 * math.sqrt(max(r * r - (r - t) ** 2, 0.0))
    n = max(1, math.ceil(2 * h / step)) if h > 0 else 0
    z = np.linspace(-h, h, n + 1)
    pos = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    half = h / n if n else 0.0
    return pos, np.full(len(z), r), r - math.sqrt(max(r * r - half * half, 0.0))


def _grid(lo, hi, step):
    axes = [
        np.linspace(a, b, max(2, math.ceil((b - a) / step) + 1))
        for a, b in zip(lo, hi, strict=True)
    ]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _rect(corner, u, v, e):
    """Grid samples of the parallelogram ``corner + s u + t v`` at spacing <= ``e``."""
    nu = max(1, math.ceil(np.linalg.norm(u) / e))
    nv = max(1, math.ceil(np.linalg.norm(v) / e))
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    return corner + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v


def _box_shape(size, delta):
    a = np.asarray(size, np.float64)
    e = delta * math.sqrt(2.0)  # a square grid of side e has covering radius e / sqrt(2)
    faces = []
    for k in range(3):
        i, j = [x for x in range(3) if x != k]
        for s in (-1.0, 1.0):
            c = -a.copy()
            c[k] = s * a[k]
            u, v = np.zeros(3), np.zeros(3)
            u[i], v[j] = 2 * a[i], 2 * a[j]
            faces.append(_rect(c, u, v, e))

    def depth(x):
        return np.min(a - np.abs(x), axis=-1)

    return depth, np.concatenate(faces), -a, a


def _cylinder_shape(size, delta):
    r, h = float(size[0]), float(size[1])
    e = delta * math.sqrt(2.0)
    n_a = max(8, math.ceil(2 * math.pi * r / e))
    ang = 2 * math.pi * np.arange(n_a) / n_a
    z = np.linspace(-h, h, max(2, math.ceil(2 * h / e) + 1))
    side = np.stack(
        [
            np.repeat(r * np.cos(ang)[None], len(z), 0).ravel(),
            np.repeat(r * np.sin(ang)[None], len(z), 0).ravel(),
            np.repeat(z[:, None], n_a, 1).ravel(),
        ],
        axis=1,
    )
    disk = _rect(np.array([-r, -r, 0.0]), np.array([2 * r, 0, 0]), np.array([0, 2 * r, 0]), e)
    disk = disk[np.linalg.norm(disk[:, :2], axis=1) <= r]
    caps = [disk + [0, 0, h], disk - [0, 0, h]]

    def depth(x):
        return np.minimum(r - np.linalg.norm(x[:, :2], axis=1), h - np.abs(x[:, 2]))

    lo = np.array([-r, -r, -h])
    return depth, np.concatenate([side, *caps]), lo, -lo


def _hull_depth(points):
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    eq = hull.equations  # n . x + d <= 0 inside, |n| = 1

    def depth(x):
        out = np.empty(len(x))
        for k in range(0, len(x), 2048):
            out[k : k + 2048] = -np.max(x[k : k + 2048] @ eq[:, :3].T + eq[:, 3], axis=1)
        return out

    return depth, hull


def _mesh_shape(vertices, delta):
    depth, hull = _hull_depth(vertices)
    samples = [hull.points[hull.vertices]]
    for tri in hull.simplices:
        p = hull.points[tri]
        longest = max(np.linalg.norm(p[i] - p[(i + 1) % 3]) for i in range(3))
        k = max(1, math.ceil(longest / (delta * math.sqrt(3.0))))
        ij = [(i, j) for i in range(k + 1) for j in range(k + 1 - i)]
        w = np.array([(i / k, j / k, 1 - (i + j) / k) for i, j in ij])
        samples.append(w @ p)
    pts = hull.points
    return depth, np.concatenate(samples), pts.min(0), pts.max(0)


def _ellipsoid_shape(size, delta):
    a = np.asarray(size, np.float64)

    def surface(n_t):
        t = np.linspace(0, math.pi, n_t + 1)
        p = np.linspace(0, 2 * math.pi, 2 * n_t, endpoint=False)
        tt, pp = np.meshgrid(t, p, indexing="ij")
        pts = np.stack(
            [a[0] * np.sin(tt) * np.cos(pp), a[1] * np.sin(tt) * np.sin(pp), a[2] * np.cos(tt)],
            -1,
        ).reshape(-1, 3)
        return np.unique(np.round(pts, 12), axis=0)

    # The depth of the hull of 24 x 48 surface points (inside the ellipsoid: a lower bound);
    # the sag is measured on a finer sampling (geodesic spacing <= delta / 2 per direction).
    depth, _ = _hull_depth(surface(24))
    return depth, surface(max(8, math.ceil(math.pi * a.max() / (0.5 * delta)))), -a, a


def _ranges(indptr, rows):
    """Concatenated ``arange(indptr[r], indptr[r + 1])`` over ``rows``."""
    starts, ends = indptr[rows], indptr[rows + 1]
    lens = ends - starts
    if lens.sum() == 0:
        return np.zeros(0, np.int64)
    offsets = np.repeat(starts - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
    return np.arange(lens.sum()) + offsets


def _greedy(cand, rad, samples, uncovered, reach):
    """Greedy set cover: indices of the candidate spheres chosen to reach the ``uncovered``
    samples (updated in place) within ``reach``; stops when no candidate reaches one more."""
    from scipy import sparse
    from scipy.spatial import cKDTree

    todo = np.nonzero(uncovered)[0]
    hits = cKDTree(samples[todo]).query_ball_point(cand, rad + reach)
    rows = np.repeat(np.arange(len(cand)), [len(h) for h in hits])
    cols = np.concatenate([np.asarray(h, np.int64) for h in hits] + [np.zeros(0, np.int64)])
    by_sample = sparse.csc_matrix(
        (np.ones(len(rows), np.int8), (rows, cols)), shape=(len(cand), len(todo))
    )
    by_cand = by_sample.tocsr()
    counts = np.bincount(rows, minlength=len(cand))
    left = np.ones(len(todo), bool)
    chosen = []
    while len(counts) and counts.max() > 0:
        c = int(np.argmax(counts))
        chosen.append(c)
        mine = by_cand.indices[by_cand.indptr[c] : by_cand.indptr[c + 1]]
        new = mine[left[mine]]
        left[new] = False
        lost = by_sample.indices[_ranges(by_sample.indptr, new)]
        counts -= np.bincount(lost, minlength=len(cand))
    uncovered[todo[~left]] = False
    return chosen


def _undominated(lo, hi, step, depth):
    """Grid points (spacing <= ``step`` over ``[lo, hi]``) and their depths, less those whose
    maximal inscribed sphere lies inside a grid neighbour's (``d' - d >= |offset|``): they
    can never reach a surface sample that the neighbour does not."""
    axes = [
        np.linspace(a, b, max(2, math.ceil((b - a) / step) + 1))
        for a, b in zip(lo, hi, strict=True)
    ]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    d = depth(pts.reshape(-1, 3)).reshape(pts.shape[:3])
    h = np.array([a[1] - a[0] for a in axes])
    pad = np.pad(d, 1, constant_values=-np.inf)
    dominated = np.zeros(d.shape, bool)
    n = d.shape
    for o in np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3):
        if not o.any():
            continue
        nb = pad[1 + o[0] : 1 + o[0] + n[0], 1 + o[1] : 1 + o[1] + n[1], 1 + o[2] : 1 + o[2] + n[2]]
        dominated |= nb - d >= np.linalg.norm(o * h) * (1 - 1e-9)
    keep = ~dominated
    return pts[keep], d[keep]


def _lattice_near(points, lo, hi, step, radius):
    """Points of the lattice ``lo + step * k`` inside ``[lo, hi]`` in the cells (of side
    ``radius``) that hold one of ``points`` or touch such a cell."""
    cell = np.unique(np.floor((points - lo) / radius).astype(np.int64), axis=0)
    shifts = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    cell = np.unique((cell[:, None] + shifts[None]).reshape(-1, 3), axis=0)
    n = max(1, math.ceil(radius / step))
    local = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    k = np.unique(
        np.floor(((cell[:, None] * radius) + local[None] * step) / step)
        .astype(np.int64)
        .reshape(-1, 3),
        axis=0,
    )
    p = lo + k * step
    return p[np.all((p >= lo - 1e-12) & (p <= hi + 1e-12), axis=1)]


def _cover(depth, samples, lo, hi, sag):
    """Cover the surface ``samples`` by maximal inscribed spheres (radius = the centre's
    depth) on a grid, greedily, until every sample is within ``_REACH * sag`` of the union.
    Round 1 uses centres of depth >= 0.9 sag on a grid of spacing sag (enough at a box's
    edges and corners); samples left uncovered (sharper edges of a mesh) get up to three more
    rounds of candidates near them (:func:`_lattice_near`), each of a third of the depth and
    spacing."""
    inradius = float(np.max(depth(_grid(lo, hi, 0.1 * float(np.min(hi - lo))))))
    r_min = min(0.9 * sag, 0.95 * inradius)
    step = max(min(sag, inradius), 1e-5)
    reach = _REACH * sag
    uncovered = np.ones(len(samples), bool)
    pos, rad = [], []
    cand, d = _undominated(lo, hi, step, depth)
    for k in range(4):
        d = d if k == 0 else depth(cand)
        keep = d >= r_min
        cand, d = cand[keep], d[keep]
        if len(cand):
            chosen = _greedy(cand, d, samples, uncovered, reach)
            pos.append(cand[chosen])
            rad.append(d[chosen])
        if not uncovered.any():
            break
        r_min, step = r_min / 3.0, step / 3.0
        cand = _lattice_near(samples[uncovered], lo, hi, step, r_min + reach + step)
    if not pos or not sum(len(r) for r in rad):
        d = depth(_grid(lo, hi, step))
        return _grid(lo, hi, step)[np.argmax(d)][None], np.array([max(float(d.max()), 1e-6)])
    return np.concatenate(pos), np.concatenate(rad)


def _max_gap(samples, pos, rad) -> float:
    """The largest distance of a sample to the union of spheres (exact): upper bounds from
    the 16 nearest centres first, then exact distances in decreasing order of the bound
    until no remaining bound can beat the largest exact value."""
    from scipy.spatial import cKDTree

    k = min(16, len(rad))
    dist, idx = cKDTree(pos).query(samples, k=k)
    dist, idx = dist.reshape(len(samples), k), idx.reshape(len(samples), k)
    bound = np.min(dist - rad[idx], axis=1)
    order = np.argsort(-bound)
    best = 0.0
    for c in range(0, len(order), 2048):
        rows = order[c : c + 2048]
        if bound[rows[0]] <= best:
            break
        full = np.linalg.norm(samples[rows, None] - pos[None], axis=-1) - rad[None]
        best = max(best, float(full.min(axis=1).max()))
    return best


def geom_spheres(model, g: int, sag: float):
    """Spheres ``(pos (k, 3), radius (k,))`` in the geom frame and the geom's sag bound."""
    t, size = model.geom_type[g], model.geom_size[g]
    delta = _DELTA * sag
    if t == _GT.mjGEOM_SPHERE:
        return np.zeros((1, 3)), np.array([size[0]]), 0.0
    if t == _GT.mjGEOM_CAPSULE:
        return _capsule(float(size[0]), float(size[1]), sag)
    if t == _GT.mjGEOM_BOX:
        depth, samples, lo, hi = _box_shape(size, delta)
    elif t == _GT.mjGEOM_CYLINDER:
        depth, samples, lo, hi = _cylinder_shape(size, delta)
    elif t == _GT.mjGEOM_ELLIPSOID:
        depth, samples, lo, hi = _ellipsoid_shape(size, delta)
        delta = 0.5 * delta  # the ellipsoid's samples are twice as fine
    elif t == _GT.mjGEOM_MESH:
        m = model.geom_dataid[g]
        verts = model.mesh_vert[
            model.mesh_vertadr[m] : model.mesh_vertadr[m] + model.mesh_vertnum[m]
        ]
        depth, samples, lo, hi = _mesh_shape(np.asarray(verts, np.float64), delta)
    else:
        name = model.geom(g).name or f"#{g}"
        kind = _GT(t).name.removeprefix("mjGEOM_").lower()
        raise ValueError(f"hand.mjcf: geom {name!r} is a {kind} (not supported in a hand)")
    pos, rad = _cover(depth, samples, lo, hi, sag)
    return pos, rad, _max_gap(samples, pos, rad) + delta


def _spheres(model, bodies: list[int], sag: float):
    local = {b: i for i, b in enumerate(bodies)}
    body, pos, rad, geom, gids, gsag = [], [], [], [], [], []
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        if b not in local or not (model.geom_contype[g] | model.geom_conaffinity[g]):
            continue
        p, r, s = geom_spheres(model, g, sag)
        rot = kinematics.quat_to_mat(model.geom_quat[g])
        body += [local[b]] * len(r)
        pos.append(model.geom_pos[g] + p @ rot.T)
        rad.append(r)
        geom += [g] * len(r)
        gids.append(g)
        gsag.append(s)
    if not gids:
        raise ValueError("hand.mjcf: the hand has no collision geom (contype | conaffinity != 0)")
    spheres = Spheres(
        body=np.asarray(body, np.int64),
        pos=np.concatenate(pos),
        radius=np.concatenate(rad),
        geom=np.asarray(geom, np.int64),
    )
    return spheres, np.asarray(gids, np.int64), np.asarray(gsag)


# --------------------------------------------------------------------------------------------
# from_mjcf
# --------------------------------------------------------------------------------------------


def check(spec: HandSpec | str | Path, **fields) -> hand.HandDesign:
    """Check a hand (arguments as :func:`from_mjcf`) without building its spheres (fast) and
    return its design; raise ``ValueError`` naming the field and the value (``hand.contacts:
    no site matches 'contact*' in my_hand.xml``)."""
    return _read(_spec(spec, fields))[4]


def collision_matrix(spec: HandSpec | str | Path, **fields) -> self_collision.Matrix:
    """The hand's self-collision matrix (arguments as :func:`from_mjcf`; without building its
    spheres, fast); raises as :func:`check`, and for a hand with no legal posture or colliding
    at its initial posture (:func:`atr_jax.model.self_collision.refuse`)."""
    return _read(_spec(spec, fields))[8]


def _spec(spec, fields) -> HandSpec:
    if not isinstance(spec, HandSpec):
        return HandSpec(spec, **fields)
    return dataclasses.replace(spec, **fields) if fields else spec


def _read(spec: HandSpec):
    if not (
        isinstance(spec.sag, float | int)
        and not isinstance(spec.sag, bool)
        and math.isfinite(spec.sag)
        and MIN_SAG <= spec.sag <= MAX_SAG
    ):
        raise ValueError(
            f"hand.sag: must be a length in [{MIN_SAG}, {MAX_SAG}] m (the legality spheres' "
            f"sag; finer needs too many spheres), got {spec.sag!r}"
        )
    approach = _approach(spec.approach)
    model = _load(spec.mjcf)
    root = _palm(model, spec.palm)
    bodies = _subtree(model, root)
    joints = _joints(model, bodies, root)
    _couplings(model, joints, bodies)
    design = _design(model, joints, spec.keyframe, spec.mjcf)
    sites = _contacts(model, spec.contacts, bodies, spec.mjcf)
    close = _close(design.names, spec.close)
    matrix = _matrix(model, bodies, joints, design, spec)
    return model, root, bodies, joints, design, sites, close, approach, matrix


def _matrix(model, bodies, joints, design, spec: HandSpec) -> self_collision.Matrix:
    """The self-collision matrix at the design's ranges and initial posture; refuses a hand
    with no legal posture or colliding at its initial posture (``ValueError``)."""
    for field, least in (("collision_samples", 1), ("collision_seed", 0)):
        v = getattr(spec, field)
        if not isinstance(v, int) or isinstance(v, bool) or v < least:
            raise ValueError(f"hand.{field}: expected an integer >= {least}, got {v!r}")
    if spec.keyframe is None:
        qpos = np.array(model.qpos0, np.float64)
        field, what = "hand.mjcf", "qpos0, the joints' ref"
    else:
        qpos = np.array(model.key_qpos[model.key(spec.keyframe).id], np.float64)
        field, what = "hand.keyframe", f"keyframe {spec.keyframe!r}"
    adr = np.asarray(model.jnt_qposadr[joints], np.int64)
    qpos[adr] = np.asarray(design.init, np.float64)
    matrix = self_collision.build(
        model,
        bodies,
        adr,
        (np.asarray(design.lower, np.float64), np.asarray(design.upper, np.float64)),
        qpos,
        samples=(spec.collision_samples, spec.collision_seed),
        overrides=(spec.drop_pairs, spec.keep_pairs),
    )
    self_collision.refuse(matrix, field, what)
    self_collision.warn_dropped(matrix, Path(spec.mjcf).name)
    return matrix


def from_mjcf(spec: HandSpec | str | Path, **fields) -> MjcfHand:
    """Read a hand from MJCF: ``from_mjcf(HandSpec(...))`` or ``from_mjcf(path, palm=...,
    contacts=..., approach=..., close=..., keyframe=...)``. Raises ``ValueError`` naming the
    field and the value for a hand that cannot work (see the module docstring)."""
    spec = _spec(spec, fields)
    model, root, bodies, joints, design, sites, close, approach, matrix = _read(spec)
    local = {b: i for i, b in enumerate(bodies)}
    by_name = {model.body(b).name: i for i, b in enumerate(bodies)}
    spheres, gids, gsag = _spheres(model, bodies, float(spec.sag))
    rots = [kinematics.quat_to_mat(model.site_quat[s]) for s in sites]
    return MjcfHand(
        spec=spec,
        model=model,
        design=design,
        joint_ids=np.asarray(joints, np.int64),
        qpos_adr=np.asarray(model.jnt_qposadr[joints], np.int64),
        dof_adr=np.asarray(model.jnt_dofadr[joints], np.int64),
        palm=model.body(root).name,
        palm_id=root,
        body_names=tuple(model.body(b).name for b in bodies),
        body_ids=np.asarray(bodies, np.int64),
        site_names=tuple(model.site(s).name for s in sites),
        site_body=np.asarray([local[int(model.site_bodyid[s])] for s in sites], np.int64),
        site_pos=np.asarray([model.site_pos[s] for s in sites], np.float64),
        site_normal=np.asarray([r[:, 2] for r in rots], np.float64),
        close_velocity=close,
        approach=approach,
        spheres=spheres,
        geom_ids=gids,
        geom_sag=gsag,
        max_sag=float(gsag.max()),
        self_pairs=np.asarray(
            [(by_name[a], by_name[b]) for a, b in matrix.tested], np.int64
        ).reshape(-1, 2),
        collision=matrix,
    )


__all__ = [
    "DEFAULT_SAG",
    "HandSpec",
    "MjcfHand",
    "Spheres",
    "check",
    "collision_matrix",
    "geom_spheres",
    "from_mjcf",
    "spec_from_table",
]
