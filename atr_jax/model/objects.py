"""The eight objects of daily living and their structured obstacles (paper Sec. III-B, Figs. 4-5).

Every built-in object is defined once, as primitives (:mod:`atr_jax.model.sdf` ``Revolve`` /
``Extrude`` specs in metres, built from the profiles of ``spec/OBJECTS.md``). The same specs give

* ``mesh`` - a watertight ``trimesh.Trimesh`` (revolves with 96 sections, extrusions, and a
  manifold3d boolean union where an object has several primitives);
* ``field`` - the exact analytic :class:`~atr_jax.model.sdf.EdgeField` (mesh and field agree to the
  facet sagitta, < 0.05 mm);
* ``pieces`` - a hand-made convex decomposition for MJX collision (meshes collide as convex
  hulls, <= 64 vertices each): frusta for solids of revolution, angular sectors for hollow walls,
  prisms of convex polygon parts for extrusions. The union stays within 2 mm of the surface.

Frame: z up, lowest point at z = 0 (doorknob: z = 0 is the door face); revolved objects have
their axis on z. Masses are set explicitly (the meshes are solid envelopes); ``com`` is the volume
centroid of the solid envelope, i.e. uniform density - a documented approximation.

Obstacles (legality checks only, no contacts): a 0.6 x 0.6 x 0.03 m support plane with its top at
z = 0 under the bottles, can and stapler; none for the wrench (OBJECTS.md: "none or a table
plane, so both faces of the head stay free" - with a table under it, a flat 12 mm wrench has no
force-closure grasp at all: measured 0 of 32 planned grasps); a plug filling the cavity (5 mm above the rim) plus the base plane for the cup and bowl;
the door (same plate, top face at z = 0) for the doorknob.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import pathlib
from collections.abc import Sequence

import numpy as np
import trimesh

from atr_jax.model import sdf

NAMES = (
    "two_liter_bottle",
    "aerosol_can",
    "glass_bottle",
    "coffee_cup",
    "bowl",
    "doorknob",
    "stapler",
    "wrench",
)
MM = 1e-3
SECTIONS = 96  # revolve mesh segments: sagitta 0.04 mm at the bowl's 80.7 mm rim
PLANE_HALF = (0.3, 0.3, 0.015)  # support plane / door: 0.6 x 0.6 m, 30 mm thick
PLUG_RISE = 5 * MM  # cavity plugs stand this far above the rim
MAX_HULL_VERTICES = 64  # MJX maxhullvert
PLANE_MIN_EXTENT = 0.4  # m: an obstacle this wide in two directions is a table/door plane

# Masses (kg) from OBJECTS.md.
MASSES = {
    "two_liter_bottle": 2.100,
    "aerosol_can": 0.450,
    "glass_bottle": 0.550,
    "coffee_cup": 0.350,
    "bowl": 0.147,
    "doorknob": 0.200,
    "stapler": 0.450,
    "wrench": 0.252,
}

# (r, z) profiles in mm, from OBJECTS.md; each runs from the axis to the axis.
PROFILES = {
    "two_liter_bottle": [
        (0, 0), (38, 0), (50, 6), (54, 16), (54, 205), (53, 215), (50, 230), (43, 245),
        (33, 258), (22, 270), (15, 280), (13.9, 285), (16.5, 285.5), (16.5, 288), (13.9, 288),
        (13.9, 290), (15, 290), (15, 311), (0, 311),
    ],
    "aerosol_can": [
        (0, 0), (34.15, 0), (34.15, 3.2), (32.9, 3.2), (32.9, 195.2), (34.15, 195.2),
        (34.15, 198.4), (33.6, 198.4), (33.6, 231), (0, 231),
    ],
    "glass_bottle": [
        (0, 0), (26, 0), (29.5, 3), (30.5, 8), (30.5, 125), (29.5, 132), (26, 141), (20, 150),
        (15.5, 158), (14, 165), (12.5, 205), (12.5, 210), (13.2, 211), (13.2, 225), (16, 225),
        (16, 231), (0, 231),
    ],
    "doorknob": [
        (0, 0), (33.5, 0), (33.5, 2), (31, 7), (14, 9), (12, 9), (12, 30), (14, 33), (20, 37),
        (25, 42), (28, 48), (28.5, 52), (27.5, 58), (24, 63), (18, 66.5), (8, 67.5), (0, 67.5),
    ],
    "coffee_cup": [(0, 0), (38, 0), (41, 3), (41, 95), (35, 95), (35, 12), (33, 10), (0, 10)],
}  # fmt: skip
BOWL_OUTER = [
    (46, 0), (48, 3), (50, 5), (52.5, 8), (55.5, 11), (58, 14), (60.5, 17), (62.5, 20),
    (64.5, 23), (66, 27), (67.5, 30), (69, 33), (70.3, 36), (71.2, 40), (72, 44), (72.8, 48),
    (73.8, 50.5), (78, 52.5), (80.7, 54), (80.7, 55),
]  # fmt: skip
BOWL_PIECE_PARAMS = (1.1, 2.6, 0.8)  # wall-band thinning, sector chord, slab sagitta (mm)
BOWL_WALL, BOWL_FLOOR_Z, BOWL_UNDERSIDE_Z, BOWL_FOOT_R = 2.0, 3.0, 1.3, 44.0  # mm
WRENCH_HEAD = [(25, 0), (55, 6), (63, 18), (63, 38), (55, 52), (40, 58), (25, 58)]
WRENCH_FIXED_JAW = [(0, 6), (4, 2), (27, 0), (27, 24), (0, 24)]
WRENCH_MOVABLE_JAW = [(12, 45), (27, 45), (27, 58), (15, 58)]
WRENCH_HANDLE = [(55, 18.5), (191, 15), (191, 39), (55, 37.5)]
WRENCH_HEAD_T, WRENCH_HANDLE_T, WRENCH_DISC = 12.0, 5.0, (191.0, 27.0, 12.0)  # mm
# Stapler boxes (mm): (x0, x1, width, z0, z1), centred on y = 0.
STAPLER_BOXES = [
    (0, 200, 40, 0, 12),
    (140, 200, 34, 12, 47),
    (15, 200, 18, 28, 47),
    (8, 198, 36, 47, 65),
]
# Cup handle (mm): D-loop in the x-z plane, extruded +-7 in y.
CUP_HANDLE_OUTER, CUP_HANDLE_HOLE, CUP_HANDLE_HALF_Y = (38, 81, 12, 84, 18), (35, 69, 24, 72, 10), 7


@dataclasses.dataclass(frozen=True, eq=False)
class GraspObject:
    """A graspable object: geometry, inertial data, obstacles, fields and collision pieces.

    Attributes:
      name: object name.
      mesh: watertight surface (m).
      mass: kg (set explicitly, not volume x density).
      com: ``(3,)`` centre of mass (m): volume centroid of the solid envelope (uniform density).
      friction: Coulomb friction against the hand's pads (GraspIt's table: 1.0).
      max_radius: largest distance (m) from ``com`` to a mesh vertex (GraspIt's torque scale).
      obstacles: obstacle meshes (legality checks only).
      field: object SDF (:class:`~atr_jax.model.sdf.EdgeField` or :class:`~atr_jax.model.sdf.GridField`).
      obstacle_field: obstacles' SDF; an all-invalid field when there are none.
      pieces: convex pieces (<= 64 vertices each) for MJX collision.
    """

    name: str
    mesh: trimesh.Trimesh
    mass: float
    com: np.ndarray
    friction: float
    max_radius: float
    obstacles: list[trimesh.Trimesh]
    field: sdf.EdgeField | sdf.GridField
    obstacle_field: sdf.EdgeField | sdf.GridField
    pieces: list[trimesh.Trimesh]


# ----------------------------------------------------------------------------------------------
# Meshes from primitive specs


def _transform(rot: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """4x4 local-to-world matrix of a primitive (local = rot @ (p - origin))."""
    t = np.eye(4)
    t[:3, :3] = rot.T
    t[:3, 3] = origin
    return t


def _axis_chains(loop: np.ndarray) -> list[np.ndarray]:
    """Split a closed (r, z) loop at its axis edges into surface chains (axis to axis)."""
    n = len(loop)
    on = np.abs(loop[:, 0]) < 1e-12
    axis_edge = on & np.roll(on, -1)
    if not axis_edge.any():
        return [np.concatenate([loop, loop[:1]])]  # closed ring (torus-like)
    chains, start = [], int(np.flatnonzero(axis_edge)[0]) + 1
    chain = [loop[start % n]]
    for k in range(1, n + 1):
        i = (start + k) % n
        chain.append(loop[i])
        if axis_edge[i]:
            if len(chain) > 1:
                chains.append(np.array(chain))
            chain = [loop[(i + 1) % n]]
    return [c for c in chains if len(c) > 1]


def _shapely_region(loops):
    from shapely.geometry import Polygon

    geom = Polygon(loops[0])
    for loop in loops[1:]:
        geom = geom.symmetric_difference(Polygon(loop))  # even-odd fill
    return geom


def prim_mesh(prim: sdf.Revolve | sdf.Extrude, sections: int = SECTIONS) -> trimesh.Trimesh:
    """Watertight mesh of one primitive spec (metres, world frame)."""
    if isinstance(prim, sdf.Revolve):
        parts = []
        for loop in prim.loops:
            for chain in _axis_chains(loop):
                m = trimesh.creation.revolve(chain, sections=sections)
                if m.volume < 0:
                    m.invert()
                parts.append(m)
        mesh = trimesh.util.concatenate(parts)
    else:
        geom = _shapely_region(prim.loops)
        polys = list(geom.geoms) if hasattr(geom, "geoms") else [geom]
        h = prim.half_thickness
        parts = [trimesh.creation.extrude_polygon(p, 2 * h) for p in polys]
        mesh = trimesh.util.concatenate(parts)
        mesh.apply_translation((0.0, 0.0, -h))
    mesh.apply_transform(_transform(prim.rot, prim.origin))
    return mesh


def mesh_union(meshes: Sequence[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union (manifold3d engine) of watertight meshes; one mesh is returned as is."""
    if len(meshes) == 1:
        return meshes[0]
    return trimesh.boolean.union(list(meshes), engine="manifold")


# ----------------------------------------------------------------------------------------------
# Convex pieces


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    hull = trimesh.convex.convex_hull(np.asarray(points, np.float64))
    if len(hull.vertices) > MAX_HULL_VERTICES:
        raise ValueError(f"pieces: hull has {len(hull.vertices)} > {MAX_HULL_VERTICES} vertices")
    return hull


def _segments_for(r: float, sagitta: float = 0.3 * MM, cap: int = 32) -> int:
    """Polygon sides (multiple of 4, <= cap) whose inscribed sagitta at radius r is <= sagitta."""
    if r <= sagitta:
        return 4
    n = math.ceil(math.pi / math.acos(1.0 - sagitta / r))
    return int(min(cap, 4 * math.ceil(n / 4)))


def _ring(r: float, z: float, n: int, th0: float = 0.0, th1: float = 2 * math.pi, closed=True):
    if r < 1e-12:
        return np.array([[0.0, 0.0, z]])
    th = np.linspace(th0, th1, n, endpoint=not closed)
    return np.stack([r * np.cos(th), r * np.sin(th), np.full_like(th, z)], -1)


def frustum_pieces(chain_mm, z_range=None) -> list[trimesh.Trimesh]:
    """Frusta between consecutive vertices of a z-monotone (r, z) chain (mm) from the axis."""
    chain = np.asarray(chain_mm, np.float64) * MM
    out = []
    for (r0, z0), (r1, z1) in zip(chain[:-1], chain[1:], strict=True):
        if z1 < z0 - 1e-12:
            raise ValueError("chain: frustum_pieces needs a z-monotone profile")
        if z1 - z0 < 1e-9 or (z_range and not (z_range[0] <= z0 and z1 <= z_range[1])):
            continue
        n = _segments_for(max(r0, r1))
        out.append(_hull(np.concatenate([_ring(r0, z0, n), _ring(r1, z1, n)])))
    return out


def sector_pieces(poly_mm, chord_mm: float, sub: int = 2) -> list[trimesh.Trimesh]:
    """A convex (r, z) polygon (mm, off the axis) revolved in angular sectors.

    Each piece is the hull of the polygon at ``sub + 1`` angles; the number of sectors keeps the
    inner chord (which cuts into the cavity) within ``chord_mm`` at the polygon's largest radius.
    """
    poly = np.asarray(poly_mm, np.float64) * MM
    r_max = poly[:, 0].max()
    n_sec = math.ceil(math.pi / math.acos(1.0 - chord_mm * MM / r_max))
    if len(poly) * (sub + 1) > MAX_HULL_VERTICES:
        raise ValueError(f"poly: {len(poly)} vertices x {sub + 1} angles > {MAX_HULL_VERTICES}")
    out = []
    for k in range(n_sec):
        th = np.linspace(2 * math.pi * k / n_sec, 2 * math.pi * (k + 1) / n_sec, sub + 1)
        pts = [np.stack([r * np.cos(th), r * np.sin(th), np.full_like(th, z)], -1) for r, z in poly]
        out.append(_hull(np.concatenate(pts)))
    return out


def convex_parts(geom, tol: float = 1e-9) -> list:
    """Convex parts of a shapely polygon (holes allowed): constrained Delaunay triangulation,
    then greedy Hertel-Mehlhorn merging of neighbours whose union is convex (area test)."""
    import shapely

    tris = list(shapely.constrained_delaunay_triangles(geom).geoms)
    parts = [t for t in tris if t.area > 1e-18]
    merged = True
    while merged:
        merged = False
        for i in range(len(parts)):
            for j in range(i + 1, len(parts)):
                if parts[i].distance(parts[j]) > 1e-12:
                    continue
                both = parts[i].union(parts[j])
                if both.geom_type != "Polygon" or both.length == 0:
                    continue
                if both.convex_hull.area - both.area <= tol * max(both.area, 1e-18):
                    parts[i] = both.convex_hull.simplify(0)
                    parts.pop(j)
                    merged = True
                    break
            if merged:
                break
    return parts


def prism_pieces(prim: sdf.Extrude) -> list[trimesh.Trimesh]:
    """Convex parts of an extruded primitive, as prisms in the world frame."""
    out = []
    for part in convex_parts(_shapely_region(prim.loops)):
        xy = np.asarray(part.exterior.coords)[:-1]
        h = prim.half_thickness
        pts = np.concatenate([np.c_[xy, np.full(len(xy), -h)], np.c_[xy, np.full(len(xy), h)]])
        out.append(_hull(pts @ prim.rot + prim.origin))  # local -> world: rot.T @ x + origin
    return out


# ----------------------------------------------------------------------------------------------
# The eight objects


def _revolve_mm(points_mm, origin_mm=(0, 0, 0)) -> sdf.Revolve:
    return sdf.Revolve((np.asarray(points_mm, np.float64) * MM,), origin=np.asarray(origin_mm) * MM)


def _plane(center_xy=(0.0, 0.0)) -> sdf.Extrude:
    return sdf.box((center_xy[0], center_xy[1], -PLANE_HALF[2]), PLANE_HALF)


def _rounded_rect(x0, x1, y0, y1, radius, arc_segments=3) -> np.ndarray:
    """Rounded rectangle loop (CCW), ``arc_segments`` chords per 90-degree corner."""
    corners = [(x1 - radius, y0 + radius, -90), (x1 - radius, y1 - radius, 0)]
    corners += [(x0 + radius, y1 - radius, 90), (x0 + radius, y0 + radius, 180)]
    pts = []
    for cx, cy, start in corners:
        for k in range(arc_segments + 1):
            a = math.radians(start + 90.0 * k / arc_segments)
            pts.append((cx + radius * math.cos(a), cy + radius * math.sin(a)))
    return np.array(pts)


def _bowl_region():
    """The bowl's (r, z) region (mm, shapely): 2 mm wall offset inward from the outer surface,
    a 1.7 mm floor plate (z 1.3-3) recessed inside a 2 mm foot ring (r 44-46)."""
    from shapely.geometry import LineString, Polygon, box

    wall = LineString(BOWL_OUTER).buffer(BOWL_WALL, single_sided=True, join_style="mitre")
    wall = wall.intersection(box(0, 0, 200, BOWL_OUTER[-1][1]))  # clip the lip's offset at z=55
    plate = Polygon(
        [(0, BOWL_UNDERSIDE_Z), (BOWL_FOOT_R, BOWL_UNDERSIDE_Z), (BOWL_FOOT_R, 0), BOWL_OUTER[0],
         BOWL_OUTER[1], (0, BOWL_FLOOR_Z)]
    )  # fmt: skip
    return wall.union(plate).simplify(0.01)


def _loop_mm(geom) -> np.ndarray:
    return np.asarray(geom.exterior.coords)[:-1] * MM


@dataclasses.dataclass(frozen=True)
class _Spec:
    prims: list
    obstacles: list
    pieces: list


def _spec(name: str) -> _Spec:
    plane = _plane()
    if name in ("two_liter_bottle", "aerosol_can", "glass_bottle", "doorknob"):
        prof = PROFILES[name]
        return _Spec([_revolve_mm(prof)], [plane], frustum_pieces(prof))
    if name == "coffee_cup":
        from shapely.geometry import Polygon

        x0, x1, z0, z1, rad = CUP_HANDLE_OUTER
        outer = Polygon(_rounded_rect(x0, x1, z0, z1, rad))
        hole = Polygon(_rounded_rect(*CUP_HANDLE_HOLE))
        handle_2d = outer.difference(hole)  # a C: the hole breaks into the cup wall at x < 38
        rot = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # local (x, y, z) = (x, z, -y)
        loops = [np.asarray(handle_2d.exterior.coords)[:-1] * MM]
        loops += [np.asarray(i.coords)[:-1] * MM for i in handle_2d.interiors]
        handle = sdf.Extrude(loops, CUP_HANDLE_HALF_Y * MM, rot=rot)
        body = _revolve_mm(PROFILES[name])
        r_in, z_rim = 35.0, 95.0
        plug = _revolve_mm(
            [(0, 10), (33, 10), (35, 12), (35, z_rim + PLUG_RISE / MM), (0, z_rim + PLUG_RISE / MM)]
        )
        # Pieces: solid base (z 0-10), 16 wall sectors (inner chord 0.67 mm), handle prisms. The
        # 2 mm floor chamfer (33,10)-(35,12) is left out (<= 1 mm off the surface).
        base = frustum_pieces([(0, 0), (38, 0), (41, 3), (41, 10), (0, 10)])
        wall = sector_pieces([(r_in, 10), (41, 10), (41, z_rim), (r_in, z_rim)], chord_mm=0.7)
        return _Spec([body, handle], [plug, plane], base + wall + prism_pieces(handle))
    if name == "bowl":
        from shapely.geometry import Point, box

        region = _bowl_region()
        top = BOWL_OUTER[-1][1] + PLUG_RISE / MM
        cavity = box(0, BOWL_FLOOR_Z, _bowl_inner_rim(region), top).difference(region)
        if cavity.geom_type != "Polygon":  # drop the pocket under the lip, keep the axis part
            cavity = next(g for g in cavity.geoms if g.intersects(Point(0, 0.5 * top)))
        return _Spec(
            [sdf.Revolve((_loop_mm(region),))],
            [sdf.Revolve((_loop_mm(cavity.simplify(0.01)),)), plane],
            _bowl_pieces(),
        )
    if name == "stapler":
        prims, pieces = [], []
        for x0, x1, width, z0, z1 in STAPLER_BOXES:
            c = np.array([(x0 + x1) / 2, 0.0, (z0 + z1) / 2]) * MM
            half = np.array([(x1 - x0) / 2, width / 2, (z1 - z0) / 2]) * MM
            prims.append(sdf.box(c, half))
            pieces += prism_pieces(prims[-1])
        return _Spec(prims, [_plane((0.1, 0.0))], pieces)
    if name == "wrench":
        mid = WRENCH_HEAD_T / 2
        prims = [
            sdf.Extrude((np.asarray(p, float) * MM,), t / 2 * MM, origin=(0, 0, mid * MM))
            for p, t in (
                (WRENCH_HEAD, WRENCH_HEAD_T),
                (WRENCH_FIXED_JAW, WRENCH_HEAD_T),
                (WRENCH_MOVABLE_JAW, WRENCH_HEAD_T),
                (WRENCH_HANDLE, WRENCH_HANDLE_T),
            )
        ]
        pieces = [pc for p in prims for pc in prism_pieces(p)]
        cx, cy, rad = WRENCH_DISC
        ht = WRENCH_HANDLE_T / 2
        # The end disc is a revolved rectangle (exact circle) with its axis along z.
        disc = _revolve_mm([(0, -ht), (rad, -ht), (rad, ht), (0, ht)], origin_mm=(cx, cy, mid))
        prims.append(disc)
        n = _segments_for(rad * MM)
        ring = np.concatenate([_ring(rad * MM, -ht * MM, n), _ring(rad * MM, ht * MM, n)])
        pieces.append(_hull(ring + disc.origin))
        return _Spec(prims, [], pieces)
    raise ValueError(f"name: unknown object {name!r}; expected one of {NAMES}")


def _bowl_inner_rim(region) -> float:
    """Radius (mm) where the bowl's inner surface meets the rim top."""
    xy = np.asarray(region.exterior.coords)
    top = xy[np.abs(xy[:, 1] - BOWL_OUTER[-1][1]) < 1e-6]
    return float(top[:, 0].min())


def _bowl_pieces() -> list[trimesh.Trimesh]:
    """Bowl: a base frustum (fills the 1.3 mm foot recess) plus the wall in z-slabs x sectors.

    The wall pieces use a band thinned by ``shift`` (offset 2 - shift instead of 2 mm): each
    hull's inner chord then cuts into the cavity by at most (chord + slab sagitta - shift) while
    sector ends miss at most ``shift`` of the wall - balancing both sides of the 2 mm bar with
    far fewer pieces.
    """
    from shapely.geometry import LineString, box

    shift, chord, slab_tol = BOWL_PIECE_PARAMS  # mm
    band = LineString(BOWL_OUTER).buffer(BOWL_WALL - shift, single_sided=True, join_style="mitre")
    pieces = frustum_pieces([(0, 0), BOWL_OUTER[0], BOWL_OUTER[1], (0, BOWL_OUTER[1][1])])
    z_levels = sorted({z for _, z in BOWL_OUTER if z >= BOWL_OUTER[1][1]})
    rim = BOWL_OUTER[-1][1]

    def slab(z0, z1):
        part = band.intersection(box(0, z0, 200, z1))
        hull = part.convex_hull
        xy = np.asarray(part.exterior.coords) if part.geom_type == "Polygon" else None
        if xy is None:
            return hull, np.inf
        return hull, max(hull.exterior.distance(_pt(p)) for p in xy)

    i = 0
    while i < len(z_levels) - 1:
        j = i + 1
        while j + 1 < len(z_levels) and slab(z_levels[i], z_levels[j + 1])[1] <= slab_tol:
            j += 1
        z1 = rim if j == len(z_levels) - 1 else z_levels[j]
        hull = slab(z_levels[i], z1)[0].simplify(0.05)
        poly = np.asarray(hull.exterior.coords)[:-1]
        pieces += sector_pieces(poly, chord_mm=chord, sub=3)
        i = j
    return pieces


def _pt(xy):
    from shapely.geometry import Point

    return Point(float(xy[0]), float(xy[1]))


def _finish(name, mesh, mass, friction, obstacles_prims, field, pieces, obstacle_field=None):
    if not mesh.is_watertight:
        raise ValueError(f"mesh: {name} is not watertight")
    com = np.asarray(mesh.center_mass, np.float64)
    max_radius = float(np.linalg.norm(mesh.vertices - com, axis=1).max())
    # primitives are meshed; mesh obstacles (load_mesh) come with their obstacle_field
    obstacles = [o if isinstance(o, trimesh.Trimesh) else prim_mesh(o) for o in obstacles_prims]
    if obstacle_field is None:
        obstacle_field = sdf.make_field(obstacles_prims)
    return GraspObject(
        name=name,
        mesh=mesh,
        mass=float(mass),
        com=com,
        friction=float(friction),
        max_radius=max_radius,
        obstacles=obstacles,
        field=field,
        obstacle_field=obstacle_field,
        pieces=list(pieces),
    )


@functools.cache
def _load_cached(name: str) -> GraspObject:
    spec = _spec(name)
    mesh = mesh_union([prim_mesh(p) for p in spec.prims])
    field = sdf.make_field(spec.prims)
    return _finish(name, mesh, MASSES[name], 1.0, spec.obstacles, field, spec.pieces)


def load(name: str, friction: float | None = None) -> GraspObject:
    """Load a built-in object by name (cached); ``friction`` overrides the default mu = 1.0."""
    if name not in NAMES:
        raise ValueError(f"name: unknown object {name!r}; expected one of {NAMES}")
    obj = _load_cached(name)
    if friction is not None:
        _check_friction(friction)
        obj = dataclasses.replace(obj, friction=float(friction))
    return obj


def _check_friction(friction) -> None:
    if not (isinstance(friction, (int, float, np.number)) and math.isfinite(friction)):
        raise ValueError(f"friction: must be a finite number >= 0, got {friction!r}")
    if not friction >= 0:
        raise ValueError(f"friction: must be >= 0, got {friction}")


# User meshes are checked against these limits (load_mesh).
MAX_EXTENT = 2.0  # m: a larger object is not hand-sized; most likely the file is in mm or cm
MAX_FACES = 200_000  # the SDF grid and the convex pieces cost ~ faces (see load_mesh)


# ----------------------------------------------------------------------------------------------
# User meshes


def _split_pieces(mesh: trimesh.Trimesh, max_pieces: int, fill_tol: float) -> list[trimesh.Trimesh]:
    """Recursive bisection: split a part along its longest side until its convex hull is within
    ``fill_tol`` (relative volume) of the part, or ``max_pieces`` is reached."""
    from trimesh.intersections import slice_mesh_plane

    queue = [mesh]
    done: list[trimesh.Trimesh] = []
    while queue:
        part = queue.pop(0)
        hull = part.convex_hull
        excess = hull.volume / max(part.volume, 1e-18) - 1.0
        if excess <= fill_tol or len(done) + len(queue) + 2 > max_pieces:
            done.append(part)
            continue
        lo, hi = part.bounds
        axis = int(np.argmax(hi - lo))
        normal = np.eye(3)[axis]
        origin = 0.5 * (lo + hi)
        halves = [slice_mesh_plane(part, s * normal, origin, cap=True) for s in (1.0, -1.0)]
        halves = [h for h in halves if len(h.faces) and h.volume > 1e-15]
        if len(halves) < 2:
            done.append(part)
        else:
            queue += halves
    return [_reduce_hull(p.vertices) for p in done]


def _reduce_hull(points: np.ndarray) -> trimesh.Trimesh:
    """Convex hull of ``points``, thinned to <= 64 vertices by farthest-point sampling."""
    hull = trimesh.convex.convex_hull(points)
    v = np.asarray(hull.vertices)
    if len(v) <= MAX_HULL_VERTICES:
        return hull
    keep = [int(np.argmax(np.linalg.norm(v - v.mean(0), axis=1)))]
    dist = np.linalg.norm(v - v[keep[0]], axis=1)
    while len(keep) < MAX_HULL_VERTICES:
        keep.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(v - v[keep[-1]], axis=1))
    return trimesh.convex.convex_hull(v[keep])


