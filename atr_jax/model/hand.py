"""The paper's 24-DOF four-finger hand (Hammond et al., Sec. III-A, Table I, Figs. 2-3).

Two objects describe a hand:

* :class:`HandDesign` - a pytree of joint-range arrays (radians) for the 24 DOFs. This is what
  the ATR loop changes; every field is a ``jax.Array`` so designs can be vmapped and swept.
* :class:`HandGeometry` - a frozen dataclass of link dimensions (metres). The paper's Fig. 2
  gives no numbers in its text, so atr-jax uses a human-scale hand (see the field docs).

DOF order (fixed; index ``4 * 0 + ...`` in the docs means ``6 * finger + joint``)::

    fingers: left, middle, right, opposing
    joints:  abduction, base_rotation, proximal_flexion, proximal_twist,
             distal_flexion, distal_twist

so ``names[0] == "left/abduction"``, ``names[6] == "middle/abduction"``,
``names[23] == "opposing/distal_twist"``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

FINGERS: tuple[str, ...] = ("left", "middle", "right", "opposing")
JOINTS: tuple[str, ...] = (
    "abduction",
    "base_rotation",
    "proximal_flexion",
    "proximal_twist",
    "distal_flexion",
    "distal_twist",
)
DOF_NAMES: tuple[str, ...] = tuple(f"{f}/{j}" for f in FINGERS for j in JOINTS)
N_DOF = len(DOF_NAMES)  # 24

# Indices of the joint types, useful for masks: e.g. FLEXION = proximal and distal flexion.
ABDUCTION = tuple(6 * f + 0 for f in range(4))
BASE_ROTATION = tuple(6 * f + 1 for f in range(4))
PROXIMAL_FLEXION = tuple(6 * f + 2 for f in range(4))
PROXIMAL_TWIST = tuple(6 * f + 3 for f in range(4))
DISTAL_FLEXION = tuple(6 * f + 4 for f in range(4))
DISTAL_TWIST = tuple(6 * f + 5 for f in range(4))
FLEXION = tuple(sorted(PROXIMAL_FLEXION + DISTAL_FLEXION))


_ARRAY_FIELDS = ("lower", "upper", "init", "bound_lower", "bound_upper")
_LIMIT_TOL = 1e-6  # rad: float32 rounding of re-centred limits


def _concrete(value) -> bool:
    """A concrete numeric array (not a tracer, abstract value or placeholder)."""
    if isinstance(value, jax.core.Tracer):
        return False
    return isinstance(value, (np.ndarray, jax.Array, np.generic, list, tuple, float, int))


def _dof_name(names, index) -> str:
    i = int(index[-1])
    return f"{names[i]}" if i < len(names) else str(i)


def _check_finite(field: str, a: np.ndarray, names) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        idx = np.unravel_index(int(np.argmax(bad)), a.shape)
        where = ", ".join(str(int(i)) for i in idx)
        raise ValueError(
            f"HandDesign.{field}[{where}] ({_dof_name(names, idx)}): not finite ({a[idx]})"
        )


def _check_ordered(lo_f: str, hi_f: str, lo: np.ndarray, hi: np.ndarray, names) -> None:
    bad = lo > hi + _LIMIT_TOL
    if bad.any():
        idx = np.unravel_index(int(np.argmax(bad)), bad.shape)
        where = ", ".join(str(int(i)) for i in idx)
        raise ValueError(
            f"HandDesign.{lo_f}[{where}] ({_dof_name(names, idx)}): {lo[idx]} > {hi_f} "
            f"{hi[idx]} (inverted limits)"
        )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class HandDesign:
    """Joint ranges of one hand design, all ``(n,)`` arrays in radians (``n = len(names)``:
    24 in :data:`DOF_NAMES` order for the paper hand; a hand read from MJCF by
    :func:`atr_jax.model.mjcf_hand.from_mjcf` has its own joint count and names).

    Attributes:
      lower, upper: joint limits; ``lower == upper`` means the DOF is locked (level 1).
      init: the initial (reference) posture; ``lower <= init <= upper``.
      bound_lower, bound_upper: the limits of the starting design (Table I for the paper hand).
        Demotion re-centres ranges but never leaves these bounds.
      names: DOF names (static metadata, not a leaf); their count is the DOF count.
    """

    lower: jax.Array
    upper: jax.Array
    init: jax.Array
    bound_lower: jax.Array
    bound_upper: jax.Array
    names: tuple[str, ...] = dataclasses.field(default=DOF_NAMES, metadata=dict(static=True))

    def __post_init__(self):
        """Reject a wrong shape, a non-finite value or inverted limits at construction.

        Only concrete arrays are checked: inside ``jit``/``vmap`` (tracers) and in pytree
        plumbing (placeholder leaves) the constructor runs on other objects, which pass. A
        leading batch axis (stacked designs, ``(..., n)``) is allowed; :meth:`validate` also
        checks ``init`` against the limits and requires ``(n,)``, ``n = len(names)``.
        """
        values = [getattr(self, f) for f in _ARRAY_FIELDS]
        if not all(_concrete(v) for v in values):
            return
        arrays = {}
        for field, value in zip(_ARRAY_FIELDS, values, strict=True):
            a = np.asarray(value)
            if not np.issubdtype(a.dtype, np.number):
                return  # not a design of numbers (e.g. a pytree of specs or flags)
            if a.ndim < 1 or a.shape[-1] != len(self.names):
                raise ValueError(
                    f"HandDesign.{field}: expected shape ({len(self.names)},), got {a.shape}"
                )
            arrays[field] = a.astype(np.float64)
        for field, a in arrays.items():
            _check_finite(field, a, self.names)
        for lo_f, hi_f in (("lower", "upper"), ("bound_lower", "bound_upper")):
            _check_ordered(lo_f, hi_f, arrays[lo_f], arrays[hi_f], self.names)

    @property
    def locked(self) -> jax.Array:
        """``(n,)`` bool: DOFs with zero motion range."""
        return self.upper <= self.lower

    @property
    def motion_range(self) -> jax.Array:
        """``(n,)`` motion range in radians."""
        return self.upper - self.lower

    def replace(self, **changes) -> HandDesign:
        return dataclasses.replace(self, **changes)

    def validate(self) -> HandDesign:
        """Check shapes and values eagerly (outside jit); raise ``ValueError`` naming the field."""
        n = len(self.names)
        for field in ("lower", "upper", "init", "bound_lower", "bound_upper"):
            value = np.asarray(getattr(self, field), dtype=np.float64)
            if value.shape != (n,):
                raise ValueError(f"HandDesign.{field}: expected shape ({n},), got {value.shape}")
            bad = ~np.isfinite(value)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(
                    f"HandDesign.{field}[{i}] ({self.names[i]}): not finite ({value[i]})"
                )
        lo, hi, q0 = (np.asarray(getattr(self, f), np.float64) for f in ("lower", "upper", "init"))
        tol = 1e-6
        for i in range(n):
            if lo[i] > hi[i] + tol:
                raise ValueError(
                    f"HandDesign.lower[{i}] ({self.names[i]}): {lo[i]} > upper {hi[i]} (inverted limits)"
                )
            if not lo[i] - tol <= q0[i] <= hi[i] + tol:
                raise ValueError(
                    f"HandDesign.init[{i}] ({self.names[i]}): {q0[i]} outside [{lo[i]}, {hi[i]}]"
                )
        if len(set(self.names)) != n:
            raise ValueError(f"HandDesign.names: not unique: {self.names}")
        return self


def _deg(x) -> np.ndarray:
    return np.deg2rad(np.asarray(x, dtype=np.float64))


# Table I (degrees): (init, min, max) per finger for abduction; the other joints are shared.
TABLE_I_ABDUCTION_DEG = {
    "left": (-45.0, -180.0, 0.0),
    "middle": (0.0, 0.0, 0.0),
    "right": (45.0, 0.0, 180.0),
    "opposing": (180.0, 135.0, 225.0),
}
TABLE_I_JOINTS_DEG = {
    "base_rotation": (0.0, -45.0, 45.0),
    "proximal_flexion": (30.0, 0.0, 130.0),
    "proximal_twist": (0.0, -45.0, 45.0),
    "distal_flexion": (30.0, 0.0, 140.0),
    "distal_twist": (0.0, -45.0, 45.0),
}


def paper_hand(dtype=jnp.float32) -> HandDesign:
    """The fully actuated 24-DOF hand of Table I (middle-finger abduction locked at 0)."""
    init, lo, hi = [], [], []
    for f in FINGERS:
        for j in JOINTS:
            row = TABLE_I_ABDUCTION_DEG[f] if j == "abduction" else TABLE_I_JOINTS_DEG[j]
            init.append(row[0])
            lo.append(row[1])
            hi.append(row[2])
    lo, hi, init = _deg(lo), _deg(hi), _deg(init)
    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return HandDesign(arr(lo), arr(hi), arr(init), arr(lo), arr(hi))


def design_from_arrays(
    lower, upper, init, bound_lower=None, bound_upper=None, names=None
) -> HandDesign:
    """Build and validate a design from array-likes (radians).

    Without ``names`` the design is the paper hand's (24 DOFs, :data:`DOF_NAMES`; missing
    bounds are Table I's). With ``names`` (any count), missing bounds are ``lower``/``upper``.
    """
    if names is None or tuple(names) == DOF_NAMES:
        base = paper_hand()
        b_lo, b_hi, names = base.bound_lower, base.bound_upper, DOF_NAMES
    else:
        b_lo, b_hi, names = lower, upper, tuple(names)
    d = HandDesign(
        jnp.asarray(lower, jnp.float32),
        jnp.asarray(upper, jnp.float32),
        jnp.asarray(init, jnp.float32),
        jnp.asarray(b_lo if bound_lower is None else bound_lower, jnp.float32),
        jnp.asarray(b_hi if bound_upper is None else bound_upper, jnp.float32),
        names=names,
    )
    return d.validate()


__all__ = [
    "DOF_NAMES",
    "FINGERS",
    "JOINTS",
    "N_DOF",
    "HandDesign",
    "paper_hand",
    "design_from_arrays",
    "HandGeometry",
    "build_hand_spec",
    "hand_model",
    "site_layout",
]


# --------------------------------------------------------------------------------------------
# Geometry and the MjSpec builder
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class HandGeometry:
    """Dimensions of the hand (metres). Fig. 2 of the paper has no numbers in its text, so these
    are a human-scale choice: a 90 mm palm disc and 50 + 40 mm fingers 20 mm thick (a human
    index finger is ~95 mm long and ~18 mm wide; a palm ~85 mm wide).

    Frames (palm body frame; the wrist pose is this frame's pose in the object frame):
      * z is the palm normal (the approach direction); the palm *pad* is the face z = 0 and the
        palm solid fills ``-palm_thickness <= z <= 0``, a ``palm_sides``-gon of circumradius
        ``palm_radius``.
      * Finger f sits on the palm rim at angle ``abduction`` about z (0 = +x, where the middle
        finger starts); at zero flexion it points radially outwards, its link axis at
        ``z = -link_radius`` so the link pads (the links' +z faces) are flush with the palm pad.
      * Flexion turns a link about the tangential axis so that positive angles curl it towards
        +z (over the palm); twist turns a link about its own long axis.

    Attributes:
      palm_radius: palm disc circumradius; finger bases sit on a circle of this radius.
      palm_thickness: palm slab thickness.
      palm_sides: polygon sides of the palm prism (a convex mesh: MJX has no cylinder-mesh).
      proximal_length, distal_length: link lengths (joint to joint / joint to tip centre).
      link_radius: capsule radius of both links (finger width = 2 * link_radius).
      palm_sites_radius: radius of the ring of palm virtual contacts (one more sits at the centre).
      n_palm_ring_sites: number of palm virtual contacts on that ring.
      link_site_fractions: positions along each link (fraction of its length) of its pad sites.
      sphere_spacing: spacing of the collision spheres that approximate links and palm for the
        distance-field legality check (see :func:`collision_spheres`).
    """

    palm_radius: float = 0.045
    palm_thickness: float = 0.02
    palm_sides: int = 16
    proximal_length: float = 0.05
    distal_length: float = 0.04
    link_radius: float = 0.01
    palm_sites_radius: float = 0.025
    n_palm_ring_sites: int = 3
    link_site_fractions: tuple[float, ...] = (0.25, 0.55, 0.85)
    sphere_spacing: float = 0.008

    def validate(self) -> HandGeometry:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            if not all(isinstance(x, int | float) and math.isfinite(x) and x > 0 for x in vals):
                raise ValueError(f"HandGeometry.{f.name}: must be positive and finite, got {v!r}")
        if self.palm_sides < 3:
            raise ValueError(f"HandGeometry.palm_sides: need >= 3, got {self.palm_sides}")
        if any(x >= 1.0 for x in self.link_site_fractions):
            raise ValueError(
                f"HandGeometry.link_site_fractions: must be in (0, 1), got {self.link_site_fractions}"
            )
        return self


LINKS = ("proximal", "distal")
# Joint axes in the local frames (see HandGeometry): abduction/base rotation about the palm
# normal, flexion about -y (so +angle lifts +x towards +z), twist about the link axis +x.
_AXES = {
    "abduction": (0.0, 0.0, 1.0),
    "base_rotation": (0.0, 0.0, 1.0),
    "proximal_flexion": (0.0, -1.0, 0.0),
    "proximal_twist": (1.0, 0.0, 0.0),
    "distal_flexion": (0.0, -1.0, 0.0),
    "distal_twist": (1.0, 0.0, 0.0),
}
LOCK_EPS = 1e-6  # MuJoCo needs range[0] < range[1]: a locked DOF gets +-LOCK_EPS around its value.

# contype/conaffinity bits: the hand collides with the object and obstacles, not with itself
# in MuJoCo (self-collision is the planner's own check, energy.py).
HAND_CONTYPE, HAND_CONAFFINITY = 1, 0
WORLD_CONTYPE, WORLD_CONAFFINITY = 0, 1


def palm_polygon(geometry: HandGeometry) -> np.ndarray:
    """``(palm_sides, 2)`` vertices of the palm polygon (x, y), metres."""
    a = 2 * np.pi * (np.arange(geometry.palm_sides) + 0.5) / geometry.palm_sides
    return geometry.palm_radius * np.stack([np.cos(a), np.sin(a)], axis=-1)


def palm_mesh_vertices(geometry: HandGeometry) -> np.ndarray:
    """``(2 * palm_sides, 3)`` vertices of the convex palm prism."""
    p = palm_polygon(geometry)
    top = np.concatenate([p, np.zeros((len(p), 1))], axis=1)
    bot = np.concatenate([p, np.full((len(p), 1), -geometry.palm_thickness)], axis=1)
    return np.concatenate([top, bot], axis=0)


def site_layout(geometry: HandGeometry) -> list[tuple[str, str, np.ndarray]]:
    """Virtual contacts as ``(site name, body name, local position)``; every site's z axis is
    its pad's outward normal (+z of the body frame at zero twist/flexion)."""
    g = geometry
    sites = [("palm/c0", "palm", np.zeros(3))]
    for k in range(g.n_palm_ring_sites):
        a = 2 * np.pi * k / g.n_palm_ring_sites + np.pi / g.n_palm_ring_sites
        pos = np.array([g.palm_sites_radius * np.cos(a), g.palm_sites_radius * np.sin(a), 0.0])
        sites.append((f"palm/c{k + 1}", "palm", pos))
    for f in FINGERS:
        for link, length in zip(LINKS, (g.proximal_length, g.distal_length), strict=True):
            body = f"{f}/{link}_twist"
            for k, frac in enumerate(g.link_site_fractions):
                sites.append(
                    (f"{f}/{link}/c{k}", body, np.array([frac * length, 0, g.link_radius]))
                )
    return sites


def _limits(design: HandDesign, i: int) -> tuple[float, float]:
    lo, hi = float(design.lower[i]), float(design.upper[i])
    if hi - lo < 2 * LOCK_EPS:
        mid = 0.5 * (lo + hi)
        return mid - LOCK_EPS, mid + LOCK_EPS
    return lo, hi


def build_hand_spec(
    design: HandDesign | None = None,
    geometry: HandGeometry | None = None,
    *,
    free_wrist: bool = True,
    name: str = "atr_hand",
) -> mujoco.MjSpec:
    """Build the hand as a :class:`mujoco.MjSpec` (no XML templates).

    The body tree is ``palm`` (free joint: the wrist pose) then, per finger,
    ``{f}/abduction -> {f}/base_rotation -> {f}/proximal_flexion -> {f}/proximal_twist ->
    {f}/distal_flexion -> {f}/distal_twist``, one hinge per body, named like the DOF, in DOF
    order (so ``qpos[7:]`` is the 24-vector in :data:`DOF_NAMES` order). The keyframe ``init``
    holds ``design.init``.

    Args:
      design: joint limits / initial posture (default :func:`paper_hand`).
      geometry: dimensions (default :class:`HandGeometry`).
      free_wrist: add the 6-DOF free joint on the palm (the wrist pose relative to the object).
      name: model name.
    """
    design = (paper_hand() if design is None else design).validate()
    g = (HandGeometry() if geometry is None else geometry).validate()
    spec = mujoco.MjSpec()
    spec.modelname = name
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.compiler.degree = False
    spec.add_mesh(name="palm_mesh", uservert=palm_mesh_vertices(g).ravel().tolist())
    rgba_palm, rgba_link = [0.55, 0.55, 0.6, 1.0], [0.85, 0.65, 0.45, 1.0]

    palm = spec.worldbody.add_body(name="palm")
    if free_wrist:
        palm.add_freejoint(name="wrist")
    palm.add_geom(
        name="palm",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="palm_mesh",
        rgba=rgba_palm,
        contype=HAND_CONTYPE,
        conaffinity=HAND_CONAFFINITY,
        mass=0.3,
    )
    bodies = {"palm": palm}
    for fi, f in enumerate(FINGERS):
        parent = palm
        for ji, j in enumerate(JOINTS):
            dof = 6 * fi + ji
            if j == "abduction":
                pos = [0.0, 0.0, -g.link_radius]
            elif j == "base_rotation":
                pos = [g.palm_radius, 0.0, 0.0]
            elif j == "distal_flexion":
                pos = [g.proximal_length, 0.0, 0.0]
            else:
                pos = [0.0, 0.0, 0.0]
            body = parent.add_body(name=f"{f}/{j}", pos=pos)
            lo, hi = _limits(design, dof)
            body.add_joint(
                name=DOF_NAMES[dof],
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=list(_AXES[j]),
                range=[lo, hi],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                damping=0.05,
                armature=1e-4,
            )
            if j in ("proximal_twist", "distal_twist"):
                length = g.proximal_length if j == "proximal_twist" else g.distal_length
                body.add_geom(
                    name=f"{f}/{j.split('_')[0]}",
                    type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                    fromto=[0.0, 0.0, 0.0, length, 0.0, 0.0],
                    size=[g.link_radius, 0.0, 0.0],
                    rgba=rgba_link,
                    contype=HAND_CONTYPE,
                    conaffinity=HAND_CONAFFINITY,
                    mass=0.03,
                )
            else:
                # Massless bodies are not allowed for moving bodies: a small inertia.
                body.add_geom(
                    type=mujoco.mjtGeom.mjGEOM_SPHERE,
                    size=[0.002, 0, 0],
                    contype=0,
                    conaffinity=0,
                    group=3,
                    mass=1e-3,
                    rgba=[0, 0, 0, 0],
                )
            bodies[f"{f}/{j}"] = body
            parent = body
    for site_name, body_name, pos in site_layout(g):
        bodies[body_name].add_site(
            name=site_name, pos=pos.tolist(), size=[0.002, 0, 0], rgba=[0.1, 0.4, 0.9, 1.0]
        )
    init = np.asarray(design.init, np.float64)
    qpos = np.concatenate([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], init]) if free_wrist else init
    spec.add_key(name="init", qpos=qpos.tolist())
    return spec


def hand_model(design: HandDesign | None = None, geometry: HandGeometry | None = None):
    """Compile :func:`build_hand_spec` to a :class:`mujoco.MjModel`."""
    return build_hand_spec(design, geometry).compile()
