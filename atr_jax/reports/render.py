"""Pictures of the hand, the objects and grasps (paper Figs. 2, 4-7).

Pictures of the hand, the objects and grasps (paper Figs. 2 and 6 - hand postures; Figs. 4-5 -
objects with their obstacles; Fig. 7 - one grasp per object).

Every picture is drawn from one MuJoCo model (:func:`render_model`: the hand of
:func:`~atr_jax.model.hand.build_hand_spec`, or of any hand as
:meth:`atr_jax.model.hand_model.HandModel.spec`, plus the object's exact mesh and its obstacles as
visual geoms) after ``mj_kinematics``. Two back ends draw it:

* ``"mujoco"`` - MuJoCo's offscreen OpenGL renderer (:class:`mujoco.Renderer`). Needs a GL back
  end, e.g. ``MUJOCO_GL=egl`` on a GPU machine (set before ``mujoco`` is imported);
* ``"matplotlib"`` - a 3-D matplotlib drawing of the same geoms (``geom_type``, ``geom_size``,
  ``geom_xpos``, ``geom_xmat``, the model's mesh vertices and faces) as one depth-sorted,
  Lambert-shaded polygon collection. Needs nothing beyond the pip install.

``backend="auto"`` takes MuJoCo when :func:`gl_available` and matplotlib otherwise.

**Any hand**: where a function takes ``geometry``, it takes the paper hand's
:class:`~atr_jax.model.hand.HandGeometry` or a :class:`~atr_jax.model.hand_model.HandModel` (a user's MJCF
hand, or :func:`atr_jax.model.hand_model.paper`); joint vectors are then that hand's ``n`` DOFs in
its DOF order, placed into the model's ``qpos`` by joint name. The paper hand's "open" and
"closed" postures move its flexion DOFs (:data:`atr_jax.model.hand.FLEXION`); an MJCF hand's move
the joints autograsp closes (``close_velocity != 0``): to the limit the closing velocity
points at ("closed") or away from ("open"). Every function
writes a PNG atomically (temporary file + ``os.replace``) and returns its path. matplotlib is
imported lazily and only through :class:`matplotlib.figure.Figure` (no pyplot global state).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import mujoco
import numpy as np

from atr_jax.model import hand as hand_lib
from atr_jax.model import hand_model, objects
from atr_jax.model.scene import PLANE_MIN_EXTENT  # obstacles this wide are table/door planes
from atr_jax.util.fileio import atomic_png

BACKENDS = ("auto", "mujoco", "matplotlib")
POSES = ("initial", "open", "closed")
_POSE_TITLES = {"initial": "initial posture", "open": "fully open", "closed": "fully closed"}

RGBA_OBJECT = (0.36, 0.62, 0.42, 1.0)
RGBA_OBSTACLE = (0.62, 0.55, 0.50, 0.30)
PLANE_CLIP = 1.3  # a table/door plane is clipped to a square this many object extents wide
PLANE_THICKNESS = 0.06  # a clipped plane is drawn at most this fraction of its width thick
MAX_MESH_FACES = 12000  # matplotlib: larger meshes are decimated by vertex clustering
SITE_DISC_RADIUS = 0.0025  # m: contact sites drawn as small discs (Fig. 2's contact locations)


@dataclasses.dataclass(frozen=True)
class View:
    """A camera, matplotlib convention: it sits at elevation ``elev`` (degrees above the xy plane)
    and azimuth ``azim`` (degrees about +z from +x), looking at the scene's centre; ``zoom`` > 1
    fills more of the panel."""

    elev: float = 30.0
    azim: float = -60.0
    zoom: float = 1.2

    @property
    def direction(self) -> np.ndarray:
        """``(3,)`` unit vector from the scene centre towards the camera."""
        e, a = math.radians(self.elev), math.radians(self.azim)
        return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


HAND_VIEW = View(40.0, -62.0, 1.0)
OBJECT_VIEW = View(22.0, -58.0, 1.0)


# ---------------------------------------------------------------------------------------------
# The render model (one for both back ends)
# ---------------------------------------------------------------------------------------------


@functools.cache
def gl_available() -> bool:
    """Whether MuJoCo's offscreen renderer works in this process (tried once, then cached).

    The GL back end is chosen by ``MUJOCO_GL`` when ``mujoco`` is first imported: ``egl`` on a GPU
    (or Mesa) machine, ``osmesa`` for software rendering; ``disable`` turns rendering off.
    """
    if os.environ.get("MUJOCO_GL", "").lower() == "disable":
        return False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # GLFW warns before it fails without a display
            model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
            renderer = mujoco.Renderer(model, 8, 8)
            renderer.close()
        return True
    except Exception:  # noqa: BLE001 - any GL failure means "no GL"
        return False


def _resolve_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "mujoco" if gl_available() else "matplotlib"
    if backend == "mujoco" and not gl_available():
        raise RuntimeError(
            "backend='mujoco': no OpenGL back end works in this process (MUJOCO_GL="
            f"{os.environ.get('MUJOCO_GL', '<unset>')!r}). Set MUJOCO_GL=egl (GPU) or osmesa "
            "before importing mujoco, or use backend='matplotlib'."
        )
    return backend


def _as_object(name_or_obj) -> objects.GraspObject:
    if isinstance(name_or_obj, str):
        return objects.load(name_or_obj)
    return name_or_obj


def _visual_mesh(spec: mujoco.MjSpec, name: str, mesh, rgba) -> None:
    spec.add_mesh(
        name=name,
        uservert=np.asarray(mesh.vertices, np.float64).ravel().tolist(),
        userface=np.asarray(mesh.faces, np.int64).ravel().tolist(),
    )
    spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=name,
        rgba=list(rgba),
        contype=0,
        conaffinity=0,
    )


def _add_object_visual(spec: mujoco.MjSpec, obj: objects.GraspObject) -> None:
    """The object's exact mesh (not its convex collision pieces) and its obstacles, visual only;
    table/door planes become boxes clipped to a square around the object."""
    _visual_mesh(spec, "object", obj.mesh, RGBA_OBJECT)
    lo, hi = np.asarray(obj.mesh.bounds[0]), np.asarray(obj.mesh.bounds[1])
    half_clip = 0.5 * PLANE_CLIP * float(np.max(hi - lo))
    centre = np.asarray(obj.com, np.float64)
    for k, obstacle in enumerate(obj.obstacles):
        olo, ohi = np.asarray(obstacle.bounds[0]), np.asarray(obstacle.bounds[1])
        if np.sort(ohi - olo)[1] < PLANE_MIN_EXTENT:
            _visual_mesh(spec, f"obstacle{k}", obstacle, RGBA_OBSTACLE)
            continue
        # A plane obstacle is an axis-aligned slab (objects.py); clip it laterally, keep its
        # thickness (the slab's near face is the blocking surface).
        thin = int(np.argmin(ohi - olo))
        clo, chi = np.maximum(olo, centre - half_clip), np.minimum(ohi, centre + half_clip)
        clo[thin], chi[thin] = olo[thin], ohi[thin]
        # Thin the slab from the side away from the object (a 30 mm plate dwarfs a doorknob).
        t = min(ohi[thin] - olo[thin], PLANE_THICKNESS * 2 * half_clip)
        if centre[thin] >= ohi[thin]:
            clo[thin] = chi[thin] - t
        else:
            chi[thin] = clo[thin] + t
        spec.worldbody.add_geom(
            name=f"obstacle{k}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=(0.5 * (clo + chi)).tolist(),
            size=(0.5 * (chi - clo)).tolist(),
            rgba=list(RGBA_OBSTACLE),
            contype=0,
            conaffinity=0,
        )


Geometry = hand_lib.HandGeometry | hand_model.HandModel | None  # see the module docstring


def _hand_of(geometry: Geometry) -> hand_model.HandModel | None:
    """The :class:`HandModel` behind ``geometry`` (``None``: the paper hand's own path)."""
    return geometry if isinstance(geometry, hand_model.HandModel) else None


def _default_design(design, geometry: Geometry) -> hand_lib.HandDesign:
    h = _hand_of(geometry)
    if design is not None:
        return design
    return hand_lib.paper_hand() if h is None else h.design


def render_model(
    design: hand_lib.HandDesign | None = None,
    geometry: Geometry = None,
    obj: objects.GraspObject | None = None,
    *,
    with_hand: bool = True,
    width: int = 800,
    height: int = 800,
) -> mujoco.MjModel:
    """The model both back ends draw: the hand (a free joint ``wrist`` on the palm; the paper
    hand's ``qpos = [pos, quat wxyz, q]``) and, with ``obj``, the object mesh and its
    obstacles (world frame = object frame). ``geometry``: see the module docstring."""
    h = _hand_of(geometry)
    if with_hand and h is not None and not h.is_paper:
        spec = h.spec(_default_design(design, geometry), free_wrist=True, name="atr_render")
    elif with_hand:
        g = geometry if h is None else h.geometry
        spec = hand_lib.build_hand_spec(design, g, name="atr_render")
    else:
        spec = mujoco.MjSpec()
        spec.modelname = "atr_render"
    if obj is not None:
        _add_object_visual(spec, obj)
    spec.visual.global_.offwidth = max(int(width), 64)
    spec.visual.global_.offheight = max(int(height), 64)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    spec.visual.headlight.specular = [0.1, 0.1, 0.1]
    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[1.0, 1.0, 1.0],
        rgb2=[0.86, 0.89, 0.93],
        width=64,
        height=64,
    )
    return spec.compile()


