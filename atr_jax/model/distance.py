"""Fast distance queries for the planning kernels: an SDF grid plus exact half-spaces.

Fast distance queries for the planning kernels: a trilinear signed-distance grid plus exact
half-spaces.

The exact fields of :mod:`atr_jax.model.sdf` (edge soups of revolved/extruded profiles) cost ~100
point-edge tests per query; the planner asks ~120 queries per state, 1e5-1e9 states per
second. So a scene samples the exact field once on a grid (``DistanceGrid``, ~2 mm nodes,
built in about a second by the exact JAX kernel, cached on disk) and the kernels interpolate it:
8 gathers and ~60 flops per query, independent of the object's complexity, and the same
shapes for every object (one compilation for all objects). Large flat obstacles (tables, the
door) are exact half-spaces, since a grid cannot hold an unbounded plane.

Accuracy against trimesh's exact answer is tested in ``tests/test_distance.py`` (the bar:
<= 1 mm everywhere, <= 0.5 mm for 99 % of points within 50 mm of the surface; direction within
3 degrees for 99 % of points more than 1 mm away).

Kernels take ONE point; callers vmap.
"""

from __future__ import annotations

import dataclasses
import hashlib
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.model.kinematics import matmul
from atr_jax.util import cache as cache_lib

GRID_SHAPE = (96, 96, 192)  # nodes; the object's longest extent lies along the last axis
PADDING = 0.06  # m of free space sampled around the object's bounding box
FAR = 1e3


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DistanceGrid:
    """Signed distances sampled on a regular grid (metres; negative inside).

    Grid coordinates of a world point ``p``: ``g = (rot @ (p - origin)) * inv_spacing``, node
    ``(i, j, k)`` at ``g = (i, j, k)``. Values are stored flat (C order) with static ``shape``.
    Outside the grid box the query is continued by the distance to the box plus the distance
    of the clamped point (an upper bound that points at a real surface point).
    """

    rot: jax.Array  # (3, 3)
    origin: jax.Array  # (3,)
    inv_spacing: jax.Array  # (3,)
    values: jax.Array  # (nx * ny * nz, C): C = 1 (distance) or 4 (distance, unit normal)
    shape: tuple[int, int, int] = dataclasses.field(default=GRID_SHAPE, metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class HalfSpaces:
    """Solid half-spaces ``{p : normal . p <= offset}`` (``(K, 3)``, ``(K,)``, valid ``(K,)``)."""

    normal: jax.Array
    offset: jax.Array
    valid: jax.Array


def half_spaces(planes, k: int = 1) -> HalfSpaces:
    """Padded :class:`HalfSpaces` from a list of ``(normal (3,), offset)`` (solid below)."""
    if len(planes) > k:
        raise ValueError(f"half_spaces: {len(planes)} planes exceed the slot count k={k}")
    normal = np.zeros((k, 3))
    normal[:, 2] = 1.0
    offset = np.full(k, -FAR)
    valid = np.zeros(k, bool)
    for i, (n, off) in enumerate(planes):
        n = np.asarray(n, np.float64)
        normal[i] = n / np.linalg.norm(n)
        offset[i] = float(off) / np.linalg.norm(n)
        valid[i] = True
    return HalfSpaces(
        jnp.asarray(normal, jnp.float32), jnp.asarray(offset, jnp.float32), jnp.asarray(valid)
    )


def plane_distance(hs: HalfSpaces, p: jax.Array) -> jax.Array:
    """``()`` signed distance of ``p (3,)`` to the union of the half-spaces."""
    d = matmul(hs.normal, p) - hs.offset
    return jnp.min(jnp.where(hs.valid, d, FAR))


def _corners(grid: DistanceGrid, p: jax.Array):
    nx, ny, nz = grid.shape
    local = matmul(grid.rot, p - grid.origin)
    g = local * grid.inv_spacing
    upper = jnp.asarray([nx - 1, ny - 1, nz - 1], p.dtype)
    gc = jnp.clip(g, 0.0, upper)
    i0 = jnp.minimum(jnp.floor(gc), upper - 1.0)
    f = gc - i0
    i0 = i0.astype(jnp.int32)
    base = (i0[0] * ny + i0[1]) * nz + i0[2]
    offs = jnp.asarray([0, 1, nz, nz + 1, ny * nz, ny * nz + 1, ny * nz + nz, ny * nz + nz + 1])
    c = grid.values[base + offs]  # (8, C): (dx, dy, dz) = 000 001 010 011 100 101 110 111
    return g, gc, f, c


def _trilinear(f, c):
    fx, fy, fz = f[0], f[1], f[2]
    c00 = c[0] + fz * (c[1] - c[0])
    c01 = c[2] + fz * (c[3] - c[2])
    c10 = c[4] + fz * (c[5] - c[4])
    c11 = c[6] + fz * (c[7] - c[6])
    c0 = c00 + fy * (c01 - c00)
    c1 = c10 + fy * (c11 - c10)
    value = c0 + fx * (c1 - c0)
    gx = c1 - c0
    gy = (c01 - c00) + fx * ((c11 - c10) - (c01 - c00))
    d_dz0 = (c[1] - c[0]) + fy * ((c[3] - c[2]) - (c[1] - c[0]))
    d_dz1 = (c[5] - c[4]) + fy * ((c[7] - c[6]) - (c[5] - c[4]))
    gz = d_dz0 + fx * (d_dz1 - d_dz0)
    return value, jnp.stack([gx, gy, gz])


def grid_distance(grid: DistanceGrid, p: jax.Array) -> jax.Array:
    """``()`` signed distance of ``p (3,)`` (trilinear inside the box, continued outside)."""
    g, gc, f, c = _corners(grid, p)
    value, _ = _trilinear(f, c[:, 0])
    return value + outside_distance(g, gc, grid.inv_spacing)


def outside_distance(g: jax.Array, gc: jax.Array, inv_spacing: jax.Array) -> jax.Array:
    """``()`` distance (m) from grid coordinates ``g`` to their clamp ``gc`` into the box: 0
    inside, with a zero (not NaN) gradient there."""
    sq = jnp.sum(((g - gc) / inv_spacing) ** 2)
    inside = sq <= 0
    return jnp.where(inside, 0.0, jnp.sqrt(jnp.where(inside, 1.0, sq)))


def grid_distance_and_normal(grid: DistanceGrid, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(d (), n (3,))``: signed distance and unit outward normal (direction from the closest
    surface point to ``p`` outside the object)."""
    g, gc, f, c = _corners(grid, p)
    value, grad_g = _trilinear(f, c[:, 0])
    if c.shape[1] == 4:  # stored exact normals (world frame), interpolated
        n_world = jnp.stack([_trilinear(f, c[:, k])[0] for k in (1, 2, 3)])
    else:  # gradient of the trilinear interpolant
        n_world = matmul(grid.rot.T, grad_g * grid.inv_spacing)
    n_world = n_world / jnp.maximum(jnp.linalg.norm(n_world), 1e-12)
    # Outside the box: step from the clamped point to its closest surface point, then to p.
    off_local = (g - gc) / grid.inv_spacing
    outside = jnp.sum(off_local**2) > 0
    surface = matmul(grid.rot.T, gc / grid.inv_spacing) + grid.origin - value * n_world
    v = p - surface
    dv = jnp.linalg.norm(v)
    d = jnp.where(outside, dv, value)
    n = jnp.where(outside, v / jnp.maximum(dv, 1e-12), n_world)
    return d, n


# ---------------------------------------------------------------------------- building


def grid_frame(lo: np.ndarray, hi: np.ndarray, shape=GRID_SHAPE, padding: float = PADDING):
    """Rotation, origin and spacing of a grid covering the box ``[lo, hi]`` plus ``padding``,
    its longest extent along the grid's last axis (a permutation of the world axes)."""
    lo = np.asarray(lo, np.float64) - padding
    hi = np.asarray(hi, np.float64) + padding
    ext = hi - lo
    order = np.argsort(ext, kind="stable")  # grid axis a <- world axis order[a]
    rot = np.zeros((3, 3))
    rot[np.arange(3), order] = 1.0
    if np.linalg.det(rot) < 0:  # keep a proper rotation: swap the two shorter axes
        order = order[[1, 0, 2]]
        rot = np.zeros((3, 3))
        rot[np.arange(3), order] = 1.0
    spacing = ext[order] / (np.asarray(shape) - 1)
    return rot, lo, spacing


def grid_nodes(rot, origin, spacing, shape=GRID_SHAPE) -> np.ndarray:
    """``(nx * ny * nz, 3)`` world positions of the grid nodes (C order)."""
    axes = [np.arange(n) * s for n, s in zip(shape, spacing, strict=True)]
    local = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return local @ rot + origin  # rot is orthonormal: world = rot^T local + origin


def cache_dir() -> pathlib.Path:
    """:func:`atr_jax.util.cache.cache_dir`: ``$ATR_JAX_CACHE`` (``~`` expanded) or ``~/.cache/atr_jax``."""
    return cache_lib.cache_dir()


def build_grid(
    sdf_points,
    lo,
    hi,
    *,
    key: str,
    shape=GRID_SHAPE,
    padding: float = PADDING,
    chunk: int = 1 << 16,
    cache: bool = True,
) -> DistanceGrid:
    """Sample an exact signed-distance function on a grid covering ``[lo, hi]``.

    Args:
      sdf_points: ``(N, 3) -> (N,)`` exact signed distance, or ``(N, 3) -> (N, 4)`` distance
        and unit outward normal (any array type), e.g. a jitted vmap of
        :func:`atr_jax.model.sdf.signed_distance`. With normals the grid interpolates them (better
        directions near edges than the gradient of the trilinear interpolant).
      lo, hi: ``(3,)`` bounding box of the geometry (m).
      key: a string that identifies the geometry (hashed with the grid settings for the cache).
      shape, padding: grid nodes and the margin around the box.
      chunk: points per call of ``sdf_points``.
      cache: read/write ``<cache_dir()>/grid-<sha256>.npz`` (verified on read:
        :func:`atr_jax.util.cache.load_grid`; one that does not verify is rebuilt).
    """
    rot, origin, spacing = grid_frame(lo, hi, shape, padding)
    ident = repr(
        (
            key,
            tuple(shape),
            float(padding),
            np.round(rot, 9).tolist(),
            np.round(origin, 9).tolist(),
            np.round(spacing, 12).tolist(),
        )
    )
    digest = hashlib.sha256(ident.encode()).hexdigest()[:24]
    path = cache_dir() / f"grid-{digest}.npz"
    values = cache_lib.load_grid(path, ident) if cache else None
    if values is not None and (values.ndim != 2 or values.shape[0] != int(np.prod(shape))):
        values = None
    if values is None:
        nodes = grid_nodes(rot, origin, spacing, shape).astype(np.float32)
        parts = [np.asarray(sdf_points(nodes[i : i + chunk])) for i in range(0, len(nodes), chunk)]
        values = np.concatenate(parts).astype(np.float32)
        values = values.reshape(len(nodes), -1)
        if cache:
            cache_lib.save_grid(path, values, ident)
    return DistanceGrid(
        rot=jnp.asarray(rot, jnp.float32),
        origin=jnp.asarray(origin, jnp.float32),
        inv_spacing=jnp.asarray(1.0 / spacing, jnp.float32),
        values=jnp.asarray(values, jnp.float32),
        shape=tuple(int(s) for s in shape),
    )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CellGrid:
    """A distance-only grid stored cell-major: row ``c`` holds the 8 corner values of cell
    ``c`` (float16), so a query is one contiguous 16-byte gather instead of 8 scattered ones
    (a CPU fetches one cache line instead of up to eight). Used for the penetration test (93 queries
    per state); same frame conventions as :class:`DistanceGrid`."""

    rot: jax.Array
    origin: jax.Array
    inv_spacing: jax.Array
    corners: jax.Array  # ((nx-1)(ny-1)(nz-1), 8) float16
    lipschitz: jax.Array  # () float32: cell_distance_lipschitz of the corners
    shape: tuple[int, int, int] = dataclasses.field(default=GRID_SHAPE, metadata=dict(static=True))


def to_cells(grid: DistanceGrid, dtype=jnp.float16) -> CellGrid:
    """Cell-major copy of a grid's distance channel (float16: ~1e-3 relative precision, i.e.
    <= 0.06 mm within the 60 mm margin)."""
    nx, ny, nz = grid.shape
    nodes = np.asarray(jnp.asarray(np.asarray(grid.values)[:, 0].reshape(nx, ny, nz), dtype))
    corners = np.stack(
        [
            nodes[dx : nx - 1 + dx, dy : ny - 1 + dy, dz : nz - 1 + dz]
            for dx in (0, 1)
            for dy in (0, 1)
            for dz in (0, 1)
        ],
        axis=-1,
    ).reshape(-1, 8)
    # the bound of the values the JAX kernel interpolates and of the native kernel's float16
    lip = cell_distance_lipschitz(nodes, grid.inv_spacing)
    if nodes.dtype != np.float16:
        lip = max(lip, cell_distance_lipschitz(nodes.astype(np.float16), grid.inv_spacing))
    return CellGrid(
        grid.rot,
        grid.origin,
        grid.inv_spacing,
        jnp.asarray(corners),
        jnp.asarray(lip, jnp.float32),
        grid.shape,
    )


def cell_distance_lipschitz(nodes: np.ndarray, inv_spacing: np.ndarray) -> float:
    """A Lipschitz constant ``L`` of :func:`cell_distance` over all of space for a grid of node
    values ``(nx, ny, nz)`` (as stored: float16-rounded for the cells) and ``inv_spacing``
    (1/m): ``|d(p) - d(q)| <= L |p - q|``, so every point within ``R`` of ``c`` has
    ``d >= d(c) - L R``. The native kernel uses it to clear a link's spheres with one query at
    their centre.

    Inside the box, the trilinear interpolant's derivative along axis ``a`` within a cell is a
    blend of the cell's four edge differences along ``a``: the largest, times ``inv_spacing[a]``,
    bounds it, and the root sum of squares of the three bounds bounds the gradient; ``L_T`` is
    the largest over cells. Outside, the query is ``T(P p) + |p - P p|`` with ``P`` the
    projection onto the box; as ``|P p - P q|^2 + |(p - P p) - (q - P q)|^2 <= |p - q|^2``,
    ``L = sqrt(L_T^2 + 1)`` holds everywhere (and >= 1 also covers the half-spaces' minimum).
    Computed in float64 and rounded up."""
    v = np.asarray(nodes, np.float32)  # differences of float16 values are exact in float32
    inv = np.asarray(inv_spacing, np.float64)

    def edge_max(axis: int) -> np.ndarray:
        """Per cell, the largest |difference| of its 4 edges along ``axis``."""
        d = np.abs(np.diff(v, axis=axis))
        for other in (a for a in range(3) if a != axis):
            lo = tuple(slice(None, -1) if a == other else slice(None) for a in range(3))
            hi = tuple(slice(1, None) if a == other else slice(None) for a in range(3))
            d = np.maximum(d[lo], d[hi])
        return d.astype(np.float64) * inv[axis]

    dx, dy, dz = edge_max(0), edge_max(1), edge_max(2)
    lt = float(np.sqrt(dx * dx + dy * dy + dz * dz).max())
    return float(
        np.nextafter(np.float32(np.sqrt(lt * lt + 1.0) * (1.0 + 1e-6)), np.float32(np.inf))
    )


def cell_distance(grid: CellGrid, p: jax.Array) -> jax.Array:
    """``()`` signed distance of ``p (3,)`` from a :class:`CellGrid` (as :func:`grid_distance`)."""
    nx, ny, nz = grid.shape
    g = matmul(grid.rot, p - grid.origin) * grid.inv_spacing
    upper = jnp.asarray([nx - 1, ny - 1, nz - 1], p.dtype)
    gc = jnp.clip(g, 0.0, upper)
    i0 = jnp.minimum(jnp.floor(gc), upper - 1.0)
    f = gc - i0
    i0 = i0.astype(jnp.int32)
    c = grid.corners[(i0[0] * (ny - 1) + i0[1]) * (nz - 1) + i0[2]].astype(p.dtype)
    value, _ = _trilinear(f, c)
    return value + outside_distance(g, gc, grid.inv_spacing)