@dataclasses.dataclass(frozen=True)
class MeshOptions:
    """How :func:`load_mesh` turns a mesh into an object.

    Attributes:
      resolution, padding: grid of :func:`~atr_jax.model.sdf.grid_from_mesh` (cells per side, m of
        margin around the mesh).
      max_pieces, fill_tol: the convex decomposition's bisection stops when hull volume
        <= (1 + fill_tol) x part volume, or at ``max_pieces`` pieces.
      max_faces: refuse a larger mesh (None: no limit). The SDF grid costs
        ``resolution^3 x faces`` point-triangle tests (a progress bar shows on a terminal
        when it takes long).
    """

    resolution: int = 64
    padding: float = 0.01
    max_pieces: int = 16
    fill_tol: float = 0.05
    max_faces: int | None = MAX_FACES


def load_mesh(
    path_or_mesh: str | pathlib.Path | trimesh.Trimesh,
    name: str | None = None,
    mass: float = 0.3,
    friction: float = 1.0,
    com=None,
    obstacles: Sequence[sdf.Revolve | sdf.Extrude | trimesh.Trimesh] = (),
    scale: float = 1.0,
    options: MeshOptions = MeshOptions(),
) -> GraspObject:
    """A :class:`GraspObject` from a user mesh: :class:`~atr_jax.model.sdf.GridField` SDF (cached) and a
    convex decomposition by recursive bisection (no coacd needed).

    Args:
      path_or_mesh: a mesh file trimesh can read, or a ``trimesh.Trimesh``; must be watertight.
      name: defaults to the file stem (or "mesh").
      mass: kg. friction: mu. com: ``(3,)`` m, default the volume centroid.
      obstacles: analytic obstacle primitives (``sdf.box`` etc.: an exact :class:`EdgeField`)
        or watertight meshes (m; then all of them, primitives meshed, are meshes: the bounded
        ones make one :class:`~atr_jax.model.sdf.GridField` of their union, and at most one table-
        or door-sized one, two sides >= 0.4 m, is a half-space).
      scale: multiply vertices (e.g. 1e-3 for a mesh in mm).
      options: :class:`MeshOptions` (SDF grid, convex decomposition, face limit: default
        :data:`MAX_FACES`).

    Raises:
      ValueError: naming the argument, for a non-finite or non-positive ``scale``/``mass``, a
        non-finite or negative ``friction``, NaN/inf vertices, no faces, more than
        ``options.max_faces`` faces, a mesh not watertight, or one larger than :data:`MAX_EXTENT`
        (2 m) across after scaling - a hand-sized object in metres; the message suggests
        ``scale=1e-3`` where the numbers read as millimetres.
    """
    if not (isinstance(mass, (int, float, np.number)) and math.isfinite(mass) and mass > 0):
        raise ValueError(f"mass: must be a finite number > 0, got {mass!r}")
    _check_friction(friction)
    mesh, name = _checked_mesh(path_or_mesh, name, scale, options.max_faces)
    field = sdf.grid_from_mesh(mesh, resolution=options.resolution, padding=options.padding)
    pieces = _split_pieces(mesh, options.max_pieces, options.fill_tol)
    prims = [o for o in obstacles if not isinstance(o, trimesh.Trimesh)]
    if len(prims) == len(obstacles):
        obj = _finish(name, mesh, mass, friction, prims, field, pieces)
    else:  # mesh obstacles: one grid of the bounded ones; a table-sized one is a half-space
        meshes = [prim_mesh(p) for p in prims]
        for i, o in enumerate(obstacles):
            if isinstance(o, trimesh.Trimesh):
                meshes.append(_checked_mesh(o, f"obstacles[{i}]", 1.0, options.max_faces)[0])
        obj = _finish(
            name, mesh, mass, friction, meshes, field, pieces, _obstacle_grid(meshes, options)
        )
    if com is not None:
        com = np.asarray(com, np.float64).reshape(3)
        max_radius = float(np.linalg.norm(mesh.vertices - com, axis=1).max())
        obj = dataclasses.replace(obj, com=com, max_radius=max_radius)
    return obj