def posed_data(model: mujoco.MjModel, qpos: np.ndarray | None) -> mujoco.MjData:
    """``model``'s data after ``mj_kinematics`` at ``qpos`` (default: the model's ``qpos0``):
    the geom and site poses every picture is drawn from."""
    data = mujoco.MjData(model)
    if qpos is not None:
        data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    return data


def wrist_qpos(wrist, q) -> np.ndarray:
    """``(7 + n,)`` ``[pos, quat wxyz, q]`` from a ``(3, 4)`` wrist pose ``[rot | pos]`` (object
    frame) and ``q: (n,)`` (the paper hand: ``(31,)``, its model's qpos)."""
    wrist = np.asarray(wrist, np.float64)
    q = np.asarray(q, np.float64)
    if wrist.shape != (3, 4):
        raise ValueError(f"wrist: expected shape (3, 4) [rot | pos], got {wrist.shape}")
    if q.ndim != 1 or not len(q):
        raise ValueError(f"q: expected a joint vector of shape (n,), got {q.shape}")
    rot = wrist[:, :3]
    if not np.all(np.isfinite(wrist)) or np.abs(rot.T @ rot - np.eye(3)).max() > 1e-3:
        raise ValueError("wrist: the rotation part wrist[:, :3] is not orthonormal (or not finite)")
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).ravel())
    return np.concatenate([wrist[:, 3], quat, q])


