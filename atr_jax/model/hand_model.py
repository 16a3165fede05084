"""The hand an ATR run designs: :class:`HandModel`, for the paper's hand and MJCF hands.

The hand an ATR run designs: one :class:`HandModel` for the paper's hand and for a user's
MJCF hand, so the loop has one code path.

A :class:`HandModel` holds, as numpy and names, everything hand-specific that the planner,
autograsp, the hold test, the reports and the MJCF writer need:

* the original design (joint names, ranges, initial posture) and :meth:`HandModel.spec`, the
  hand alone as a :class:`mujoco.MjSpec` with a design's ranges, its palm a top-level body
  (a free joint for the wrist pose, or welded);
* the virtual contacts (site names), the autograsp facts (closing velocity per joint, approach
  direction in the palm frame);
* the legality geometry (:class:`Layout`): spheres for the penetration test, segment-swept
  spheres ("capsules") and their pairs for self-collision, the paper's palm-cylinder test, and
  the autograsp's links (one contact slot each), fingers and the lever bound of each finger;
* the report layout: the DOFs grouped by finger.

:func:`paper` builds the paper's hand: its MJCF from :func:`atr_jax.model.hand.build_hand_spec`, its
facts as the defaults (palm ``palm``, every site a contact, approach +z, proximal flexion at
velocity 1 and distal flexion at 0.5), and its hand-made legality geometry
(:func:`paper_layout`: the spheres and eight finger capsules the paper preset
was tuned and recorded with). :func:`from_spec` builds a user's hand from a
:class:`~atr_jax.model.mjcf_hand.HandSpec` through :func:`atr_jax.model.mjcf_hand.from_mjcf`; its
legality geometry is derived from the MJCF's collision geoms:

* **penetration**: ``from_mjcf``'s inscribed spheres (sag bound ``max_sag``, see
  :mod:`atr_jax.model.mjcf_hand`);
* **self-collision**: per collision geom, capsule and sphere geoms exactly (as a segment plus a
  radius); boxes, cylinders, ellipsoids and meshes as their inscribed spheres at a coarser sag,
  ``SELF_SAG_FACTOR`` times the hand's ``sag`` (so the pair count stays small; inscribed, so
  self-collision is never reported where the true geoms are apart). Pairs: every primitive pair
  of the tested body pairs of the self-collision matrix (:mod:`atr_jax.model.self_collision`: bodies
  not welded together, not parent and child, not excluded, not always in contact), the palm
  included, whose geoms pass MuJoCo's ``contype``/``conaffinity`` test. The paper hand's separate palm-cylinder test is not used.
* **links and fingers**: every body below the palm with collision geometry is a link (a
  contact slot, stopped on contact during closing); a finger is the subtree of one child of
  the palm. A link's joints are the hand joints on it and its ancestors below the palm.
* **lever**: a bound on how fast any point of a finger moves per unit of closing time, from
  the kinematic tree: for each link, the sum over its closing joints of ``|v_j|`` times the
  distance bound from joint ``j``'s anchor to the link's geometry (``|v_j|`` for a slide
  joint). Autograsp uses it for a safe closing step and its bisection tolerance.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import warnings
from pathlib import Path

import mujoco
import numpy as np

from atr_jax.model import hand, kinematics, mjcf_hand, self_collision
from atr_jax.util.fileio import atomic_write

SELF_SAG_FACTOR = 4.0  # self-collision spheres: sag = this x the hand's sag
PAPER_PROXIMAL_VELOCITY = 1.0  # the paper hand's closing velocities (GraspIt's autograsp:
PAPER_DISTAL_VELOCITY = 0.5  # distal joints at 50 % of the proximal, GRASPIT.md section 3)
PAPER_APPROACH = np.array([0.0, 0.0, 1.0])  # the paper hand approaches along its palm +z
N_PALM_SECTORS = 4  # palm contact slots: quadrants about the palm origin
ASSETS = "assets"  # a run folder's copies of an MJCF hand's asset files (portable_assets)


@dataclasses.dataclass(frozen=True, eq=False)
class Layout:
    """A hand's legality and autograsp geometry in body-local frames (numpy; see the module
    docstring). Bodies are named; :mod:`atr_jax.model.scene` maps them to kinematic indices.

    Attributes:
      sphere_body, sphere_pos, sphere_radius: ``(P,)`` names, ``(P, 3)``, ``(P,)``: the
        penetration spheres.
      capsule_body, capsule_a, capsule_b, capsule_radius: ``(C,)``, ``(C, 3)`` x 2, ``(C,)``:
        segment-swept spheres for self-collision (``a == b``: a sphere).
      capsule_pairs: ``(K,)`` index pairs ``(i, j)``, ``i < j``, tested against each other.
      distal_spheres: spheres tested against the palm cylinder (the paper hand; else empty).
      palm_radius, palm_thickness: the paper hand's palm cylinder (0 when unused).
      links: ``(L,)`` the link bodies (one contact slot each, in this order).
      link_finger: ``(L,)`` finger index of each link.
      joint_finger: ``(n,)`` finger index of each joint (-1: a joint of no finger).
      link_joints: ``(L, n)`` bool: joint ``j`` moves link ``l``.
      lever: ``(F,)`` per finger, the point-speed bound per unit closing time (m).
      palm_sector: ``(P,)`` palm contact slot of each sphere (-1: not on the palm).
      max_sag: the penetration spheres' sag bound (m).
    """

    sphere_body: tuple[str, ...]
    sphere_pos: np.ndarray
    sphere_radius: np.ndarray
    capsule_body: tuple[str, ...]
    capsule_a: np.ndarray
    capsule_b: np.ndarray
    capsule_radius: np.ndarray
    capsule_pairs: tuple[tuple[int, int], ...]
    distal_spheres: tuple[int, ...]
    palm_radius: float
    palm_thickness: float
    links: tuple[str, ...]
    link_finger: tuple[int, ...]
    joint_finger: tuple[int, ...]
    link_joints: np.ndarray
    lever: np.ndarray
    palm_sector: tuple[int, ...]
    max_sag: float

    @property
    def n_fingers(self) -> int:
        return len(self.lever)


@dataclasses.dataclass(frozen=True, eq=False)
class HandModel:
    """The hand of an ATR run (see the module docstring).

    Attributes:
      name: a short label (``"paper"`` or the MJCF's model name).
      design: the original design (joint ranges, initial posture; ``names`` = DOF names).
      palm: the palm body's name.
      sites: the contact sites' names (``None``: every site of the palm's subtree).
      close_velocity: ``(n,)`` autograsp's closing velocity per joint (0: holds still).
      approach: ``(3,)`` unit approach direction in the palm frame.
      layout: the legality geometry (:class:`Layout`).
      groups: ``(label, DOF indices)`` per finger, for tables and figures.
      source: the :class:`~atr_jax.model.mjcf_hand.MjcfHand` it was read from (``None``: the paper
        hand, built by :func:`atr_jax.model.hand.build_hand_spec`).
      geometry: the paper hand's :class:`~atr_jax.model.hand.HandGeometry` (``None`` for MJCF).
    """

    name: str
    design: hand.HandDesign
    palm: str
    sites: tuple[str, ...] | None
    close_velocity: np.ndarray
    approach: np.ndarray
    layout: Layout
    groups: tuple[tuple[str, tuple[int, ...]], ...]
    source: mjcf_hand.MjcfHand | None = None
    geometry: hand.HandGeometry | None = None

    @property
    def dof_names(self) -> tuple[str, ...]:
        return self.design.names

    @property
    def n_dof(self) -> int:
        return len(self.design.names)

    @property
    def is_paper(self) -> bool:
        return self.source is None

    def spec(
        self,
        design: hand.HandDesign | None = None,
        *,
        free_wrist: bool = True,
        name: str | None = None,
    ) -> mujoco.MjSpec:
        """The hand alone as an :class:`mujoco.MjSpec`: ``design``'s ranges (a locked DOF
        gets ``+-LOCK_EPS`` about its value), the palm a top-level body at the origin with a
        free joint ``wrist`` (``free_wrist``) or welded to the world, a keyframe ``init``
        holding ``design.init``, no actuators. Its hand geoms collide with the world's
        (:data:`atr_jax.model.hand.HAND_CONTYPE`), not with each other (self-collision is the
        planner's own test)."""
        design = self.design if design is None else design
        if self.source is None:
            return hand.build_hand_spec(
                design, self.geometry, free_wrist=free_wrist, name=name or "atr_hand"
            )
        return _standalone(self.source, design, free_wrist, name)

    def describe(self) -> dict:
        """The report's ``hand``: name, MJCF path (``None``: the paper hand), DOF names,
        finger groups and, for an MJCF hand, its self-collision matrix
        (:meth:`atr_jax.model.self_collision.Matrix.to_dict`)."""
        out = {
            "name": self.name,
            "mjcf": None if self.source is None else str(self.source.spec.mjcf),
            "dof_names": list(self.dof_names),
            "groups": [[label, list(idx)] for label, idx in self.groups],
            "max_sag_m": float(self.layout.max_sag),
        }
        if self.source is not None:
            out["self_collision"] = self.source.collision.to_dict()
        return out


# --------------------------------------------------------------------------------------------
# The paper hand
# --------------------------------------------------------------------------------------------


def paper_layout(geometry: hand.HandGeometry | None = None) -> Layout:
    """The paper hand's hand-made legality geometry (the same shapes as its MJX geoms).

    Penetration spheres: on each finger link, spheres of the capsule radius along the capsule
    axis at spacing <= ``sphere_spacing``; on the palm, spheres of radius
    ``palm_thickness / 2`` on the palm mid-plane, on rings of spacing <= ``1.5 *
    sphere_spacing`` inside the inscribed circle, so the union stays inside the palm prism.
    Self-collision: the eight finger-link capsules, paired across fingers; one link (contact
    slot) per capsule; the float32 lever bound of each finger.
    """
    g = (hand.HandGeometry() if geometry is None else geometry).validate()
    bodies, pos, rad, distal = [], [], [], []
    sag = 0.0
    r_palm = 0.5 * g.palm_thickness
    r_in = g.palm_radius * math.cos(math.pi / g.palm_sides) - r_palm
    ring_step = 1.5 * g.sphere_spacing
    n_rings = max(1, math.ceil(r_in / ring_step))
    bodies.append("palm")
    pos.append([0.0, 0.0, -r_palm])
    rad.append(r_palm)
    for k in range(1, n_rings + 1):
        rr = r_in * k / n_rings
        n = max(6, math.ceil(2 * math.pi * rr / ring_step))
        for a in 2 * np.pi * (np.arange(n) + 0.5 * (k % 2)) / n:
            bodies.append("palm")
            pos.append([rr * math.cos(a), rr * math.sin(a), -r_palm])
            rad.append(r_palm)
        step = max(2 * math.pi * rr / n, r_in / n_rings)
        sag = max(sag, r_palm - math.sqrt(max(r_palm**2 - (0.5 * step) ** 2, 0.0)))
    cap_body, cap_a, cap_b, cap_r, cap_f = [], [], [], [], []
    for fi, f in enumerate(hand.FINGERS):
        for link, length in zip(hand.LINKS, (g.proximal_length, g.distal_length), strict=True):
            body = f"{f}/{link}_twist"
            n = max(2, math.ceil(length / g.sphere_spacing) + 1)
            for x in np.linspace(0.0, length, n):
                if link == "distal":
                    distal.append(len(bodies))
                bodies.append(body)
                pos.append([x, 0.0, 0.0])
                rad.append(g.link_radius)
            step = length / (n - 1)
            sag = max(sag, g.link_radius - math.sqrt(g.link_radius**2 - (0.5 * step) ** 2))
            cap_body.append(body)
            cap_a.append([0.0, 0.0, 0.0])
            cap_b.append([length, 0.0, 0.0])
            cap_r.append(g.link_radius)
            cap_f.append(fi)
    n = hand.N_DOF
    links = tuple(cap_body)  # one link per finger capsule: proximal, distal per finger
    link_joints = np.zeros((len(links), n), bool)
    for k, body in enumerate(links):
        f = cap_f[k]
        last = hand.JOINTS.index(body.split("/")[1])  # the link's own (twist) joint
        link_joints[k, 6 * f : 6 * f + last + 1] = True
    pairs = tuple(
        (i, j) for i in range(len(links)) for j in range(i + 1, len(links)) if cap_f[i] != cap_f[j]
    )
    capsule_b = np.asarray(cap_b, np.float64)
    capsule_radius = np.asarray(cap_r, np.float64)
    sphere_pos = np.asarray(pos, np.float64)
    # Lever: the distal link's bound (proximal lever arm + distal arm x velocity ratio).
    # In float32 as the kernels had it (x 0.5 is exact, so a fused multiply-add rounds alike).
    cb, r = capsule_b[:, 0].astype(np.float32), capsule_radius.astype(np.float32)
    prox_arm = cb[0::2] + cb[1::2] + r[0::2]
    lever = prox_arm + (cb[1::2] + r[1::2]) * np.float32(PAPER_DISTAL_VELOCITY)
    on_palm = np.array([b == "palm" for b in bodies])
    return Layout(
        sphere_body=tuple(bodies),
        sphere_pos=sphere_pos,
        sphere_radius=np.asarray(rad, np.float64),
        capsule_body=links,
        capsule_a=np.asarray(cap_a, np.float64),
        capsule_b=capsule_b,
        capsule_radius=capsule_radius,
        capsule_pairs=pairs,
        distal_spheres=tuple(distal),
        palm_radius=float(g.palm_radius),
        palm_thickness=float(g.palm_thickness),
        links=links,
        link_finger=tuple(cap_f),
        joint_finger=tuple(k // 6 for k in range(n)),
        link_joints=link_joints,
        lever=lever,
        palm_sector=_sectors(sphere_pos, PAPER_APPROACH, on_palm),
        max_sag=float(sag),
    )


@functools.cache
def paper(geometry: hand.HandGeometry | None = None) -> HandModel:
    """The paper's 24-DOF hand (see the module docstring)."""
    g = (hand.HandGeometry() if geometry is None else geometry).validate()
    n = hand.N_DOF
    vel = np.zeros(n)
    vel[list(hand.PROXIMAL_FLEXION)] = PAPER_PROXIMAL_VELOCITY
    vel[list(hand.DISTAL_FLEXION)] = PAPER_DISTAL_VELOCITY
    layout = paper_layout(g)
    labels = ("LEFT", "MIDDLE", "RIGHT", "OPPOSING")
    return HandModel(
        name="paper",
        design=hand.paper_hand(),
        palm="palm",
        sites=None,
        close_velocity=vel,
        approach=PAPER_APPROACH.copy(),
        layout=layout,
        groups=tuple((lab, tuple(range(6 * f, 6 * f + 6))) for f, lab in enumerate(labels)),
        geometry=g,
    )


# --------------------------------------------------------------------------------------------
# A hand read from MJCF
# --------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def _from_spec_cached(spec: mjcf_hand.HandSpec, mtime: float) -> HandModel:
    del mtime  # part of the cache key: an edited file is read again
    return _build(mjcf_hand.from_mjcf(spec))


def from_spec(spec: mjcf_hand.HandSpec) -> HandModel:
    """The :class:`HandModel` of a user's hand (cached per spec and file modification time).
    Raises ``ValueError`` naming the field and the value for a hand that cannot work."""
    path = Path(spec.mjcf)
    mtime = path.stat().st_mtime if path.is_file() else 0.0
    return _from_spec_cached(spec, mtime)


def load(spec: mjcf_hand.HandSpec | None) -> HandModel:
    """``from_spec(spec)``, or the paper hand for ``None``."""
    return paper() if spec is None else from_spec(spec)


def _build(mh: mjcf_hand.MjcfHand) -> HandModel:
    model, bodies = mh.model, [int(b) for b in mh.body_ids]
    local = {b: i for i, b in enumerate(bodies)}
    names = mh.body_names
    parent = [-1] + [local[int(model.body_parentid[b])] for b in bodies[1:]]
    top = [_top(parent, i) for i in range(len(bodies))]  # the palm child above each body
    joint_body = [local[int(model.jnt_bodyid[j])] for j in mh.joint_ids]
    # Self-collision primitives: capsules and spheres exactly, other geoms as coarse spheres.
    cap_body, cap_a, cap_b, cap_r, cap_geom = [], [], [], [], []
    self_sag = SELF_SAG_FACTOR * float(mh.spec.sag)
    for g in mh.geom_ids:
        b = local[int(model.geom_bodyid[g])]
        rot = kinematics.quat_to_mat(model.geom_quat[g])
        centre, size, kind = model.geom_pos[g], model.geom_size[g], model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            half = rot[:, 2] * size[1]
            a, c, r = [centre - half], [centre + half], [size[0]]
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            a, c, r = [centre], [centre], [size[0]]
        else:
            p, rad, _ = mjcf_hand.geom_spheres(model, int(g), self_sag)
            a = list(centre + p @ rot.T)
            c, r = a, list(rad)
        cap_body += [names[b]] * len(r)
        cap_geom += [int(g)] * len(r)
        cap_a += a
        cap_b += c
        cap_r += r
    body_of = [names.index(n) for n in cap_body]
    self_pairs = {tuple(sorted(map(int, p))) for p in mh.self_pairs}
    pairs = tuple(
        (i, j)
        for i in range(len(body_of))
        for j in range(i + 1, len(body_of))
        if tuple(sorted((body_of[i], body_of[j]))) in self_pairs
        and self_collision.geoms_collide(model, cap_geom[i], cap_geom[j])
    )
    # Links (bodies below the palm with geometry) and fingers (the palm's children).
    with_geom = sorted({int(b) for b in mh.spheres.body} - {0})
    closing = [k for k in range(mh.n_dof) if mh.close_velocity[k] != 0]
    finger_tops = sorted({top[b] for b in with_geom} | {top[joint_body[k]] for k in closing})
    finger = {t: f for f, t in enumerate(finger_tops)}
    link_joints = np.zeros((len(with_geom), mh.n_dof), bool)
    for li, b in enumerate(with_geom):
        chain = set(_ancestors(parent, b))
        for k, jb in enumerate(joint_body):
            link_joints[li, k] = jb in chain
    lever = np.zeros(len(finger_tops))
    caps = (cap_body, cap_a, cap_b, cap_r)
    for li, b in enumerate(with_geom):
        arm = _link_lever(mh, (parent, joint_body), b, link_joints[li], caps)
        lever[finger[top[b]]] = max(lever[finger[top[b]]], arm)
    sph = mh.spheres
    palm_sector = _sectors(sph.pos, mh.approach, sph.body == 0)
    groups = {}
    for k in range(mh.n_dof):
        groups.setdefault(names[top[joint_body[k]]], []).append(k)
    layout = Layout(
        sphere_body=tuple(names[int(b)] for b in sph.body),
        sphere_pos=np.asarray(sph.pos, np.float64),
        sphere_radius=np.asarray(sph.radius, np.float64),
        capsule_body=tuple(cap_body),
        capsule_a=np.asarray(cap_a, np.float64).reshape(-1, 3),
        capsule_b=np.asarray(cap_b, np.float64).reshape(-1, 3),
        capsule_radius=np.asarray(cap_r, np.float64),
        capsule_pairs=pairs,
        distal_spheres=(),
        palm_radius=0.0,
        palm_thickness=0.0,
        links=tuple(names[b] for b in with_geom),
        link_finger=tuple(finger[top[b]] for b in with_geom),
        joint_finger=tuple(finger.get(top[jb], -1) for jb in joint_body),
        link_joints=link_joints,
        lever=lever,
        palm_sector=palm_sector,
        max_sag=float(mh.max_sag),
    )
    return HandModel(
        name=model.names[: model.names.index(b"\0")].decode() or Path(mh.spec.mjcf).stem,
        design=mh.design,
        palm=mh.palm,
        sites=mh.site_names,
        close_velocity=np.asarray(mh.close_velocity, np.float64),
        approach=np.asarray(mh.approach, np.float64),
        layout=layout,
        groups=tuple((label, tuple(idx)) for label, idx in groups.items()),
        source=mh,
    )


def _top(parent: list[int], b: int) -> int:
    """The child of the palm (kinematic index 0) above body ``b`` (``b`` itself for a child;
    0 for the palm)."""
    while b > 0 and parent[b] > 0:
        b = parent[b]
    return b


def _ancestors(parent: list[int], b: int) -> list[int]:
    out = []
    while b > 0:
        out.append(b)
        b = parent[b]
    return out


def _link_lever(mh, tree, b, moved_by, caps) -> float:
    """Point-speed bound of link ``b`` per unit closing time (see the module docstring);
    ``tree``: ``(parent, joint_body)`` kinematic indices; ``caps``: the self-collision
    primitives ``(body, a, b, radius)``."""
    (parent, joint_body), (cap_body, cap_a, cap_b, cap_r) = tree, caps
    model, bodies = mh.model, [int(x) for x in mh.body_ids]
    name = mh.body_names[b]
    sel = mh.spheres.body == b
    reach = np.linalg.norm(mh.spheres.pos[sel], axis=1) + mh.spheres.radius[sel]
    own = [k for k, n in enumerate(cap_body) if n == name]
    ends = [np.linalg.norm(p) + cap_r[k] for k in own for p in (cap_a[k], cap_b[k])]
    extent = float(max([*reach.tolist(), *ends, 0.0]))
    total = 0.0
    for k in np.nonzero(moved_by)[0]:
        v = abs(float(mh.close_velocity[k]))
        if v == 0:
            continue
        if model.jnt_type[mh.joint_ids[k]] == mujoco.mjtJoint.mjJNT_SLIDE:
            total += v
            continue
        jb = joint_body[k]
        # distance from the joint's anchor to the link's origin, bounded along the chain
        chain, x = [], b
        while x != jb:
            chain.append(x)
            x = parent[x]
        if chain:
            first = chain[-1]  # the child of the joint's body on the way to b
            arm = float(
                np.linalg.norm(model.body_pos[bodies[first]] - model.jnt_pos[mh.joint_ids[k]])
            )
            arm += sum(float(np.linalg.norm(model.body_pos[bodies[c]])) for c in chain[:-1])
        else:
            arm = float(np.linalg.norm(model.jnt_pos[mh.joint_ids[k]]))
        # every other joint on the way (a later joint of the same body too) rotates about its
        # own anchor, which shifts the frames below it by at most twice the anchor's offset
        path = {jb, *chain}
        arm += sum(
            2.0 * float(np.linalg.norm(model.jnt_pos[mh.joint_ids[i]]))
            for i, body in enumerate(joint_body)
            if body in path and i != k
        )
        total += v * (arm + extent)
    return total


def _sectors(pos: np.ndarray, approach: np.ndarray, on_palm: np.ndarray) -> tuple[int, ...]:
    """Palm contact slot (quadrant about the approach axis) of each sphere; -1 off the palm."""
    a = approach / np.linalg.norm(approach)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = helper - a * (helper @ a)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    ang = np.arctan2(pos @ v, pos @ u) + np.pi
    sector = np.floor(ang / (2 * np.pi / N_PALM_SECTORS)).astype(int) % N_PALM_SECTORS
    return tuple(int(s) if p else -1 for s, p in zip(sector, on_palm, strict=True))


# --------------------------------------------------------------------------------------------
# The hand alone as an MjSpec
# --------------------------------------------------------------------------------------------


def absolute_asset_dirs(spec: mujoco.MjSpec, folder: Path) -> None:
    """Make ``spec``'s ``meshdir`` and ``texturedir`` absolute (they are relative to the MJCF
    file's ``folder``), so that its XML loads from anywhere."""
    for attr in ("meshdir", "texturedir"):
        d = getattr(spec, attr)
        setattr(spec, attr, str((folder / d).resolve()) if d else str(folder.resolve()))


def portable_assets(spec: mujoco.MjSpec, out_dir: Path) -> None:
    """Copy every mesh, height-field and texture file of ``spec`` (its ``meshdir`` /
    ``texturedir`` absolute, as :meth:`HandModel.spec <atr_jax.model.hand_model.HandModel.spec>`
    makes them) into ``out_dir/assets/`` and point ``spec`` at the copies, relatively."""
    dest = Path(out_dir) / ASSETS
    used: dict[str, str] = {}  # copied name -> sha256 of its content
    kinds = (
        (spec.meshes, spec.meshdir),
        (spec.hfields, spec.meshdir),
        (spec.textures, spec.texturedir),
    )
    for items, folder in kinds:
        for item in items:
            if not item.file:
                continue
            src = Path(item.file)
            src = src if src.is_absolute() else Path(folder or spec.modelfiledir) / src
            data = src.read_bytes()
            digest = hashlib.sha256(data).hexdigest()
            name = src.name
            if used.get(name, digest) != digest:  # two files of one name: keep both
                name = f"{digest[:8]}_{src.name}"
            used[name] = digest
            target = dest / name
            if not target.is_file() or hashlib.sha256(target.read_bytes()).hexdigest() != digest:
                atomic_write(target, data)
            item.file = name
    spec.meshdir = spec.texturedir = ASSETS
    spec.modelfiledir = str(Path(out_dir).resolve()) + "/"  # later compiles find the copies


def set_ranges(spec: mujoco.MjSpec, names, lower, upper) -> None:
    """Set the range of each joint of ``names`` to ``[lower, upper]`` (radians or metres,
    float64; a locked DOF, ``upper - lower < 2 LOCK_EPS``, gets ``+-LOCK_EPS`` about its
    midpoint) and make it limited. Hinge ranges are written in the spec's own angle unit (an
    MJCF in degrees keeps degrees). Raises ``ValueError`` naming a joint the spec lacks."""
    scale = 180.0 / np.pi if spec.compiler.degree else 1.0
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    for k, jname in enumerate(names):
        a, b = float(lo[k]), float(hi[k])
        if b - a < 2 * hand.LOCK_EPS:
            mid = 0.5 * (a + b)
            a, b = mid - hand.LOCK_EPS, mid + hand.LOCK_EPS
        joint = spec.joint(jname)
        if joint is None:
            raise ValueError(f"hand.mjcf: joint {jname!r} is not in the MJCF any more")
        s = scale if joint.type == mujoco.mjtJoint.mjJNT_HINGE else 1.0
        joint.range = [a * s, b * s]
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE


def init_qpos(model: mujoco.MjModel, names, values) -> np.ndarray:
    """``model.qpos0`` with the joints of ``names`` at ``values`` (a keyframe's qpos)."""
    qpos = np.array(model.qpos0, np.float64)
    for k, jname in enumerate(names):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, jname)
        qpos[model.jnt_qposadr[j]] = float(values[k])
    return qpos


@functools.lru_cache(maxsize=8)
def _palm_subtree_xml(path: str, palm: str, mtime_ns: int) -> str:
    """The MJCF text of the palm's subtree copied off an arm into a fresh spec (once per
    file version: MuJoCo prints a warning for every such copy)."""
    del mtime_ns  # part of the cache key
    src = mujoco.MjSpec.from_file(path)
    absolute_asset_dirs(src, Path(path).parent)
    spec = mujoco.MjSpec()
    spec.meshdir, spec.texturedir = src.meshdir, src.texturedir
    spec.compiler.degree = src.compiler.degree
    for key in dir(src.option):
        if not key.startswith("_"):
            try:
                setattr(spec.option, key, getattr(src.option, key))
            except (AttributeError, TypeError):
                pass
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        spec.worldbody.add_frame().attach_body(src.body(palm), "", "")
        return spec.to_xml()


def _standalone(mh: mjcf_hand.MjcfHand, design, free_wrist: bool, name: str | None):
    path = Path(mh.spec.mjcf)
    src = mujoco.MjSpec.from_file(str(path))
    absolute_asset_dirs(src, path.parent)
    palm = src.body(mh.palm)
    if palm.parent.name == src.worldbody.name or palm.parent == src.worldbody:
        spec = src
        for body in list(spec.worldbody.bodies):
            if body.name != mh.palm:
                spec.delete(body)
    else:  # the palm sits on an arm: its subtree in a fresh spec, read back from XML
        xml = _palm_subtree_xml(str(path), mh.palm, path.stat().st_mtime_ns)
        spec = mujoco.MjSpec.from_string(xml)
    palm = spec.body(mh.palm)
    for j in list(palm.joints):
        spec.delete(j)
    for kind in ("actuators", "sensors", "keys", "equalities"):
        for item in list(getattr(spec, kind)):
            spec.delete(item)
    palm.pos, palm.quat = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
    if free_wrist:
        palm.add_freejoint(name="wrist")
    if name:
        spec.modelname = name
    set_ranges(spec, design.names, design.lower, design.upper)
    for geom in _subtree_geoms(palm):
        if geom.contype or geom.conaffinity:
            geom.contype, geom.conaffinity = hand.HAND_CONTYPE, hand.HAND_CONAFFINITY
    model = spec.compile()
    qpos = init_qpos(model, design.names, np.asarray(design.init, np.float64))
    spec.add_key(name="init", qpos=qpos.tolist())
    return spec


def _subtree_geoms(body):
    out = list(body.geoms)
    for child in body.bodies:
        out += _subtree_geoms(child)
    return out


__all__ = [
    "HandModel",
    "Layout",
    "paper_layout",
    "N_PALM_SECTORS",
    "SELF_SAG_FACTOR",
    "ASSETS",
    "absolute_asset_dirs",
    "portable_assets",
    "from_spec",
    "init_qpos",
    "load",
    "paper",
    "set_ranges",
]