def _obstacle_grid(meshes: list[trimesh.Trimesh], options: MeshOptions):
    """The obstacle field of mesh obstacles: a :class:`~atr_jax.model.sdf.GridField` of the union of
    the bounded ones (an all-invalid field when there are none). A table- or door-sized one
    (two sides >= ``scene.PLANE_MIN_EXTENT``) is left to the scene's single half-space slot."""
    planes = [m for m in meshes if np.sort(m.extents)[1] >= PLANE_MIN_EXTENT]
    if len(planes) > 1:
        raise ValueError(
            f"obstacles: at most one table- or door-sized obstacle (two sides >= "
            f"{PLANE_MIN_EXTENT} m: a plane), got {len(planes)}"
        )
    bounded = [m for m in meshes if np.sort(m.extents)[1] < PLANE_MIN_EXTENT]
    if not bounded:
        return sdf.empty_field()
    both = mesh_union(bounded)
    return sdf.grid_from_mesh(both, resolution=options.resolution, padding=options.padding)


def _checked_mesh(path_or_mesh, name, scale, max_faces) -> tuple[trimesh.Trimesh, str]:
    """The scaled mesh and its name, after the checks of :func:`load_mesh` (``ValueError``)."""
    if not (isinstance(scale, (int, float, np.number)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: must be a finite number > 0, got {scale!r}")
    if isinstance(path_or_mesh, trimesh.Trimesh):
        mesh = path_or_mesh.copy()
        name = name or "mesh"
    else:
        path = pathlib.Path(path_or_mesh)
        try:
            mesh = trimesh.load(path, force="mesh")
        except Exception as e:  # noqa: BLE001  (trimesh raises many types for a bad file)
            raise ValueError(f"path_or_mesh: cannot read mesh {str(path)!r}: {e}") from None
        name = name or path.stem
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"path_or_mesh: mesh {name!r} has no faces")
    if max_faces is not None and len(mesh.faces) > max_faces:
        raise ValueError(
            f"path_or_mesh: mesh {name!r} has {len(mesh.faces):,} faces, more than "
            f"max_faces={max_faces:,}; simplify it first (e.g. trimesh's "
            "simplify_quadric_decimation) or pass a larger max_faces"
        )
    finite = np.isfinite(np.asarray(mesh.vertices, np.float64)).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise ValueError(
            f"path_or_mesh: mesh {name!r} has {int((~finite).sum())} vertices with NaN or "
            f"infinite coordinates (first: vertex {i} = {np.asarray(mesh.vertices)[i].tolist()})"
        )
    if scale != 1.0:
        mesh.apply_scale(scale)
    extent = float(np.max(mesh.extents))
    if not extent > 0:
        raise ValueError(f"path_or_mesh: mesh {name!r} has zero size")
    if extent > MAX_EXTENT:
        hint = next(
            (f"scale={f * scale:g} ({unit}: {extent * f * 1e3:.1f} mm)"
             for f, unit in ((1e-3, "millimetres"), (1e-2, "centimetres"))
             if extent * f <= MAX_EXTENT),
            "a smaller scale",
        )  # fmt: skip
        raise ValueError(
            f"path_or_mesh: mesh {name!r} is {extent:.4g} m across (largest side), more than "
            f"the {MAX_EXTENT:g} m of a hand-sized object; the mesh is in metres x scale - if "
            f"its file is in millimetres, pass {hint}"
        )
    if not mesh.is_watertight:
        raise ValueError(f"path_or_mesh: mesh {name!r} is not watertight")
    centred = np.asarray(mesh.vertices, np.float64) - np.asarray(mesh.vertices).mean(0)
    flat = np.linalg.svd(centred, compute_uv=False)[-1] <= 1e-9 * extent * np.sqrt(len(centred))
    if flat or not abs(float(mesh.volume)) > (1e-6 * extent) ** 3:
        where = "" if isinstance(path_or_mesh, trimesh.Trimesh) else f" ({str(path_or_mesh)!r})"
        raise ValueError(
            f"path_or_mesh: mesh {name!r}{where} encloses no volume (watertight but flat: "
            f"volume {float(mesh.volume):.3g} m^3)"
        )
    return mesh, name


# ----------------------------------------------------------------------------------------------
# Objects of a run config: built-in names and mesh objects

MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf")
DEFAULT_MASS = 0.3  # kg, a mesh object's mass unless set
DEFAULT_FRICTION = 1.0  # GraspIt's table, as the built-in objects


@dataclasses.dataclass(frozen=True)
class MeshObject:
    """A user object of a run config (``objects`` entry given as a table): a mesh file and its
    physical facts. Paths are absolute once read from a config (relative ones are resolved
    against the config file's folder, or the working directory).

    Attributes:
      name: the object's name in reports (default: the mesh file's stem); not a built-in name.
      mesh: watertight mesh file (any format trimesh reads), in metres x ``scale``.
      mass: kg. friction: Coulomb friction against the pads. scale: multiplies the vertices
        (e.g. 0.001 for a file in millimetres; obstacles are scaled alike).
      obstacles: watertight obstacle mesh files (legality checks only; see :func:`load_mesh`).
    """

    name: str
    mesh: str
    mass: float = DEFAULT_MASS
    friction: float = DEFAULT_FRICTION
    scale: float = 1.0
    obstacles: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["obstacles"] = list(self.obstacles)
        return d


def entry_name(entry: str | MeshObject) -> str:
    """The object name of a config ``objects`` entry."""
    return entry if isinstance(entry, str) else entry.name


def stream_index(entry: str | MeshObject) -> int:
    """The number folded into the iteration key for an object's chains (``atr.run``): a built-in
    object's index in :data:`NAMES` (as in every earlier version), a mesh object's
    ``len(NAMES) + sha256(name) mod (2**32 - len(NAMES))`` - its own stream, kept when other
    objects are added to or removed from the run."""
    if isinstance(entry, str):
        return NAMES.index(entry)
    h = int.from_bytes(hashlib.sha256(entry.name.encode()).digest()[:8], "big")
    return len(NAMES) + h % ((1 << 32) - len(NAMES))


def file_digests(entries) -> dict[str, str]:
    """SHA-256 (hex) of every mesh and obstacle file of the :class:`MeshObject` entries in
    ``entries``, by path (a run records them, so that a resume notices a changed file)."""
    paths = [p for e in entries if isinstance(e, MeshObject) for p in (e.mesh, *e.obstacles)]
    return {p: hashlib.sha256(pathlib.Path(p).read_bytes()).hexdigest() for p in paths}


def _file_key(path: str) -> tuple:
    st = pathlib.Path(path).stat()
    return (str(path), st.st_mtime_ns, st.st_size)


@functools.cache
def _checked_file(key: tuple, scale: float, what: str) -> trimesh.Trimesh:
    return _checked_mesh(key[0], what, scale, MAX_FACES)[0]


def check_entry(entry: str | MeshObject, where: str = "config.objects") -> None:
    """Check that a config entry can be loaded, before any set-up: a mesh object's mesh and
    obstacles are read, finite, at most :data:`MAX_FACES` faces, hand-sized and watertight,
    with at most one table-sized obstacle. Raises ``ValueError`` naming ``where`` and the field
    (e.g. ``config.objects[1].mesh: mesh 'cup' is not watertight``)."""
    if isinstance(entry, str):
        return
    meshes = []
    for field, path in [("mesh", entry.mesh)] + [
        (f"obstacles[{j}]", o) for j, o in enumerate(entry.obstacles)
    ]:
        try:
            meshes.append(_checked_file(_file_key(path), float(entry.scale), path))
        except OSError as e:
            raise ValueError(f"{where}.{field}: cannot read {path!r} ({e.strerror or e})") from None
        except ValueError as e:
            msg = str(e).split(": ", 1)[-1]
            raise ValueError(f"{where}.{field}: {msg}") from None
    planes = [m for m in meshes[1:] if np.sort(m.extents)[1] >= PLANE_MIN_EXTENT]
    if len(planes) > 1:
        raise ValueError(
            f"{where}.obstacles: at most one table- or door-sized obstacle (two sides >= "
            f"{PLANE_MIN_EXTENT} m: a plane), got {len(planes)}"
        )


def entry_facts(entry: str | MeshObject) -> dict:
    """A config entry's size and mass, cheaply (a mesh object's checked mesh, cached; a
    built-in object's own, cached): ``{"name", "extents": [x, y, z] m, "mass": kg}``. Raises
    as :func:`check_entry`."""
    if isinstance(entry, str):
        obj = load(entry)
        return {"name": entry, "extents": np.asarray(obj.mesh.extents).tolist(), "mass": obj.mass}
    check_entry(entry)
    mesh = _checked_file(_file_key(entry.mesh), float(entry.scale), entry.mesh)
    return {"name": entry.name, "extents": np.asarray(mesh.extents).tolist(), "mass": entry.mass}


def check_entries(entries, where: str = "config.objects") -> None:
    """:func:`check_entry` of every entry of a config's ``objects``, each named
    ``where[i]``: a run's meshes are checked before anything is set up or written."""
    for i, entry in enumerate(entries):
        check_entry(entry, f"{where}[{i}]")


@functools.cache
def _load_entry_cached(entry: MeshObject, key: tuple) -> GraspObject:
    obstacles = []
    for path in entry.obstacles:
        m = trimesh.load(path, force="mesh")
        m.apply_scale(entry.scale)
        obstacles.append(m)
    return load_mesh(
        entry.mesh,
        name=entry.name,
        mass=entry.mass,
        friction=entry.friction,
        obstacles=obstacles,
        scale=entry.scale,
    )


def load_entry(entry: str | MeshObject, friction: float | None = None) -> GraspObject:
    """The :class:`GraspObject` of a config ``objects`` entry (cached): a built-in name through
    :func:`load`, a :class:`MeshObject` through :func:`load_mesh` (its grid is cached on disk
    too); ``friction`` overrides the object's own."""
    if isinstance(entry, str):
        return load(entry, friction=friction)
    key = tuple(_file_key(p) for p in (entry.mesh, *entry.obstacles))
    obj = _load_entry_cached(entry, key)
    if friction is not None:
        _check_friction(friction)
        obj = dataclasses.replace(obj, friction=float(friction))
    return obj