def pose_joints(design: hand_lib.HandDesign, pose, hand: Geometry = None) -> np.ndarray:
    """``(n,)`` joint values of a posture of ``design``: ``"initial"`` (``design.init``),
    ``"open"`` / ``"closed"`` (the paper hand's flexion DOFs at their lower / upper limits;
    an MJCF ``hand``'s closing joints at the limit away from / towards their closing velocity;
    the others at init), or an explicit ``(n,)`` vector (checked and returned as float64)."""
    init = np.asarray(design.init, np.float64)
    n = init.shape[0]
    if not isinstance(pose, str):
        q = np.asarray(pose, np.float64)
        if q.shape != init.shape:
            raise ValueError(f"poses: an explicit pose must have shape ({n},), got {q.shape}")
        return q
    if pose not in POSES:
        raise ValueError(f"poses: expected one of {POSES} or a ({n},) array, got {pose!r}")
    q = init.copy()
    lo, hi = np.asarray(design.lower, np.float64), np.asarray(design.upper, np.float64)
    h = _hand_of(hand)
    if h is None or h.is_paper:
        flex = np.asarray(hand_lib.FLEXION)
        if pose == "open":
            q[flex] = lo[flex]
        elif pose == "closed":
            q[flex] = hi[flex]
        return q
    v = np.asarray(h.close_velocity, np.float64)
    if v.shape != init.shape:
        raise ValueError(f"design: {n} DOFs, the hand {h.name!r} has {v.shape[0]}")
    if pose == "closed":
        q = np.where(v > 0, hi, np.where(v < 0, lo, q))
    elif pose == "open":
        q = np.where(v > 0, lo, np.where(v < 0, hi, q))
    return q


def _model_qpos(model: mujoco.MjModel, names, root_and_q: np.ndarray) -> np.ndarray:
    """``model``'s qpos from ``[pos, quat wxyz, q]`` (the free joint ``wrist`` and the DOFs
    ``names``, placed by joint name; other joints at ``qpos0``)."""
    v = np.asarray(root_and_q, np.float64)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ("wrist", *names)]
    if min(ids) < 0 or len(v) != 7 + len(names):
        raise ValueError(f"qpos: {len(v)} values do not fit the wrist and {len(names)} joints")
    qpos = np.array(model.qpos0, np.float64)
    adr = model.jnt_qposadr[ids[0]]
    qpos[adr : adr + 7] = v[:7]
    qpos[model.jnt_qposadr[ids[1:]]] = v[7:]
    return qpos


