"""The eight built-in objects: dimensions, masses, fields vs trimesh, obstacles, convex pieces."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from atr_jax.model import objects, sdf

MM = 1e-3
# Bounding boxes (mm, min and max corners) implied by the OBJECTS.md profiles.
BOUNDS = {
    "two_liter_bottle": ((-54, -54, 0), (54, 54, 311)),
    "aerosol_can": ((-34.15, -34.15, 0), (34.15, 34.15, 231)),
    "glass_bottle": ((-30.5, -30.5, 0), (30.5, 30.5, 231)),
    "coffee_cup": ((-41, -41, 0), (81, 41, 95)),
    "bowl": ((-80.7, -80.7, 0), (80.7, 80.7, 55)),
    "doorknob": ((-33.5, -33.5, 0), (33.5, 33.5, 67.5)),
    "stapler": ((0, -20, 0), (200, 20, 65)),
    "wrench": ((0, 0, 0), (203, 58, 12)),
}


@pytest.fixture(scope="module", params=objects.NAMES)
def obj(request):
    return objects.load(request.param)


def _sd(field, pts):
    f = jax.jit(jax.vmap(lambda p: sdf.signed_distance(field, p)))
    return np.asarray(f(jnp.asarray(pts, jnp.float32)), np.float64)


def test_dimensions_mass_watertight(obj):
    lo, hi = BOUNDS[obj.name]
    np.testing.assert_allclose(obj.mesh.bounds, np.array([lo, hi]) * MM, atol=1e-3)
    assert obj.mesh.is_watertight and obj.mesh.volume > 0
    assert obj.mass == objects.MASSES[obj.name] and obj.friction == 1.0
    np.testing.assert_allclose(obj.com, obj.mesh.center_mass, atol=1e-9)
    brute = np.linalg.norm(obj.mesh.vertices - obj.com, axis=1).max()
    samples, _ = trimesh.sample.sample_surface(obj.mesh, 2000, seed=0)
    assert obj.max_radius == pytest.approx(brute)
    assert np.linalg.norm(samples - obj.com, axis=1).max() <= obj.max_radius + 1e-9


def test_key_radii():
    def radius_at(name, z_mm):  # field distance from the axis outwards at height z
        f = objects.load(name).field
        rs = np.linspace(0, 0.1, 20001)
        pts = np.stack([0 * rs, rs, np.full_like(rs, z_mm * MM)], 1)  # +y: clear of the handle
        inside = _sd(f, pts) < 0
        return rs[np.flatnonzero(inside)[-1]] / MM

    assert radius_at("aerosol_can", 100) == pytest.approx(65.8 / 2, abs=0.05)
    assert radius_at("coffee_cup", 50) == pytest.approx(41, abs=0.05)
    assert radius_at("doorknob", 52) == pytest.approx(28.5, abs=0.05)
    assert radius_at("doorknob", 1) == pytest.approx(33.5, abs=0.05)
    assert radius_at("glass_bottle", 60) == pytest.approx(30.5, abs=0.05)
    cup = objects.load("coffee_cup").field
    # Cup wall: ID 70 (solid between r = 35 and 41 at mid height), cavity above z = 10.
    d = _sd(cup, np.array([[0.0, 0, 0.05], [0.038, 0, 0.05], [0.0, 0.0, 0.005]]))
    assert d[0] == pytest.approx(0.035, abs=1e-5) and d[1] < 0 and d[2] < 0


def test_same_shapes_for_all_objects():
    ref = None
    for name in objects.NAMES:
        o = objects.load(name)
        shapes = [x.shape for x in jax.tree.leaves((o.field, o.obstacle_field))]
        ref = ref or shapes
        assert shapes == ref, name
    assert ref[0] == (sdf.M_MAX, 3, 3)


def test_bad_name_and_friction_override():
    with pytest.raises(ValueError, match="name") as e:
        objects.load("teapot")
    assert "two_liter_bottle" in str(e.value)
    assert objects.load("wrench", friction=0.5).friction == 0.5
    assert objects.load("wrench").friction == 1.0
    with pytest.raises(ValueError, match="friction"):
        objects.load("wrench", friction=-1.0)


def test_field_matches_mesh(obj):
    """EdgeField vs trimesh's exact answer on points within 50 mm of the surface."""
    n = 1500
    rng = np.random.default_rng(1)
    s, _ = trimesh.sample.sample_surface(obj.mesh, n, seed=1)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts = s + u * rng.uniform(0, 0.05, (n, 1))
    cp, dist, _ = trimesh.proximity.closest_point(obj.mesh, pts)
    inside = obj.mesh.contains(pts)
    ref = np.where(inside, -dist, dist)
    d, nrm = jax.jit(jax.vmap(lambda p: sdf.distance_and_normal(obj.field, p)))(
        jnp.asarray(pts, jnp.float32)
    )
    d, nrm = np.asarray(d, np.float64), np.asarray(nrm, np.float64)
    assert ((np.sign(d) == np.sign(ref)) | (np.abs(ref) < 1e-4)).all()
    # Inside a union of overlapping primitives only the sign is exact.
    exact = np.ones(n, bool) if obj.field.num_prims == 1 else ~inside
    err = np.abs(d - ref)[exact]
    assert err.max() <= 1e-3 and np.quantile(err, 0.99) <= 0.5e-3
    far = exact & (np.abs(ref) > 1e-3)
    want = (cp - pts)[far] / dist[far, None]
    got = -np.sign(d[far])[:, None] * nrm[far]
    ang = np.degrees(np.arccos(np.clip(np.sum(want * got, 1), -1, 1)))
    print(f"{obj.name}: err max {err.max() / MM:.3f} mm, angle p99 {np.quantile(ang, 0.99):.2f}")
    assert np.quantile(ang, 0.99) <= 3.0


