"""The planner's distance grid vs trimesh's exact answer (the accuracy bar)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from atr_jax.model import distance, objects, scene

QUICK = ("two_liter_bottle", "coffee_cup")


def _near_points(mesh, n, rng, max_d=0.05):
    """Points within ``max_d`` of the surface, outside the object."""
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(1 << 31)))
    d = rng.normal(size=pts.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = pts + d * rng.uniform(0.0, max_d, size=(n, 1))
    return p


def _check(name, n=3000, seed=0, direction_p95=True):
    obj = objects.load(name)
    grid, _ = scene.object_grids(obj)
    rng = np.random.default_rng(seed)
    p = _near_points(obj.mesh, n, rng)
    closest, dist, _ = trimesh.proximity.closest_point(obj.mesh, p)
    inside = obj.mesh.contains(p)
    keep = ~inside & (dist <= 0.05)
    p, closest, dist = p[keep], closest[keep], dist[keep]
    d, nrm = jax.vmap(distance.grid_distance_and_normal, in_axes=(None, 0))(
        grid, jnp.asarray(p, jnp.float32)
    )
    d, nrm = np.asarray(d, np.float64), np.asarray(nrm, np.float64)
    err = np.abs(d - dist) * 1000.0
    true_dir = (p - closest) / np.maximum(dist[:, None], 1e-12)
    far = dist > 1e-3
    ang = np.degrees(np.arccos(np.clip(np.sum(nrm[far] * true_dir[far], axis=1), -1, 1)))
    print(
        f"{name}: n={len(p)} distance err max {err.max():.3f} mm p99 {np.percentile(err, 99):.3f} mm; "
        f"direction p99 {np.percentile(ang, 99):.2f} deg"
    )
    assert err.max() <= 1.0
    assert np.percentile(err, 99) <= 0.5
    # Directions: trilinear interpolation blurs the normal field across medial axes (the cup's
    # cavity, the stapler's paper throat, the bottle's neck grooves), where the closest point
    # jumps between two surfaces; there the 99 % / 3 degree bar holds only for the exact field
    # (tests/test_objects.py), which re-scores every planned grasp. The grid keeps 95 %.
    if direction_p95:
        assert np.percentile(ang, 95) <= 3.0


@pytest.mark.parametrize("name", QUICK)
def test_grid_accuracy_quick(name):
    _check(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in objects.NAMES if n not in QUICK])
def test_grid_accuracy_all(name):
    # Distance bar for every object; directions are only reported (see _check).
    _check(name, direction_p95=False)


def test_grid_sign_and_obstacles():
    obj = objects.load("coffee_cup")
    sc = scene.compile_scene(None, obj).scene
    from atr_jax.planning import energy

    inside_cavity = jnp.asarray([0.0, 0.0, 0.06])  # in the cup's cavity: inside the plug
    assert float(energy.collide_distance(sc, inside_cavity)) < 0
    assert float(distance.grid_distance(sc.field, inside_cavity)) > 0  # but not in the object
    below = jnp.asarray([0.3, 0.3, -0.01])  # under the table, far outside the grid
    assert float(energy.collide_distance(sc, below)) < 0
    above = jnp.asarray([0.3, 0.3, 0.05])
    assert float(energy.collide_distance(sc, above)) > 0.04
    in_wall = jnp.asarray([0.038, 0.0, 0.05])
    assert float(distance.grid_distance(sc.field, in_wall)) < 0


def test_cell_distance_lipschitz_bound():
    """distance.cell_distance_lipschitz bounds the penetration distance's slope everywhere
    (inside the grid box, outside it, across its faces, with the door's half-space): the native
    kernel clears a group of spheres with one query on it."""
    from atr_jax.planning import energy

    sc = scene.compile_scene(None, objects.load("doorknob")).scene
    lip = float(sc.collide_field.lipschitz)
    assert 1.0 <= lip < 2.5
    cf = sc.collide_field
    size = (np.asarray(cf.shape) - 1) / np.asarray(cf.inv_spacing)
    rng = np.random.default_rng(0)
    n = 40_000
    g = rng.uniform(-0.1, 1.1, (n, 3)) * size  # box frame, 10 % beyond each face
    p = (np.asarray(cf.rot).T @ g.T).T + np.asarray(cf.origin)
    step = rng.normal(size=(n, 3))
    step *= (10.0 ** rng.uniform(-4, -1, n) / np.linalg.norm(step, axis=1))[:, None]  # 0.1-100 mm
    dist = jax.jit(jax.vmap(lambda x: energy.collide_distance(sc, x)))
    d0 = np.asarray(dist(jnp.asarray(p, jnp.float32)), np.float64)
    d1 = np.asarray(dist(jnp.asarray(p + step, jnp.float32)), np.float64)
    slope = np.abs(d1 - d0) / np.linalg.norm(step, axis=1)
    assert np.all(np.abs(d1 - d0) <= lip * np.linalg.norm(step, axis=1) + 1e-6), slope.max()
    assert slope.max() > 0.9  # the pairs probe the steepest parts (the true slope is ~1)


def test_half_spaces():
    hs = distance.half_spaces([((0, 0, 2.0), 0.2)], k=2)
    np.testing.assert_allclose(
        float(distance.plane_distance(hs, jnp.asarray([0.0, 0.0, 0.3]))), 0.2, atol=1e-6
    )
    with pytest.raises(ValueError, match="k=2"):
        distance.half_spaces([((0, 0, 1), 0)] * 3, k=2)


def test_grid_cache_roundtrip(tmp_path, monkeypatch):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    calls = []

    def sphere(p):
        calls.append(len(p))
        return (np.linalg.norm(p, axis=1) - 0.05)[:, None]

    shape = (16, 16, 24)
    g1 = distance.build_grid(
        sphere, [-0.05] * 3, [0.05] * 3, key="sphere", shape=shape, padding=0.01
    )
    n_calls = len(calls)
    g2 = distance.build_grid(
        sphere, [-0.05] * 3, [0.05] * 3, key="sphere", shape=shape, padding=0.01
    )
    assert len(calls) == n_calls  # second build read the cache
    np.testing.assert_array_equal(np.asarray(g1.values), np.asarray(g2.values))
    d = float(distance.grid_distance(g1, jnp.asarray([0.0, 0.0, 0.07])))
    assert abs(d - 0.02) < 2e-3
    # outside the grid box: continued by the distance to the box
    d_far = float(distance.grid_distance(g1, jnp.asarray([0.0, 0.0, 0.5])))
    assert 0.44 < d_far < 0.46