# ---------------------------------------------------------------------------------------------
# Geometry -> polygons (matplotlib back end; also the scene bounds for the MuJoCo camera)
# ---------------------------------------------------------------------------------------------


def _grid_quads(grid: np.ndarray) -> np.ndarray:
    """Quads ``(Q, 4, 3)`` of a ``(rings, around, 3)`` surface grid closed around its 2nd axis."""
    nxt = np.roll(grid, -1, axis=1)
    return np.stack([grid[:-1], nxt[:-1], nxt[1:], grid[1:]], axis=2).reshape(-1, 4, 3)


def _round_surface(radius, half_length, n_around=16, n_cap=4, scale=(1.0, 1.0, 1.0)):
    """Capsule (sphere for ``half_length == 0``) about local z, as quads."""
    phi = np.concatenate(
        [np.linspace(-np.pi / 2, 0, n_cap + 1), np.linspace(0, np.pi / 2, n_cap + 1)]
    )
    shift = np.concatenate([np.full(n_cap + 1, -half_length), np.full(n_cap + 1, half_length)])
    th = 2 * np.pi * np.arange(n_around) / n_around
    ring_r, ring_z = radius * np.cos(phi), radius * np.sin(phi) + shift
    grid = np.stack(
        [
            ring_r[:, None] * np.cos(th)[None, :],
            ring_r[:, None] * np.sin(th)[None, :],
            np.broadcast_to(ring_z[:, None], (len(phi), n_around)),
        ],
        axis=-1,
    )
    return _grid_quads(grid * np.asarray(scale))


def _cylinder(radius, half_length, n_around=20):
    th = 2 * np.pi * np.arange(n_around) / n_around
    ring = np.stack([radius * np.cos(th), radius * np.sin(th), np.zeros(n_around)], axis=-1)
    grid = np.stack([ring - [0, 0, half_length], ring + [0, 0, half_length]])
    return list(_grid_quads(grid)) + [grid[0][::-1], grid[1]]


def _box(size):
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * size
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return corners[np.asarray(faces)]


def cluster_decimate(vertices, faces, max_faces: int = MAX_MESH_FACES):
    """Vertex-clustering decimation for display: merge vertices on a grid, coarsened until at most
    ``max_faces`` faces remain (drops collapsed faces). Returns ``(vertices, faces)``."""
    vertices, faces = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    if len(faces) <= max_faces:
        return vertices, faces
    extent = float(np.max(np.ptp(vertices, axis=0)))
    cell = extent / 400.0
    while True:
        keys = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        counts = np.bincount(inverse)
        merged = np.stack(
            [np.bincount(inverse, weights=vertices[:, k]) / counts for k in range(3)], axis=-1
        )
        new = inverse[faces]
        keep = (new[:, 0] != new[:, 1]) & (new[:, 1] != new[:, 2]) & (new[:, 0] != new[:, 2])
        new = np.unique(new[keep], axis=0)
        if len(new) <= max_faces:
            return merged, new
        cell *= 1.4


def _geom_polygons(model, data, g: int, max_faces: int) -> list[np.ndarray]:
    """World-frame polygons of geom ``g`` (a list of ``(V, 3)`` arrays); [] for planes etc."""
    t, size = int(model.geom_type[g]), np.asarray(model.geom_size[g], np.float64)
    G = mujoco.mjtGeom
    if t == G.mjGEOM_SPHERE:
        local = list(_round_surface(size[0], 0.0))
    elif t == G.mjGEOM_CAPSULE:
        local = list(_round_surface(size[0], size[1]))
    elif t == G.mjGEOM_ELLIPSOID:
        local = list(_round_surface(1.0, 0.0, scale=size))
    elif t == G.mjGEOM_CYLINDER:
        local = _cylinder(size[0], size[1])
    elif t == G.mjGEOM_BOX:
        local = list(_box(size))
    elif t == G.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        verts, faces = cluster_decimate(
            model.mesh_vert[v0 : v0 + nv], model.mesh_face[f0 : f0 + nf], max_faces
        )
        local = list(verts[faces])
    else:
        return []
    rot, pos = np.asarray(data.geom_xmat[g]).reshape(3, 3), np.asarray(data.geom_xpos[g])
    return [p @ rot.T + pos for p in local]


