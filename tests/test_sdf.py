"""Exact analytic fields on primitives, padding, unions, and the GridField of a user mesh."""

import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from atr_jax.model import sdf


def _eval(field, pts):
    d, n = jax.jit(jax.vmap(lambda p: sdf.distance_and_normal(field, p)))(
        jnp.asarray(pts, jnp.float32)
    )
    return np.asarray(d, np.float64), np.asarray(n, np.float64)


def _sd(field, pts):
    f = jax.jit(jax.vmap(lambda p: sdf.signed_distance(field, p)))
    return np.asarray(f(jnp.asarray(pts, jnp.float32)), np.float64)


def _points(n, scale=0.1, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3)) * scale


def _sphere_field(radius=0.05, n=128):
    th = np.linspace(0.0, math.pi, n + 1)
    loop = radius * np.stack([np.sin(th), np.cos(th)], 1)
    return sdf.make_field([sdf.Revolve([loop])], max_edges=n + 8), n


def test_sphere_by_revolve_is_exact():
    radius = 0.05
    field, n = _sphere_field(radius)
    pts = _points(2000)
    d, nrm = _eval(field, pts)
    ref = np.linalg.norm(pts, axis=1) - radius
    sagitta = radius * (1 - math.cos(math.pi / (2 * n)))  # chord sagitta of the profile
    assert np.abs(d - ref).max() <= sagitta + 1e-6
    far = np.abs(ref) > 1e-3
    cosang = np.sum(nrm * pts / np.linalg.norm(pts, axis=1, keepdims=True), 1)
    assert np.degrees(np.arccos(np.clip(cosang[far], -1, 1))).max() < 1.5


def _box_ref(pts, center, half):
    q = np.abs(pts - center) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def test_box_is_exact_with_rotation():
    rot = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    center, half = np.array([0.02, -0.01, 0.03]), np.array([0.03, 0.02, 0.01])
    field = sdf.make_field([sdf.box(center, half, rot)])
    pts = _points(2000) + center
    d, nrm = _eval(field, pts)
    ref = _box_ref((pts - center) @ rot.T, 0.0, half)  # local = rot @ (p - origin)
    assert np.abs(d - ref).max() < 2e-6
    # Outside, p - d n is on the surface: the reference distance there is zero.
    out = ref > 1e-3
    cp = pts[out] - d[out, None] * nrm[out]
    assert np.abs(_box_ref((cp - center) @ rot.T, 0.0, half)).max() < 2e-6
    cp2 = np.asarray(jax.vmap(lambda p: sdf.closest_point(field, p))(jnp.asarray(pts[out])))
    np.testing.assert_allclose(cp2, cp, atol=1e-6)


def test_holes_and_axis_edges():
    # An annulus revolved (a tube): the inner loop is a hole by even-odd fill, no axis edges.
    outer = np.array([[0.01, 0.0], [0.03, 0.0], [0.03, 0.1], [0.01, 0.1]])
    tube = sdf.make_field([sdf.Revolve([outer])])
    assert tube.num_edges == 4 and bool(np.asarray(tube.edge_surface)[:4].all())
    d = _sd(tube, np.array([[0.0, 0.0, 0.05], [0.02, 0.0, 0.05], [0.0, 0.05, 0.05]]))
    np.testing.assert_allclose(d, [0.01, -0.01, 0.02], atol=1e-6)
    # A washer by extrusion with a square hole.
    sq = lambda s: np.array([[-s, -s], [s, -s], [s, s], [-s, s]])  # noqa: E731
    washer = sdf.make_field([sdf.Extrude([sq(0.03), sq(0.01)], 0.005)])
    d = _sd(washer, np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.02, 0.0, 0.01]]))
    np.testing.assert_allclose(d, [0.01, -0.005, 0.005], atol=1e-6)
    # Cylinder: the axis edge is not surface, points on the axis stay finite.
    cyl = sdf.make_field([sdf.Revolve([np.array([[0, 0], [0.02, 0], [0.02, 0.1], [0, 0.1]])])])
    assert np.asarray(cyl.edge_surface).sum() == 3
    d, n = _eval(cyl, np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.2]]))
    np.testing.assert_allclose(d, [-0.02, 0.1], atol=1e-6)
    assert np.isfinite(n).all()
    np.testing.assert_allclose(n[1], [0, 0, 1], atol=1e-6)


def test_padding_and_union_are_inert():
    field = sdf.make_field([sdf.Revolve(_semicircle(0.05, 32))])
    box = sdf.make_field([sdf.box([0.1, 0, 0], [0.02, 0.02, 0.02])])
    pts = _points(500)
    base = _sd(field, pts)
    np.testing.assert_array_equal(_sd(sdf.union(field, sdf.empty_field()), pts), base)
    big = sdf.make_field([sdf.Revolve(_semicircle(0.05, 32))], max_prims=9, max_edges=99)
    np.testing.assert_allclose(_sd(big, pts), base, atol=1e-7)
    both = sdf.union(field, box)
    assert both.a.shape == (2 * sdf.E_MAX, 2) and both.rot.shape == (2 * sdf.M_MAX, 3, 3)
    np.testing.assert_allclose(_sd(both, pts), np.minimum(base, _sd(box, pts)), atol=1e-7)
    empty = _sd(sdf.empty_field(), pts)
    assert (empty >= sdf.BIG * 0.999).all()