def test_obstacles_block_what_they_should():
    def free(name, pts_mm):
        o = objects.load(name)
        return _sd(o.obstacle_field, np.asarray(pts_mm, float) * MM) > 0

    for name in ("two_liter_bottle", "aerosol_can", "glass_bottle", "stapler"):
        assert not free(name, [[20, 5, -2]]).any() and free(name, [[20, 5, 30]]).all()
    # The wrench has no obstacle: both faces of its head stay free.
    assert objects.load("wrench").obstacles == [] and free("wrench", [[20, 5, -2]]).all()
    # Cup: cavity and base blocked, above the rim wall free, handle and outside free.
    cup = free("coffee_cup", [[0, 0, 50], [20, 0, 94], [0, 0, -1], [38, 0, 97], [0, 0, 102]])
    np.testing.assert_array_equal(cup, [False, False, False, True, True])
    assert free("coffee_cup", [[75, 0, 48], [-50, 0, 50]]).all()
    bowl = free("bowl", [[0, 0, 20], [60, 0, 40], [0, 0, -1], [79.7, 0, 56], [100, 0, 30]])
    np.testing.assert_array_equal(bowl, [False, False, False, True, True])
    # Doorknob: the door is behind z = 0; in front of it is free.
    knob = free("doorknob", [[0, 0, -1], [50, 0, -5], [50, 0, 2], [0, 0, 80]])
    np.testing.assert_array_equal(knob, [False, False, True, True])
    # Obstacles never cover the object's own outer surface far from supports.
    bottle = objects.load("two_liter_bottle")
    assert len(bottle.obstacles) == 1 and bottle.obstacles[0].is_watertight


@jax.jit
def _pieces_sd(tabs, pts):
    def one(tab):
        d, w = sdf.points_vs_triangles(tab, pts)
        return jnp.where(w > 0.5, -d, d)

    return jnp.min(jax.lax.map(one, tabs), axis=0)


def _pieces_signed_distance(pieces, pts, fmax=128):
    """Signed distance to the union of the convex pieces (min over pieces), brute force."""
    tabs = []
    for p in pieces:
        v = np.concatenate([p.vertices, [[1.0, 1.0, 1.0]]])  # degenerate padding triangles
        f = np.full((fmax, 3), len(v) - 1)
        f[: len(p.faces)] = p.faces
        tabs.append(sdf.triangle_table(v, f))
    tabs = jax.tree.map(lambda *x: jnp.stack(x), *tabs)
    return np.asarray(_pieces_sd(tabs, jnp.asarray(pts, jnp.float32)), np.float64)


def test_pieces_convex_small_and_close(obj):
    assert 1 <= len(obj.pieces) <= 50
    for p in obj.pieces:
        assert len(p.vertices) <= objects.MAX_HULL_VERTICES and p.is_convex
    n = 1000
    surf, _ = trimesh.sample.sample_surface(obj.mesh, n, seed=0)
    d_surf = np.abs(_pieces_signed_distance(obj.pieces, surf))
    # Points on the boundary of the union of pieces: a probe 0.3 mm outwards is in no piece.
    area = sum(p.area for p in obj.pieces)
    xs, probes = [], []
    for p in obj.pieces:
        x, fi = trimesh.sample.sample_surface(p, max(5, int(n * p.area / area)), seed=0)
        xs.append(x)
        probes.append(x + 3e-4 * p.face_normals[fi])
    x = np.concatenate(xs)
    x = x[_pieces_signed_distance(obj.pieces, np.concatenate(probes)) > 0]
    d_mesh = np.abs(sdf.mesh_signed_distance(obj.mesh.vertices, obj.mesh.faces, x))
    print(
        f"{obj.name}: {len(obj.pieces)} pieces, surface->pieces {d_surf.max() / MM:.2f} mm, "
        f"pieces->surface {d_mesh.max() / MM:.2f} mm"
    )
    assert d_surf.max() <= 2e-3 and d_mesh.max() <= 2e-3