def _triangles(polys) -> np.ndarray:
    """``(T, 3, 3)`` fan triangulation of convex polygons (one array: fast, uniform sorting)."""
    tris = []
    for p in polys:
        p = np.asarray(p, np.float64)
        n = len(p) - 2
        tris.append(np.stack([np.broadcast_to(p[0], (n, 3)), p[1:-1], p[2:]], axis=1))
    return np.concatenate(tris, axis=0) if tris else np.zeros((0, 3, 3))


def _site_discs(model, data, n_around: int = 10) -> list[np.ndarray]:
    """Visible sites as small discs in their xy plane, lifted off the pad along their z axis."""
    th = 2 * np.pi * np.arange(n_around) / n_around
    disc = np.stack([np.cos(th), np.sin(th), np.zeros(n_around)], axis=-1) * SITE_DISC_RADIUS
    disc[:, 2] = 4e-4
    out = []
    for s in range(model.nsite):
        if model.site_group[s] >= 3 or model.site_rgba[s, 3] <= 0:
            continue
        rot, pos = np.asarray(data.site_xmat[s]).reshape(3, 3), np.asarray(data.site_xpos[s])
        out.append(disc @ rot.T + pos)
    return out


def scene_triangles(model, data, *, show_sites: bool = True, max_faces: int = MAX_MESH_FACES):
    """``(triangles (T, 3, 3), rgba (T, 4))``: every visible geom (group < 3, alpha > 0) and, with
    ``show_sites``, the contact sites, as world-frame triangles with one colour each."""
    tris, colours = [], []
    for g in range(model.ngeom):
        rgba = np.asarray(model.geom_rgba[g], np.float64)
        if model.geom_group[g] >= 3 or rgba[3] <= 0:
            continue
        t = _triangles(_geom_polygons(model, data, g, max_faces))
        tris.append(t)
        colours.append(np.broadcast_to(rgba, (len(t), 4)))
    if show_sites and model.nsite:
        t = _triangles(_site_discs(model, data))
        tris.append(t)
        colours.append(np.broadcast_to([0.12, 0.35, 0.85, 1.0], (len(t), 4)))
    if not tris:
        return np.zeros((0, 3, 3)), np.zeros((0, 4))
    return np.concatenate(tris, axis=0), np.concatenate(colours, axis=0)


def _bounds(tris) -> tuple[np.ndarray, np.ndarray]:
    if len(tris) == 0:
        return -0.05 * np.ones(3), 0.05 * np.ones(3)
    allv = tris.reshape(-1, 3)
    return allv.min(axis=0), allv.max(axis=0)


def _shade(tris, colours, view: View) -> np.ndarray:
    """Two-sided Lambert shading with a light above and to the left of the camera."""
    light = (
        view.direction + np.array([0.0, 0.0, 0.8]) + 0.4 * np.cross([0.0, 0.0, 1.0], view.direction)
    )
    light /= np.linalg.norm(light)
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    norm = np.linalg.norm(n, axis=-1)
    lam = np.where(norm > 1e-15, np.abs(n @ light) / np.maximum(norm, 1e-30), 0.5)
    out = np.array(colours, np.float64)
    out[:, :3] = np.clip(out[:, :3] * (0.42 + 0.62 * lam[:, None]), 0.0, 1.0)
    return out


# ---------------------------------------------------------------------------------------------
# Panels and figures
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Panel:
    model: mujoco.MjModel
    qpos: np.ndarray | None
    view: View
    title: str
    show_sites: bool = True