def _semicircle(radius, n):
    th = np.linspace(0.0, math.pi, n + 1)
    return [radius * np.stack([np.sin(th), np.cos(th)], 1)]


def test_builder_validates():
    with pytest.raises(ValueError, match="max_prims"):
        sdf.make_field([sdf.box([0, 0, 0], [1, 1, 1])] * (sdf.M_MAX + 1))
    with pytest.raises(ValueError, match="max_edges"):
        sdf.make_field([sdf.Revolve(_semicircle(0.05, sdf.E_MAX + 4))])
    with pytest.raises(ValueError, match="r must be >= 0"):
        sdf.Revolve([np.array([[-1.0, 0], [1, 0], [1, 1]])])
    with pytest.raises(ValueError, match="half_thickness"):
        sdf.Extrude([np.eye(3)[:, :2]], 0.0)
    with pytest.raises(ValueError, match="field"):
        sdf.signed_distance(object(), jnp.zeros(3))


def test_vmap_matches_loop():
    field = sdf.make_field([sdf.Revolve(_semicircle(0.05, 16)), sdf.box([0.1, 0, 0], [0.02] * 3)])
    pts = _points(8)
    batched = _sd(field, pts)
    loop = [float(sdf.signed_distance(field, jnp.asarray(p, jnp.float32))) for p in pts]
    np.testing.assert_allclose(batched, loop, atol=1e-7)
    prims = jax.vmap(lambda p: sdf.prim_distances(field, p))(jnp.asarray(pts, jnp.float32))
    assert prims.shape == (8, sdf.M_MAX)
    np.testing.assert_allclose(np.asarray(prims).min(1), batched, atol=1e-7)


# ----------------------------------------------------------------------------------------------
# GridField


def test_mesh_signed_distance_matches_trimesh():
    mesh = trimesh.creation.box((0.04, 0.06, 0.02))
    pts = _points(300, 0.03, seed=1)
    ours = sdf.mesh_signed_distance(mesh.vertices, mesh.faces, pts)
    ref = -trimesh.proximity.signed_distance(mesh, pts)  # trimesh: positive inside
    np.testing.assert_allclose(ours, ref, atol=2e-6)


@pytest.fixture(scope="module")
def sphere_grid(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("cache")
    mp = pytest.MonkeyPatch()
    mp.setenv("ATR_JAX_CACHE", str(tmp_path))
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.05)  # 5,120 triangles
    t = time.perf_counter()
    grid = sdf.grid_from_mesh(mesh, resolution=64, padding=0.05)
    build = time.perf_counter() - t
    print(f"grid {grid.values.shape} from {len(mesh.faces)} triangles: {build:.2f} s")
    yield mesh, grid, tmp_path
    mp.undo()


def test_grid_field_accuracy(sphere_grid):
    mesh, grid, _ = sphere_grid
    rng = np.random.default_rng(0)
    n = 3000
    s, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts = s + u * rng.uniform(0, 0.05, (n, 1))
    cp, dist, _ = trimesh.proximity.closest_point(mesh, pts)
    ref = np.where(mesh.contains(pts), -dist, dist)
    d, nrm = _eval(grid, pts)
    err = np.abs(d - ref)
    print(f"grid: max err {err.max() * 1e3:.3f} mm, p99 {np.quantile(err, 0.99) * 1e3:.3f} mm")
    assert err.max() <= 1e-3 and np.quantile(err, 0.99) <= 0.5e-3
    far = np.abs(ref) > 1e-3
    want = (cp - pts)[far] / dist[far, None]
    got = -np.sign(d[far])[:, None] * nrm[far]
    ang = np.degrees(np.arccos(np.clip(np.sum(want * got, 1), -1, 1)))
    print(f"grid: direction p99 {np.quantile(ang, 0.99):.2f} deg, max {ang.max():.2f} deg")
    assert np.quantile(ang, 0.99) <= 3.0


def test_grid_cache_and_outside(sphere_grid):
    mesh, grid, cache = sphere_grid
    assert sdf.grid_cache_dir() == cache
    files = list(cache.glob("grid_*.npz"))
    assert len(files) == 1
    again = sdf.grid_from_mesh(mesh, resolution=64, padding=0.05)
    np.testing.assert_array_equal(np.asarray(again.values), np.asarray(grid.values))
    # Outside the box: clamped grid value plus the distance to the box, an upper bound that is
    # exact straight out of a face.
    far = np.array([[0.3, 0.0, 0.0], [0.0, -0.2, 0.1]])
    d = _sd(grid, far)
    true = np.linalg.norm(far, axis=1) - 0.05
    assert abs(d[0] - true[0]) < 1e-3 and d[1] >= true[1] - 1e-3
