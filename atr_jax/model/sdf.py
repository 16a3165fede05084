"""Signed distance fields of graspable objects and obstacles (paper Sec. III-B, III-C).

The contact energy and the legality checks need, for every hand contact point, the distance to
the object surface and the surface normal. Two field types share one API:

* :class:`EdgeField` - exact analytic fields. An object is a union of *primitives*, each a 2-D
  region (closed polygon loops, even-odd fill) that is either revolved about its local z axis
  (2-D coords ``(r, z)``) or extruded (2-D coords ``(x, y)``, ``|z| <= half_thickness``). All
  primitives' edges are stored as one padded edge soup of static size ``(M_MAX, E_MAX)`` so the
  kernels compile once for every built-in object and for their obstacles.
* :class:`GridField` - a trilinear signed-distance grid for user meshes, built by an exact
  point-to-triangle pass in JAX, block-culled for large meshes (:func:`grid_from_mesh`), and
  cached on disk.

Kernels take ONE point ``p: (3,)``; callers ``vmap``. Dispatch between the field types happens
in Python on the pytree type, so ``jit`` specialises. Units are metres.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import pathlib
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.util import cache as cache_lib

# Static pad sizes shared by every built-in object and obstacle field (see objects.py: the
# most primitives: the wrench, 5; most edges: the cup, 36 (bowl 35, bowl plug 22)).
M_MAX = 5
E_MAX = 40
BIG = 1e3  # distance (m) reported for padded primitives / edges; far beyond any workspace
_TINY = 1e-14  # floor under squared lengths: keeps sqrt differentiable at 0 (1e-7 m)


# ----------------------------------------------------------------------------------------------
# Primitive specs (Python side, not pytrees)


def _rot(rot) -> np.ndarray:
    rot = np.eye(3) if rot is None else np.asarray(rot, dtype=np.float64)
    if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9):
        raise ValueError(f"rot: expected a (3, 3) rotation matrix, got {rot!r}")
    return rot


def _loops(loops) -> tuple[np.ndarray, ...]:
    out = []
    for i, loop in enumerate(loops):
        loop = np.asarray(loop, dtype=np.float64)
        if loop.ndim != 2 or loop.shape[1] != 2 or len(loop) < 3:
            raise ValueError(f"loops[{i}]: expected (n >= 3, 2) vertices, got shape {loop.shape}")
        if np.allclose(loop[0], loop[-1]):
            loop = loop[:-1]
        out.append(loop)
    return tuple(out)


@dataclasses.dataclass(frozen=True, eq=False)
class Revolve:
    """A 2-D region in ``(r, z)`` (``r >= 0``) revolved about the local z axis.

    Edges on the axis (``r == 0`` at both ends) close the loop for the inside test but are not
    surface. World point ``p`` maps to local ``rot @ (p - origin)``.
    """

    loops: tuple[np.ndarray, ...]
    rot: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    origin: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        object.__setattr__(self, "loops", _loops(self.loops))
        object.__setattr__(self, "rot", _rot(self.rot))
        object.__setattr__(self, "origin", np.asarray(self.origin, np.float64).reshape(3))
        for i, loop in enumerate(self.loops):
            if (loop[:, 0] < -1e-12).any():
                raise ValueError(f"Revolve.loops[{i}]: r must be >= 0, got min {loop[:, 0].min()}")


@dataclasses.dataclass(frozen=True, eq=False)
class Extrude:
    """A 2-D region in local ``(x, y)`` extruded over ``|z| <= half_thickness``."""

    loops: tuple[np.ndarray, ...]
    half_thickness: float
    rot: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    origin: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        object.__setattr__(self, "loops", _loops(self.loops))
        object.__setattr__(self, "rot", _rot(self.rot))
        object.__setattr__(self, "origin", np.asarray(self.origin, np.float64).reshape(3))
        if not self.half_thickness > 0:
            raise ValueError(f"Extrude.half_thickness: must be > 0, got {self.half_thickness}")


def box(center, half_extents, rot=None) -> Extrude:
    """An axis-aligned (in its frame ``rot``) box as an :class:`Extrude` of a rectangle."""
    hx, hy, hz = (float(h) for h in half_extents)
    rect = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return Extrude((rect,), hz, rot=rot, origin=center)


# ----------------------------------------------------------------------------------------------
# EdgeField


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EdgeField:
    """Padded edge soup of a union of revolved / extruded primitives (all leaves jax.Array).

    Attributes:
      rot: ``(M, 3, 3)`` world-to-local rotations; origin: ``(M, 3)``; local = rot @ (p - origin).
      kind: ``(M,)`` int32, 0 revolve, 1 extrude.  half_thickness: ``(M,)`` (extrude only).
      prim_valid: ``(M,)`` bool, False for padding.
      a, b: ``(E, 2)`` edge endpoints in the owning primitive's 2-D coords.
      edge_prim: ``(E,)`` int32 owner.  edge_valid: ``(E,)`` bool (False for padding).
      edge_surface: ``(E,)`` bool; False for axis edges of revolved primitives.
    """

    rot: jax.Array
    origin: jax.Array
    kind: jax.Array
    half_thickness: jax.Array
    prim_valid: jax.Array
    a: jax.Array
    b: jax.Array
    edge_prim: jax.Array
    edge_valid: jax.Array
    edge_surface: jax.Array

    @property
    def num_prims(self) -> int:
        return int(np.asarray(self.prim_valid).sum())

    @property
    def num_edges(self) -> int:
        return int(np.asarray(self.edge_valid).sum())


def make_field(prims: Sequence[Revolve | Extrude], max_prims: int = M_MAX, max_edges: int = E_MAX):
    """Build a padded :class:`EdgeField` from primitive specs (eager, numpy; validates sizes)."""
    if len(prims) > max_prims:
        raise ValueError(f"max_prims: {len(prims)} primitives exceed max_prims={max_prims}")
    rot = np.tile(np.eye(3), (max_prims, 1, 1))
    origin = np.zeros((max_prims, 3))
    kind = np.zeros(max_prims, np.int32)
    half = np.zeros(max_prims)
    prim_valid = np.zeros(max_prims, bool)
    a, b, owner, surface = [], [], [], []
    for m, prim in enumerate(prims):
        if not isinstance(prim, Revolve | Extrude):
            raise ValueError(f"prims[{m}]: expected Revolve or Extrude, got {type(prim).__name__}")
        rot[m], origin[m], prim_valid[m] = prim.rot, prim.origin, True
        if isinstance(prim, Extrude):
            kind[m], half[m] = 1, prim.half_thickness
        for loop in prim.loops:
            nxt = np.roll(loop, -1, axis=0)
            keep = np.linalg.norm(nxt - loop, axis=1) > 1e-12
            on_axis = (np.abs(loop[:, 0]) < 1e-12) & (np.abs(nxt[:, 0]) < 1e-12)
            for i in np.flatnonzero(keep):
                a.append(loop[i])
                b.append(nxt[i])
                owner.append(m)
                surface.append(not (isinstance(prim, Revolve) and on_axis[i]))
    n = len(a)
    if n > max_edges:
        raise ValueError(f"max_edges: {n} edges exceed max_edges={max_edges}")
    pad = max_edges - n
    a = np.concatenate([np.reshape(a, (n, 2)), np.zeros((pad, 2))])
    b = np.concatenate([np.reshape(b, (n, 2)), np.zeros((pad, 2))])
    f32 = jnp.float32
    return EdgeField(
        rot=jnp.asarray(rot, f32),
        origin=jnp.asarray(origin, f32),
        kind=jnp.asarray(kind, jnp.int32),
        half_thickness=jnp.asarray(half, f32),
        prim_valid=jnp.asarray(prim_valid),
        a=jnp.asarray(a, f32),
        b=jnp.asarray(b, f32),
        edge_prim=jnp.asarray(np.concatenate([owner, np.zeros(pad)]).astype(np.int32)),
        edge_valid=jnp.asarray(np.arange(max_edges) < n),
        edge_surface=jnp.asarray(np.concatenate([surface, np.zeros(pad, bool)]).astype(bool)),
    )


def empty_field(max_prims: int = M_MAX, max_edges: int = E_MAX) -> EdgeField:
    """An all-invalid field: every distance is ``BIG`` (e.g. an object without obstacles)."""
    return make_field([], max_prims, max_edges)


def union(field_a: EdgeField, field_b: EdgeField) -> EdgeField:
    """Union of two edge fields by concatenation: shapes ``(Ma + Mb, ...)``, ``(Ea + Eb, ...)``."""
    if not (isinstance(field_a, EdgeField) and isinstance(field_b, EdgeField)):
        raise ValueError("union: both fields must be EdgeField (GridField unions are not exact)")
    m_a = field_a.prim_valid.shape[0]
    cat = lambda x, y: jnp.concatenate([x, y], axis=0)  # noqa: E731
    out = jax.tree_util.tree_map(cat, field_a, field_b)
    return dataclasses.replace(out, edge_prim=cat(field_a.edge_prim, field_b.edge_prim + m_a))


def _safe_norm2(x, y):
    """``sqrt(x^2 + y^2)`` with a finite (zero) gradient at the origin."""
    s = x * x + y * y
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def _edge_prim_distances(field: EdgeField, p: jax.Array) -> jax.Array:
    """``(M,)`` signed distances of ``p: (3,)`` to each primitive (``BIG`` for padding)."""
    n_prims = field.prim_valid.shape[0]
    # Elementwise rotation (faster than a batched (3x3) einsum under vmap on XLA:CPU).
    local = jnp.sum(field.rot * (p[None, :] - field.origin)[:, None, :], axis=-1)  # (M, 3)
    revolve = field.kind == 0
    r = jnp.sqrt(jnp.maximum(local[:, 0] ** 2 + local[:, 1] ** 2, _TINY))
    q = jnp.stack(
        [jnp.where(revolve, r, local[:, 0]), jnp.where(revolve, local[:, 2], local[:, 1])], -1
    )
    # One-hot edge -> primitive table; it does not depend on p, so under vmap it is built once.
    # Measured on XLA:CPU (cup, 4096 x 28 points): indexing q by the constant edge_prim and
    # masked sums beat one-hot matmuls by 1.4x for distance_and_normal.
    onehot = field.edge_prim[:, None] == jnp.arange(n_prims, dtype=jnp.int32)[None, :]  # (E, M)
    qe = q[field.edge_prim]  # (E, 2): each edge sees its primitive's 2-D point
    a, b = field.a, field.b
    ba = b - a
    pa = qe - a
    h = jnp.clip(jnp.sum(pa * ba, -1) / jnp.maximum(jnp.sum(ba * ba, -1), _TINY), 0.0, 1.0)
    dv = pa - h[:, None] * ba
    d2 = jnp.where(field.edge_valid & field.edge_surface, jnp.sum(dv * dv, -1), BIG)
    # Crossing number of a ray towards +u: edge straddles the ray's line and crosses right of q.
    straddle = (a[:, 1] <= qe[:, 1]) != (b[:, 1] <= qe[:, 1])
    cross = ba[:, 0] * (qe[:, 1] - a[:, 1]) - (qe[:, 0] - a[:, 0]) * ba[:, 1]
    hit = straddle & ((cross > 0) == (ba[:, 1] > 0)) & field.edge_valid
    crossings = jnp.sum(jnp.where(onehot, hit[:, None], False), axis=0)  # (M,) int
    inside = jnp.mod(crossings, 2) == 1
    dmin2 = jnp.min(jnp.where(onehot, d2[:, None], BIG), axis=0)  # (M,)
    d2d = jnp.sqrt(jnp.maximum(dmin2, _TINY)) * jnp.where(inside, -1.0, 1.0)
    # Extrusion: exact 3-D box-like combination of the 2-D distance and the slab distance.
    w = jnp.abs(local[:, 2]) - field.half_thickness
    d_ext = _safe_norm2(jnp.maximum(d2d, 0.0), jnp.maximum(w, 0.0)) + jnp.minimum(
        jnp.maximum(d2d, w), 0.0
    )
    d = jnp.where(revolve, d2d, d_ext)
    return jnp.where(field.prim_valid, d, BIG)


# ----------------------------------------------------------------------------------------------
# GridField


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GridField:
    """Signed distance samples on a regular grid; trilinear inside, box distance added outside.

    Attributes:
      origin: ``(3,)`` position of ``values[0, 0, 0]``; spacing: ``()`` grid step (m);
      values: ``(nx, ny, nz)`` signed distances (m), negative inside.
    """

    origin: jax.Array
    spacing: jax.Array
    values: jax.Array


def _grid_signed_distance(grid: GridField, p: jax.Array) -> jax.Array:
    shape = grid.values.shape
    n = jnp.asarray(shape, jnp.int32)
    hi = grid.origin + grid.spacing * (n - 1).astype(p.dtype)
    pc = jnp.clip(p, grid.origin, hi)
    dout = p - pc
    s = jnp.sum(dout * dout)
    pos = s > 0
    outside = jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)
    u = (pc - grid.origin) / grid.spacing
    i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n - 2)
    t = u - i0.astype(p.dtype)
    cube = jax.lax.dynamic_slice(grid.values, (i0[0], i0[1], i0[2]), (2, 2, 2))
    wx = jnp.stack([1.0 - t[0], t[0]])
    wy = jnp.stack([1.0 - t[1], t[1]])
    wz = jnp.stack([1.0 - t[2], t[2]])
    inner = jnp.einsum("ijk,i,j,k->", cube, wx, wy, wz)
    return inner + outside


def grid_cache_dir() -> pathlib.Path:
    """:func:`atr_jax.util.cache.cache_dir`: ``$ATR_JAX_CACHE`` (``~`` expanded) or ``~/.cache/atr_jax``."""
    return cache_lib.cache_dir()


def triangle_table(vertices: np.ndarray, faces: np.ndarray) -> dict[str, jax.Array]:
    """Per-triangle constants as structure of arrays: each entry ``(3, F)`` or ``(F,)``.

    Keeping x, y, z in separate ``(P, F)`` planes matters: XLA:CPU vectorises each plane, and
    an array-of-structures ``(P, F, 3)`` layout defeats that (MEASURED.md).
    """
    tri = vertices[faces]  # (F, 3, 3)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ba, cb, ac = b - a, c - b, a - c
    nor = np.cross(ba, ac)
    inv = lambda x: 1.0 / np.maximum(np.einsum("fi,fi->f", x, x), 1e-30)  # noqa: E731
    vec = dict(
        a=a, b=b, c=c, ba=ba, cb=cb, ac=ac, nor=nor,
        nba=np.cross(ba, nor), ncb=np.cross(cb, nor), nac=np.cross(ac, nor),
    )  # fmt: skip
    t = {k: v.T for k, v in vec.items()}
    t.update(iba=inv(ba), icb=inv(cb), iac=inv(ac), inor=inv(nor))
    return {k: jnp.asarray(v, jnp.float32) for k, v in t.items()}


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _pair_sq_distances(tab: dict[str, jax.Array], pts: jax.Array):
    """Squared distances ``(P, F)`` of ``pts: (P, 3)`` to every triangle of ``tab`` (and the
    point-minus-vertex planes ``pa, pb, pc``, for the winding number)."""
    p = [pts[:, i : i + 1] for i in range(3)]  # three (P, 1) columns
    row = lambda key: [tab[key][i][None, :] for i in range(3)]  # noqa: E731  three (1, F)
    dot = _dot
    pa = [p[i] - row("a")[i] for i in range(3)]
    pb = [p[i] - row("b")[i] for i in range(3)]
    pc = [p[i] - row("c")[i] for i in range(3)]
    ba, cb, ac = row("ba"), row("cb"), row("ac")
    inside = (
        jnp.sign(dot(pa, row("nba")))
        + jnp.sign(dot(pb, row("ncb")))
        + jnp.sign(dot(pc, row("nac")))
    ) >= 2.0

    def seg(pv, ev, inv):
        h = jnp.clip(dot(pv, ev) * inv[None, :], 0.0, 1.0)
        return dot(*([[ev[i] * h - pv[i] for i in range(3)]] * 2))

    edge = jnp.minimum(
        jnp.minimum(seg(pa, ba, tab["iba"]), seg(pb, cb, tab["icb"])), seg(pc, ac, tab["iac"])
    )
    face = dot(pa, row("nor")) ** 2 * tab["inor"][None, :]
    return jnp.where(inside, face, edge), (pa, pb, pc)


def points_vs_triangles(tab: dict[str, jax.Array], pts: jax.Array):
    """Unsigned distance ``(P,)`` and winding number ``(P,)`` of ``pts: (P, 3)``, brute force."""
    dot = _dot
    d2, (pa, pb, pc) = _pair_sq_distances(tab, pts)
    dist = jnp.sqrt(jnp.min(d2, axis=1))
    # Generalised winding number (Van Oosterom & Strackee solid angle): a robust inside test for
    # any closed mesh. Vertices relative to the point are -pa, -pb, -pc (hence -det).
    la, lb, lc = (jnp.sqrt(dot(v, v)) for v in (pa, pb, pc))
    det = (
        pa[0] * (pb[1] * pc[2] - pb[2] * pc[1])
        + pa[1] * (pb[2] * pc[0] - pb[0] * pc[2])
        + pa[2] * (pb[0] * pc[1] - pb[1] * pc[0])
    )
    den = la * lb * lc + dot(pa, pb) * lc + dot(pb, pc) * la + dot(pc, pa) * lb
    winding = jnp.sum(jnp.arctan2(-det, den), axis=1) / (2.0 * jnp.pi)
    return dist, winding


@functools.partial(jax.jit, static_argnames="signed")
def _brute_force(tab, chunks, signed: bool):
    def one(pts):
        dist, winding = points_vs_triangles(tab, pts)
        return jnp.where(winding > 0.5, -dist, dist) if signed else dist

    return jax.lax.map(one, chunks)


def mesh_signed_distance(
    vertices, faces, points, chunk: int | None = None, signed: bool = True
) -> np.ndarray:
    """Exact signed distance ``(P,)`` of ``points`` to a closed triangle mesh (JAX brute force).

    Negative inside (generalised winding number > 1/2); ``signed=False`` skips the winding
    number (3x cheaper). Cost ``P x F``; chunked over points (~2M pairs per chunk).
    """
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    # Work relative to the mesh centre: float32 keeps ~1e-8 m resolution near the surface.
    centre = 0.5 * (vertices.min(0) + vertices.max(0))
    tab = triangle_table(vertices - centre, faces)
    if chunk is None:
        chunk = int(np.clip(2**21 // max(len(faces), 1), 16, 65536))
    n = len(points)
    n_chunks = -(-n // chunk)
    # Calls of about 2^28 point-triangle pairs (a second or so on a CPU core): a long job
    # (a large mesh) shows a progress bar on a terminal (tqdm), and all calls share one shape.
    per_call = max(1, 2**28 // (chunk * max(len(faces), 1)))
    n_calls = -(-n_chunks // per_call)
    per_call = -(-n_chunks // n_calls)
    padded = np.zeros((n_calls * per_call * chunk, 3))
    padded[:n] = points - centre
    chunks = padded.reshape(n_calls, per_call, chunk, 3).astype(np.float32)
    if n_calls == 1:
        return np.asarray(_brute_force(tab, jnp.asarray(chunks[0]), signed)).reshape(-1)[:n]
    from tqdm.auto import tqdm

    out = [
        np.asarray(_brute_force(tab, jnp.asarray(c), signed))
        for c in tqdm(chunks, desc=f"distance to {len(faces):,} faces", leave=False, disable=None)
    ]
    return np.concatenate(out).reshape(-1)[:n]


# The block-culled distance pass (:func:`culled_distance`): grid points in blocks of
# CULL_BLOCK^3, candidate triangles in work items of CULL_CHUNK, about 2^22 point-triangle pairs
# per call (one compiled shape). grid_from_mesh uses it from FAST_MIN_FACES faces on.
CULL_BLOCK = 4
CULL_CHUNK = 128
FAST_MIN_FACES = 2048
# Slack (m) of the candidate test: far above float32 rounding of a distance (~1e-8 m at the
# 0.1 m scale of a hand-sized object), so the triangle brute force finds closest is kept.
_CULL_SLACK = 1e-5


@jax.jit
def _centre_distances(tab, pts):
    return jnp.sqrt(_pair_sq_distances(tab, pts)[0])


@jax.jit
def _work_items(tab, pts, idx):
    """``(W, Q)`` smallest squared distance of each block's points ``pts: (W, Q, 3)`` to its
    candidate triangles ``idx: (W, C)`` - the same per-pair arithmetic as the brute force."""

    def one(p, i):
        sub = {k: (v[:, i] if v.ndim == 2 else v[i]) for k, v in tab.items()}
        return jnp.min(_pair_sq_distances(sub, p)[0], axis=1)

    return jax.vmap(one)(pts, idx)


_sqrt = jax.jit(jnp.sqrt)  # the brute force's float32 square root, compiled once


def culled_distance(
    vertices, faces, lo, spacing: float, shape, progress: bool = True
) -> np.ndarray:
    """Unsigned distance ``(nx, ny, nz)`` of the grid ``axes`` to a triangle mesh: equal to
    :func:`mesh_signed_distance` (``signed=False``) value for value, at a fraction of its cost.

    The grid is split into blocks of ``CULL_BLOCK^3`` points. A block of centre ``c`` and
    radius ``r`` (centre to corner) keeps the triangles ``t`` with ``d(c, t) <= d(c) + 2 r``
    (plus :data:`_CULL_SLACK`): any point ``p`` of the block has ``d(p) <= d(c) + r`` and
    ``d(c, t) <= d(p, t) + r``, so the triangle closest to ``p`` is always kept. The exact
    distances of each block's points to its candidates are then taken in work items of
    ``CULL_CHUNK`` triangles (padded with a repeated candidate), the same float32 arithmetic
    per point-triangle pair as the brute force, so the minimum is the same number.
    """
    b, chunk = CULL_BLOCK, CULL_CHUNK
    centre = 0.5 * (vertices.min(0) + vertices.max(0))
    tab = triangle_table(vertices - centre, faces)
    n_faces = len(faces)
    nb = [-(-n // b) for n in shape]
    # the grid's points exactly as grid_from_mesh makes them (lo + spacing * index), then more
    ext = [lo[i] + spacing * np.arange(nb[i] * b) for i in range(3)]
    pts = np.stack(np.meshgrid(*ext, indexing="ij"), -1)  # (nbx*b, nby*b, nbz*b, 3)
    pts = pts.reshape(nb[0], b, nb[1], b, nb[2], b, 3).transpose(0, 2, 4, 1, 3, 5, 6)
    pts = (pts.reshape(-1, b**3, 3) - centre).astype(np.float32)  # (blocks, Q, 3)
    mid = [lo[i] + spacing * (np.arange(nb[i]) * b + 0.5 * (b - 1)) for i in range(3)]
    centres = np.stack(np.meshgrid(*mid, indexing="ij"), -1).reshape(-1, 3) - centre
    radius = 0.5 * (b - 1) * spacing * math.sqrt(3.0) * (1.0 + 1e-6)
    # 1. candidates per block, from the distances of its centre to every triangle
    n_blocks = len(centres)
    per = max(1, min(n_blocks, 2**24 // max(n_faces, 1)))
    padded = np.zeros((-(-n_blocks // per) * per, 3), np.float32)
    padded[:n_blocks] = centres
    cand = []
    for s0 in range(0, len(padded), per):
        d = np.asarray(_centre_distances(tab, jnp.asarray(padded[s0 : s0 + per])))
        d = d[: max(0, min(per, n_blocks - s0))]
        bound = d.min(1, keepdims=True) + 2.0 * radius + _CULL_SLACK
        cand += [np.flatnonzero(row) for row in d <= bound]
    # 2. work items: (block, CULL_CHUNK candidates), the last of a block padded
    items_block, items_idx = [], []
    for k, c in enumerate(cand):
        n_items = -(-len(c) // chunk)
        full = np.full(n_items * chunk, c[0], np.int32)
        full[: len(c)] = c
        items_idx.append(full.reshape(n_items, chunk))
        items_block.append(np.full(n_items, k))
    items_idx = np.concatenate(items_idx)
    items_block = np.concatenate(items_block)
    n_items = len(items_idx)
    w = max(1, min(n_items, 2**22 // (chunk * b**3)))
    n_calls = -(-n_items // w)
    pad = n_calls * w - n_items
    items_idx = np.concatenate([items_idx, np.repeat(items_idx[:1], pad, 0)])
    items_block_p = np.concatenate([items_block, np.repeat(items_block[:1], pad)])
    calls = range(n_calls)
    if n_calls > 1 and progress:
        from tqdm.auto import tqdm

        calls = tqdm(calls, desc=f"distance to {n_faces:,} faces", leave=False, disable=None)
    out = []
    for i in calls:
        sl = slice(i * w, (i + 1) * w)
        out.append(
            np.asarray(
                _work_items(tab, jnp.asarray(pts[items_block_p[sl]]), jnp.asarray(items_idx[sl]))
            )
        )
    mins = np.concatenate(out)[:n_items]
    starts = np.flatnonzero(np.r_[True, items_block[1:] != items_block[:-1]])
    d2 = np.minimum.reduceat(mins, starts, axis=0)  # (blocks, Q), blocks in order
    dist = np.asarray(_sqrt(jnp.asarray(d2, jnp.float32)))
    dist = dist.reshape(nb[0], nb[1], nb[2], b, b, b).transpose(0, 3, 1, 4, 2, 5)
    dist = dist.reshape(nb[0] * b, nb[1] * b, nb[2] * b)
    return dist[: shape[0], : shape[1], : shape[2]]


def _xy_triangles(vertices, faces):
    """Per triangle, for the z-column ray casts: its corners ``(F, 3, 3)``, the xy edge vectors
    ``b - a`` and ``c - a``, their 2-d cross product (1 where degenerate) and a mask of the
    triangles that are not degenerate seen along z."""
    tri = vertices[faces]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-30
    return tri, v0, v1, np.where(ok, den, 1.0), ok


def inside_by_columns_culled(vertices, faces, axes, jitter) -> np.ndarray:
    """:func:`inside_by_columns` (the same float64 arithmetic, the same answer) testing each
    column only against the triangles whose xy bounding box holds it."""
    xs, ys, zs = axes
    cx, cy = xs + jitter[0], ys + jitter[1]
    tri, v0, v1, den, ok = _xy_triangles(vertices, faces)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    tol = 1e-9 * (1.0 + float(np.abs(vertices).max()))
    i0 = np.searchsorted(cx, tri[:, :, 0].min(1) - tol, "left")
    i1 = np.searchsorted(cx, tri[:, :, 0].max(1) + tol, "right")
    j0 = np.searchsorted(cy, tri[:, :, 1].min(1) - tol, "left")
    j1 = np.searchsorted(cy, tri[:, :, 1].max(1) + tol, "right")
    ny_t = np.maximum(j1 - j0, 0)
    cnt = np.where(ok, np.maximum(i1 - i0, 0) * ny_t, 0)
    t = np.repeat(np.arange(len(faces)), cnt)
    off = np.arange(len(t)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    ix = i0[t] + off // np.maximum(ny_t[t], 1)
    iy = j0[t] + off % np.maximum(ny_t[t], 1)
    v2 = np.stack([cx[ix], cy[iy]], -1) - a[t, :2]
    v0t, v1t, dent = v0[t], v1[t], den[t]
    u = (v2[:, 0] * v1t[:, 1] - v1t[:, 0] * v2[:, 1]) / dent
    v = (v0t[:, 0] * v2[:, 1] - v2[:, 0] * v0t[:, 1]) / dent
    hit = (u >= 0) & (v >= 0) & (u + v <= 1)
    at, bt, ct = a[t[hit]], b[t[hit]], c[t[hit]]
    u, v = u[hit], v[hit]
    zhit = at[:, 2] + u * (bt[:, 2] - at[:, 2]) + v * (ct[:, 2] - at[:, 2])
    col = ix[hit] * len(ys) + iy[hit]
    # a hit below zs[k] counts for every k with zs[k] > zhit: from searchsorted(..., "right") on
    counts = np.zeros((len(xs) * len(ys), len(zs) + 1), np.int64)
    np.add.at(counts, (col, np.searchsorted(zs, zhit, "right")), 1)
    below = np.cumsum(counts, axis=1)[:, : len(zs)]
    return (below % 2 == 1).reshape(len(xs), len(ys), len(zs))


def inside_by_columns(vertices, faces, axes, jitter) -> np.ndarray:
    """``(nx, ny, nz)`` bool inside test of grid points by ray parity along z columns.

    Each (x, y) column (shifted by a tiny irrational ``jitter`` so it misses edges and vertices)
    is intersected with every triangle in float64; a grid point is inside when an odd number of
    hits lie below it. Cost ``nx * ny * F``, far below the distance pass's ``nx * ny * nz * F``.
    """
    xs, ys, zs = axes
    tri, v0, v1, den, ok = _xy_triangles(vertices, faces)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    cols = np.stack(np.meshgrid(xs + jitter[0], ys + jitter[1], indexing="ij"), -1).reshape(-1, 2)
    inside = np.zeros((len(cols), len(zs)), bool)
    step = max(1, 2**21 // max(len(faces), 1))
    for s0 in range(0, len(cols), step):
        v2 = cols[s0 : s0 + step, None, :] - a[None, :, :2]
        u = (v2[..., 0] * v1[:, 1] - v1[:, 0] * v2[..., 1]) / den
        v = (v0[:, 0] * v2[..., 1] - v2[..., 0] * v0[:, 1]) / den
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
        zhit = np.where(hit, a[:, 2] + u * (b[:, 2] - a[:, 2]) + v * (c[:, 2] - a[:, 2]), np.inf)
        k = max(int(hit.sum(1).max()), 1)
        zhit = np.sort(zhit, axis=1)[:, :k]
        below = (zhit[:, None, :] < zs[None, :, None]).sum(-1)
        inside[s0 : s0 + step] = below % 2 == 1
    return inside.reshape(len(xs), len(ys), len(zs))


def grid_from_mesh(
    mesh,
    spacing: float | None = None,
    resolution: int | None = 64,
    padding: float = 0.01,
    cache: bool = True,
) -> GridField:
    """Sample a closed ``trimesh.Trimesh`` (metres) into a :class:`GridField`.

    Args:
      mesh: watertight triangle mesh.
      spacing: grid step (m); if None, the bounding box's longest side (plus padding) is split
        into ``resolution - 1`` steps.
      padding: margin (m) around the bounding box.
      cache: reuse ``<grid_cache_dir()>/<sha256>.npz`` keyed by vertices, faces, spacing,
        padding, verified on read (:func:`atr_jax.util.cache.load_grid`; else rebuilt).

    From :data:`FAST_MIN_FACES` faces on, the distances come from the block-culled pass
    (:func:`culled_distance`: the same values as the brute force :func:`mesh_signed_distance`,
    tested bit for bit; it evaluates only the triangles that can be nearest to a block of grid
    points, a small fraction of a large mesh: timings in benchmarks/RESULTS.md); the inside test casts z rays per column against the triangles
    whose xy box holds the column (the same answer as testing every triangle).
    """
    vertices = np.ascontiguousarray(mesh.vertices, np.float64)
    faces = np.ascontiguousarray(mesh.faces, np.int64)
    lo = vertices.min(0) - padding
    hi = vertices.max(0) + padding
    if spacing is None:
        if resolution is None or resolution < 2:
            raise ValueError(f"resolution: need >= 2 when spacing is None, got {resolution}")
        spacing = float((hi - lo).max() / (resolution - 1))
    if not spacing > 0:
        raise ValueError(f"spacing: must be > 0, got {spacing}")
    shape = tuple(int(s) for s in np.ceil((hi - lo) / spacing).astype(int) + 1)
    key = hashlib.sha256()
    for part in (vertices, faces, np.array([spacing, padding]), np.array(shape)):
        key.update(np.ascontiguousarray(part).tobytes())
    path = grid_cache_dir() / f"grid_{key.hexdigest()[:32]}.npz"
    values = cache_lib.load_grid(path, key.hexdigest(), "mesh grid") if cache else None
    if values is not None and values.shape != shape:
        values = None
    if values is None:
        axes = [lo[i] + spacing * np.arange(shape[i]) for i in range(3)]
        if len(faces) >= FAST_MIN_FACES:  # the same values, in seconds instead of minutes
            dist = culled_distance(vertices, faces, lo, spacing, shape)
        else:
            pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            dist = mesh_signed_distance(vertices, faces, pts, signed=False).reshape(shape)
        jitter = spacing * np.array([math.pi, math.e]) * 1e-4
        inside = inside_by_columns_culled(vertices, faces, axes, jitter)
        values = np.where(inside, -dist, dist).astype(np.float32)
        if cache:
            cache_lib.save_grid(path, values, key.hexdigest(), "mesh grid")
    return GridField(
        origin=jnp.asarray(lo, jnp.float32),
        spacing=jnp.asarray(spacing, jnp.float32),
        values=jnp.asarray(values, jnp.float32),
    )


# ----------------------------------------------------------------------------------------------
# Polymorphic API (Python dispatch on the field type; kernels for one point)

Field = EdgeField | GridField


def prim_distances(field: EdgeField, p: jax.Array) -> jax.Array:
    """``(M,)`` signed distance of ``p: (3,)`` to each primitive (``BIG`` for padding)."""
    if not isinstance(field, EdgeField):
        raise ValueError(f"field: prim_distances needs an EdgeField, got {type(field).__name__}")
    return _edge_prim_distances(field, p)


def signed_distance(field: Field, p: jax.Array) -> jax.Array:
    """``()`` signed distance (m) of ``p: (3,)``; negative inside.

    Exact outside an EdgeField union (min of exact primitive distances); inside, only the sign
    is guaranteed where primitives overlap.
    """
    p = jnp.asarray(p)  # a float64 numpy point: JAX's default float (no dtype warning)
    if isinstance(field, GridField):
        return _grid_signed_distance(field, p)
    if isinstance(field, EdgeField):
        return jnp.min(_edge_prim_distances(field, p))
    raise ValueError(f"field: expected EdgeField or GridField, got {type(field).__name__}")


def distance_and_normal(field: Field, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(d: (), n: (3,))``: signed distance and unit outward normal (the field's gradient).

    Outside, ``n`` points from the closest surface point to ``p``. On the surface itself (and at
    ridge points where the gradient is undefined) ``n`` may be zero.
    """
    p = jnp.asarray(p)  # as in signed_distance
    if isinstance(field, GridField):
        # Central differences one grid step wide: the trilinear gradient itself jumps between
        # cells (measured p99 6 deg on a sphere at 3 mm spacing); the wider stencil is smoother.
        d = _grid_signed_distance(field, p)
        steps = field.spacing * jnp.eye(3, dtype=p.dtype)
        plus = jax.vmap(lambda s: _grid_signed_distance(field, p + s))(steps)
        minus = jax.vmap(lambda s: _grid_signed_distance(field, p - s))(steps)
        g = plus - minus
    else:
        d, g = jax.value_and_grad(lambda x: signed_distance(field, x))(p)
    norm = jnp.sqrt(jnp.sum(g * g))
    return d, g / jnp.maximum(norm, 1e-12)


def closest_point(field: Field, p: jax.Array) -> jax.Array:
    """``(3,)`` closest surface point ``p - d n`` (exact outside an EdgeField)."""
    d, n = distance_and_normal(field, p)
    return jnp.asarray(p) - d * n