def _matplotlib_image(panel: _Panel, tris, colours, bounds, size: int) -> np.ndarray:
    """``(size, size, 3)`` uint8 picture of one panel drawn as shaded 3-D polygons."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    dpi = 100
    fig = Figure(figsize=(size / dpi, size / dpi), dpi=dpi, facecolor="white")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0), projection="3d")
    faces = _shade(tris, colours, panel.view)
    # Edges in the face colour hide the seams between adjacent triangles (not on transparent
    # faces, where the doubled alpha would draw the seams instead).
    edges = faces.copy()
    edges[edges[:, 3] < 1.0, 3] = 0.0
    ax.add_collection3d(Poly3DCollection(tris, facecolors=faces, edgecolors=edges, linewidths=0.2))
    lo, hi = bounds
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo), zoom=panel.view.zoom)  # equal scale on all three axes
    ax.set_proj_type("persp", focal_length=2.5)
    ax.view_init(elev=panel.view.elev, azim=panel.view.azim)
    ax.set_axis_off()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _mujoco_image(panel: _Panel, data, tris, bounds, width: int, height: int) -> np.ndarray:
    """``(height, width, 3)`` uint8 picture of one panel from MuJoCo's offscreen renderer; the
    camera looks at the centre of ``bounds`` from just far enough to see all of ``tris``."""
    model = panel.model
    lo, hi = bounds
    centre = 0.5 * (lo + hi)
    # Fit the camera distance to the drawn vertices (a bounding sphere leaves flat scenes tiny):
    # a point p at lateral offsets (x, y) and offset s towards the camera is inside the view
    # when |x| <= (D - s) tan(fovx / 2) and |y| <= (D - s) tan(fovy / 2).
    back = panel.view.direction
    right = np.cross(-back, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-9 else np.array([1.0, 0, 0])
    up = np.cross(right, -back)
    pts = (tris.reshape(-1, 3) if len(tris) else np.stack([lo, hi])) - centre
    tan_y = math.tan(0.5 * math.radians(float(model.vis.global_.fovy)))
    tan_x = tan_y * width / height
    need = pts @ back + np.maximum(np.abs(pts @ right) / tan_x, np.abs(pts @ up) / tan_y)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = centre
    cam.distance = float(need.max()) * 1.04 / panel.view.zoom
    cam.azimuth = panel.view.azim + 180.0  # MuJoCo's azimuth is the viewing direction's
    cam.elevation = -panel.view.elev
    option = mujoco.MjvOption()
    option.sitegroup[:] = 1 if panel.show_sites else 0
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera=cam, scene_option=option)
        return renderer.render().copy()


def _content_box(images, margin: int = 4) -> tuple[int, int, int, int]:
    """``(r0, r1, c0, c1)``: the smallest box holding every non-white pixel of all ``images``."""
    mask = np.zeros(images[0].shape[:2], bool)
    for img in images:
        mask |= np.any(img < 250, axis=-1)
    if not mask.any():
        return 0, mask.shape[0], 0, mask.shape[1]
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    h, w = mask.shape
    return (
        max(rows[0] - margin, 0),
        min(rows[-1] + 1 + margin, h),
        max(cols[0] - margin, 0),
        min(cols[-1] + 1 + margin, w),
    )


def _common_aspect(images):
    """Pad cropped images with white to one height/width ratio (the largest): centred across,
    bottom-aligned (objects stand on their tables), so the grid's titles line up."""
    aspect = max(img.shape[0] / img.shape[1] for img in images)
    out = []
    for img in images:
        h, w = img.shape[:2]
        H, W = max(h, math.ceil(aspect * w)), max(w, math.ceil(h / aspect))
        canvas = np.full((H, W, 3), 255, np.uint8)
        c0 = (W - w) // 2
        canvas[H - h :, c0 : c0 + w] = img
        out.append(canvas)
    return out


def _padded(lo, hi, frac: float = 0.03):
    pad = frac * float(np.max(hi - lo))
    return lo - pad, hi + pad