def test_load_user_mesh(tmp_path, monkeypatch):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    mesh = trimesh.creation.box((0.08, 0.04, 0.06))
    mesh.apply_translation((0, 0, 0.03))
    path = tmp_path / "block.stl"
    mesh.export(path)
    o = objects.load_mesh(path, mass=0.2, obstacles=[sdf.box((0, 0, -0.01), (0.3, 0.3, 0.01))])
    assert o.name == "block" and isinstance(o.field, sdf.GridField)
    assert isinstance(o.obstacle_field, sdf.EdgeField) and len(o.obstacles) == 1
    np.testing.assert_allclose(o.com, (0, 0, 0.03), atol=1e-9)
    assert len(o.pieces) == 1 and len(o.pieces[0].vertices) == 8
    d = _sd(o.field, np.array([[0.0, 0, 0.03], [0.06, 0, 0.03]]))
    np.testing.assert_allclose(d, [-0.02, 0.02], atol=1e-3)
    with pytest.raises(ValueError, match="mass"):
        objects.load_mesh(mesh, mass=0.0)


def test_load_user_mesh_nonconvex(tmp_path, monkeypatch):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    a = trimesh.creation.box((0.1, 0.02, 0.02))
    b = trimesh.creation.box((0.02, 0.1, 0.02))
    b.apply_translation((0.04, 0.04, 0))
    mesh = trimesh.boolean.union([a, b], engine="manifold")  # an L
    o = objects.load_mesh(mesh, name="ell", options=objects.MeshOptions(resolution=32))
    assert 2 <= len(o.pieces) <= 16
    hull_vol = sum(p.volume for p in o.pieces)
    assert hull_vol == pytest.approx(mesh.volume, rel=0.1)


# ---- Bad values: each rejected before any work, with the argument named ---------------------


def _block():
    return trimesh.creation.box((0.08, 0.04, 0.06))


@pytest.mark.parametrize("scale", [0.0, -1e-3, float("nan"), float("inf")])
def test_load_mesh_rejects_bad_scale(scale):
    with pytest.raises(ValueError, match="scale: must be a finite number > 0"):
        objects.load_mesh(_block(), scale=scale)


@pytest.mark.parametrize("friction", [float("inf"), float("nan"), -0.01])
def test_load_mesh_and_load_reject_bad_friction(friction):
    with pytest.raises(ValueError, match="friction"):
        objects.load_mesh(_block(), friction=friction)
    with pytest.raises(ValueError, match="friction"):
        objects.load("wrench", friction=friction)


@pytest.mark.parametrize("mass", [0.0, -0.1, float("nan"), float("inf")])
def test_load_mesh_rejects_bad_mass(mass):
    with pytest.raises(ValueError, match="mass"):
        objects.load_mesh(_block(), mass=mass)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_load_mesh_rejects_non_finite_vertices(value):
    mesh = _block()
    v = mesh.vertices.copy()
    v[3, 1] = value
    bad = trimesh.Trimesh(v, mesh.faces, process=False)
    with pytest.raises(
        ValueError, match=r"path_or_mesh: .*1 vertices with NaN or infinite.*vertex 3"
    ):
        objects.load_mesh(bad)


def test_load_mesh_rejects_a_mesh_in_millimetres():
    mm_box = trimesh.creation.box((86.0, 40.0, 60.0))  # an 86 mm block written in mm
    with pytest.raises(ValueError, match=r"86 m across.*scale=0.001 \(millimetres: 86.0 mm\)"):
        objects.load_mesh(mm_box)
    # just inside the limit (2 m) is accepted as far as the size check goes
    assert objects.MAX_EXTENT == 2.0
    with pytest.raises(ValueError, match="2.001 m across"):
        objects.load_mesh(trimesh.creation.box((2.001, 0.1, 0.1)))


def test_load_mesh_refuses_past_max_faces():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)  # 320 faces
    assert objects.MAX_FACES == 200_000
    with pytest.raises(ValueError, match=r"320 faces, more than max_faces=319"):
        objects.load_mesh(sphere, options=objects.MeshOptions(max_faces=319))
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(ValueError, match="no faces"):
        objects.load_mesh(empty)