def _render_panels(
    panels: Sequence[_Panel],
    path,
    backend: str,
    ncols: int,
    panel_inches: float,
    dpi: int,
    *,
    shared_bounds: bool = False,
) -> Path:
    """Draw every panel to an image with the chosen back end, then lay them out with titles.

    matplotlib panels are cropped to their content (3-D axes leave wide margins); with
    ``shared_bounds`` all panels share one scene box and one crop, so they share one scale.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    backend = _resolve_backend(backend)
    n = len(panels)
    ncols = max(1, min(ncols, n))
    nrows = math.ceil(n / ncols)
    drawn = []
    for panel in panels:
        data = posed_data(panel.model, panel.qpos)
        tris, colours = scene_triangles(panel.model, data, show_sites=panel.show_sites)
        drawn.append((data, tris, colours, _padded(*_bounds(tris))))
    if shared_bounds:
        lo = np.min([d[3][0] for d in drawn], axis=0)
        hi = np.max([d[3][1] for d in drawn], axis=0)
        drawn = [(d, t, c, (lo, hi)) for d, t, c, _ in drawn]
    size = int(1.5 * panel_inches * dpi)  # supersampled, then cropped and fitted to the cell
    images = []
    everything = np.concatenate([d[1] for d in drawn], axis=0) if shared_bounds else None
    for panel, (data, tris, colours, bounds) in zip(panels, drawn, strict=True):
        if backend == "matplotlib":
            images.append(_matplotlib_image(panel, tris, colours, bounds, size))
        else:
            fit = tris if everything is None else everything  # one camera distance for all
            images.append(_mujoco_image(panel, data, fit, bounds, size, size))
    if backend == "matplotlib":
        if shared_bounds:
            r0, r1, c0, c1 = _content_box(images)
            images = [img[r0:r1, c0:c1] for img in images]
        else:
            images = _common_aspect(
                [img[a:b, c:d] for img in images for a, b, c, d in [_content_box([img])]]
            )
    aspect = images[0].shape[0] / images[0].shape[1]
    title_inches = 0.28
    cell_h = aspect * panel_inches
    fig = Figure(
        figsize=(panel_inches * ncols, (cell_h + title_inches) * nrows), dpi=dpi, facecolor="white"
    )
    FigureCanvasAgg(fig)
    for i, (panel, img) in enumerate(zip(panels, images, strict=True)):
        ax = fig.add_subplot(nrows, ncols, i + 1)
        ax.imshow(img, interpolation="antialiased")
        ax.set_axis_off()
        ax.set_title(panel.title, fontsize=10, pad=3)
    top = 1.0 - title_inches / (cell_h + title_inches) / nrows
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=top, wspace=0.04, hspace=0.25)
    return atomic_png(path, fig, dpi=dpi, facecolor="white")


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------


def render_hand(
    design: hand_lib.HandDesign | None = None,
    geometry: Geometry = None,
    poses: Sequence = POSES,
    path="hand.png",
    backend: str = "auto",
    *,
    view: View = HAND_VIEW,
    panel_inches: float = 4.0,
    dpi: int = 100,
) -> Path:
    """The hand in several postures side by side (Figs. 2 and 6), wrist at the origin, palm
    normal +z.

    Args:
      design: joint ranges (default :func:`~atr_jax.model.hand.paper_hand`, or the MJCF hand's own).
      geometry: dimensions (default :class:`~atr_jax.model.hand.HandGeometry`), or the hand (a
        :class:`~atr_jax.model.hand_model.HandModel`; see the module docstring).
      poses: each ``"initial"`` (``design.init``), ``"open"`` (flexion DOFs at their lower
        limits, the others at init), ``"closed"`` (flexion DOFs at their upper limits) or a
        ``(n,)`` joint vector (:func:`pose_joints`).
      path: PNG to write.
      backend: ``"auto"``, ``"mujoco"`` or ``"matplotlib"``.

    Returns:
      ``path`` as a :class:`~pathlib.Path`.
    """
    design = _default_design(design, geometry).validate()
    model = render_model(design, geometry)
    panels = []
    for k, pose in enumerate(poses):
        q = pose_joints(design, pose, geometry)
        qpos = np.concatenate([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], q])
        qpos = _model_qpos(model, design.names, qpos)
        title = _POSE_TITLES[pose] if isinstance(pose, str) else f"pose {k}"
        panels.append(_Panel(model, qpos, view, title))
    return _render_panels(panels, path, backend, len(panels), panel_inches, dpi, shared_bounds=True)


def _object_panel(obj: objects.GraspObject, view: View) -> _Panel:
    model = render_model(obj=obj, with_hand=False)
    return _Panel(model, None, view, obj.name.replace("_", " "), show_sites=False)


def render_object(
    name_or_obj,
    path,
    backend: str = "auto",
    *,
    view: View = OBJECT_VIEW,
    panel_inches: float = 4.0,
    dpi: int = 100,
) -> Path:
    """One object with its obstacles, semi-transparent (Figs. 4-5). ``name_or_obj``: a name in
    :data:`~atr_jax.model.objects.NAMES` or a :class:`~atr_jax.model.objects.GraspObject`."""
    panel = _object_panel(_as_object(name_or_obj), view)
    return _render_panels([panel], path, backend, 1, panel_inches, dpi)


def render_objects_grid(
    path,
    names: Sequence[str] = objects.NAMES,
    backend: str = "auto",
    *,
    ncols: int = 4,
    view: View = OBJECT_VIEW,
    panel_inches: float = 3.0,
    dpi: int = 100,
) -> Path:
    """All objects with their obstacles in one figure (Fig. 4), ``ncols`` per row."""
    panels = [_object_panel(_as_object(n), view) for n in names]
    return _render_panels(panels, path, backend, ncols, panel_inches, dpi)


@dataclasses.dataclass(frozen=True)
class Grasp:
    """One grasp to draw: the object (a name in :data:`~atr_jax.model.objects.NAMES` or a
    :class:`~atr_jax.model.objects.GraspObject`), the wrist pose ``wrist: (3, 4)`` ``[rot | pos]`` in
    the object frame and the joint values ``q: (n,)`` (lists or arrays; 24 for the paper
    hand)."""

    obj: str | objects.GraspObject
    wrist: object
    q: object


def _grasp_panel(grasp: Grasp, design, geometry, view: View | None) -> _Panel:
    obj = _as_object(grasp.obj)
    design = _default_design(design, geometry)
    q = np.asarray(grasp.q, np.float64)
    if q.shape != (len(design.names),):
        raise ValueError(f"q: expected shape ({len(design.names)},), got {q.shape}")
    qpos = wrist_qpos(grasp.wrist, q)
    if view is None:
        # Look from 55 degrees beside the wrist's side of the object so hand and object both show.
        d = qpos[:2] - np.asarray(obj.com, np.float64)[:2]
        azim = math.degrees(math.atan2(d[1], d[0])) - 55.0 if np.linalg.norm(d) > 1e-6 else -60.0
        view = View(25.0, azim)
    model = render_model(design, geometry, obj)
    return _Panel(model, _model_qpos(model, design.names, qpos), view, obj.name.replace("_", " "))


def render_grasp(
    grasp: Grasp,
    design: hand_lib.HandDesign | None,
    path,
    backend: str = "auto",
    *,
    geometry: Geometry = None,
    view: View | None = None,
    panel_inches: float = 4.0,
    dpi: int = 100,
) -> Path:
    """One :class:`Grasp`: the hand at ``grasp.q`` with the wrist at ``grasp.wrist`` (``qpos =
    [pos, quat wxyz of rot, q]``), with the object and its obstacles. ``view`` defaults to a
    camera 55 degrees beside the wrist's side of the object. ``geometry``: the paper hand's
    dimensions or a :class:`~atr_jax.model.hand_model.HandModel` (see the module docstring)."""
    panel = _grasp_panel(grasp, design, geometry, view)
    return _render_panels([panel], path, backend, 1, panel_inches, dpi)


def render_grasps(
    grasps: Mapping[str, Mapping],
    design: hand_lib.HandDesign | None,
    path,
    backend: str = "auto",
    *,
    geometry: Geometry = None,
    ncols: int = 4,
    panel_inches: float = 3.0,
    dpi: int = 100,
) -> Path:
    """One representative grasp per object in a grid (Fig. 7).

    Args:
      grasps: object name -> ``{"q": (n,), "wrist": (3, 4)}`` (lists or arrays, e.g. from
        JSON), plus ``"object"``: the :class:`~atr_jax.model.objects.GraspObject` where the name is
        not built-in (a run's mesh objects). An entry with neither ``q`` nor ``wrist`` (``{}``,
        or only ``"object"``) is an object with no grasp: its panel shows the object alone,
        titled "no kept grasp".
      design: the hand design (joint ranges; default the paper hand, or the MJCF hand's own).
      path: PNG to write.
      geometry: the paper hand's dimensions or a :class:`~atr_jax.model.hand_model.HandModel`.
    """
    if not grasps:
        raise ValueError("grasps: empty; expected object name -> {'q': [n], 'wrist': [[3x4]]}")
    panels = []
    for name, g in grasps.items():
        if "q" not in g and "wrist" not in g:  # no grasp: the object alone, said so
            obj = _as_object(g.get("object", name))
            model = render_model(obj=obj, with_hand=False)
            title = f"{obj.name.replace('_', ' ')}: no kept grasp"
            panels.append(_Panel(model, None, OBJECT_VIEW, title, show_sites=False))
            continue
        if "q" not in g or "wrist" not in g:
            raise ValueError(f"grasps[{name!r}]: needs keys 'q' and 'wrist', got {sorted(g)}")
        panels.append(
            _grasp_panel(Grasp(g.get("object", name), g["wrist"], g["q"]), design, geometry, None)
        )
    return _render_panels(panels, path, backend, ncols, panel_inches, dpi)


__all__ = [
    "BACKENDS",
    "POSES",
    "View",
    "gl_available",
    "render_model",
    "scene_triangles",
    "cluster_decimate",
    "wrist_qpos",
    "render_hand",
    "render_object",
    "render_objects_grid",
    "render_grasp",
    "render_grasps",
    "posed_data",
    "pose_joints",
    "Grasp",
]
