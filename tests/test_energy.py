"""Contact energy and legality vs independent float64 references (MuJoCo C + trimesh)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import trimesh

from atr_jax.grasp import evaluate
from atr_jax.model import hand, objects, scene
from atr_jax.planning import anneal, energy

OBJECT = "two_liter_bottle"


@pytest.fixture(scope="module")
def compiled():
    return scene.compile_scene(None, objects.load(OBJECT))


def _legal_states(sc, design, n, seed=0, want=24):
    """Random states near the object (legal by the planner's check)."""
    space = anneal.search_space(design)
    keys = jax.random.split(jax.random.key(seed), n)
    x = jax.vmap(lambda k: anneal.initial_state(k, space, "random"))(keys)
    # Pull the wrist towards the object so that sites are within ~0-150 mm of the surface.
    x = x.at[:, :3].multiply(0.5)
    e, legal = jax.vmap(evaluate.state_energy, in_axes=(None, None, None, 0))(
        sc, design.lower, design.upper, x
    )
    idx = np.nonzero(np.asarray(legal))[0][:want]
    return np.asarray(x)[idx], np.asarray(e)[idx]


def _reference_energy(model, mesh, com, x):
    """float64: MuJoCo C site poses, trimesh closest points, GraspIt's formula (mm)."""
    data = mujoco.MjData(model)
    # GraspIt's axis-angle -> quaternion in float64, independent of the kernel's Rodrigues.
    th, ph, al = x[3:6]
    axis = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    quat = np.concatenate([[np.cos(al / 2)], np.sin(al / 2) * axis])
    data.qpos[:] = np.concatenate([x[:3] + com, quat, x[6:]])
    mujoco.mj_kinematics(model, data)
    sites = data.site_xpos.copy()
    normals = data.site_xmat.reshape(-1, 3, 3)[:, :, 2]
    closest, dist, _ = trimesh.proximity.closest_point(mesh, sites)
    p = (closest - sites) * 1000.0
    norm = np.linalg.norm(p, axis=1)
    cos = np.sum(normals * p, axis=1) / np.maximum(norm, 1e-12)
    return float(np.mean(norm + 50.0 * (1.0 - cos)))


def test_energy_matches_float64_reference(compiled):
    design = hand.paper_hand()
    sc = compiled.scene
    x, e_grid = _legal_states(sc, design, 512)
    assert len(x) >= 10
    e_exact = np.asarray(
        jax.vmap(evaluate.exact_state_energy, in_axes=(None, 0))(sc, jnp.asarray(x))
    )
    ref = np.array(
        [_reference_energy(compiled.model, compiled.obj.mesh, compiled.obj.com, xi) for xi in x]
    )
    rel_exact = np.abs(e_exact - ref) / ref
    rel_grid = np.abs(e_grid - ref) / ref
    print(
        f"energy rel. error vs float64 reference: exact field max {rel_exact.max():.2e}, "
        f"grid max {rel_grid.max():.2e} median {np.median(rel_grid):.2e} (n={len(x)})"
    )
    # The exact field differs from the faceted mesh only by the facet sagitta (< 0.1 mm).
    assert rel_exact.max() <= 1e-3
    # The planner's grid (2 mm nodes, interpolated normals; beyond its 60 mm margin an upper
    # bound) is an approximation; the energies atr-jax reports are re-scored on the exact field.
    assert np.median(rel_grid) <= 3e-3 and rel_grid.max() <= 3e-2


def test_energy_terms_known_cases():
    """A site 10 mm from a plane-like surface pointing at it: 10; pointing away: 10 + 100."""
    grid_like = objects.load(OBJECT)
    sc = scene.compile_scene(None, grid_like).scene
    # Site 10 mm outside the bottle's side wall (r = 54 mm) at mid-height, facing the axis.
    site = jnp.asarray([[0.064, 0.0, 0.1]], jnp.float32)
    facing = jnp.asarray([[-1.0, 0.0, 0.0]], jnp.float32)
    dist, align = energy.contact_terms(sc.field, site, facing)
    np.testing.assert_allclose(float(dist[0]), 10.0, atol=0.05)
    np.testing.assert_allclose(float(align[0]), 0.0, atol=0.05)
    dist, align = energy.contact_terms(sc.field, site, -facing)
    np.testing.assert_allclose(float(align[0]), 100.0, atol=0.05)
    dist, align = energy.contact_terms(sc.field, site, jnp.asarray([[0.0, 1.0, 0.0]], jnp.float32))
    np.testing.assert_allclose(float(align[0]), 50.0, atol=0.05)


def test_segment_distance_vs_numpy():
    rng = np.random.default_rng(0)

    def brute(p1, q1, p2, q2):
        s = np.linspace(0, 1, 401)
        a = p1 + s[:, None] * (q1 - p1)
        b = p2 + s[:, None] * (q2 - p2)
        return np.min(np.linalg.norm(a[:, None] - b[None], axis=-1))

    seg = jax.jit(energy.segment_distance)
    for _ in range(50):
        p1, q1, p2, q2 = rng.normal(size=(4, 3))
        got = float(seg(*(jnp.asarray(v, jnp.float32) for v in (p1, q1, p2, q2))))
        assert abs(got - brute(p1, q1, p2, q2)) < 5e-3


def test_initial_pose_has_no_self_collision(compiled):
    design = hand.paper_hand()
    sc = compiled.scene
    rot = jnp.eye(3)
    pos = jnp.asarray([0.0, 0.0, 0.6])  # far above the object
    pts = energy.hand_points(sc, pos, rot, design.init)
    leg = energy.legality(sc, pts, design.init, design.lower, design.upper)
    assert bool(leg.self_collision) and bool(leg.penetration) and bool(leg.limits)


def test_legality_detects_each_violation(compiled):
    design = hand.paper_hand()
    sc = compiled.scene
    far = jnp.asarray([0.0, 0.0, 0.6])
    rot = jnp.eye(3)
    q = design.init
    # Penetration: palm centre inside the bottle.
    pts = energy.hand_points(sc, jnp.asarray([0.0, 0.0, 0.15]), rot, q)
    assert not bool(energy.legality(sc, pts, q, design.lower, design.upper).penetration)
    # Obstacle: hand below the support plane.
    pts = energy.hand_points(sc, jnp.asarray([0.3, 0.0, -0.05]), rot, q)
    assert not bool(energy.legality(sc, pts, q, design.lower, design.upper).penetration)
    # Finger-finger: left and middle finger at the same abduction angle.
    q2 = q.at[0].set(0.0)
    pts = energy.hand_points(sc, far, rot, q2)
    assert not bool(energy.legality(sc, pts, q2, design.lower, design.upper).self_collision)
    # Distal link folded into the palm: full flexion of both joints.
    q3 = q.at[8].set(design.upper[8]).at[10].set(design.upper[10])
    pts = energy.hand_points(sc, far, rot, q3)
    assert not bool(energy.legality(sc, pts, q3, design.lower, design.upper).self_collision)
    # Joint limits.
    q4 = q.at[2].set(design.upper[2] + 0.1)
    pts = energy.hand_points(sc, far, rot, q4)
    assert not bool(energy.legality(sc, pts, q4, design.lower, design.upper).limits)


@pytest.mark.slow  # 35 s; the float64 reference test covers the batched energy quickly
def test_vmap_equals_loop(compiled):
    design = hand.paper_hand()
    sc = compiled.scene
    x, _ = _legal_states(sc, design, 128, want=8)
    batched = jax.vmap(evaluate.state_energy, in_axes=(None, None, None, 0))(
        sc, design.lower, design.upper, jnp.asarray(x)
    )
    for i in range(len(x)):
        e, legal = evaluate.state_energy(sc, design.lower, design.upper, jnp.asarray(x[i]))
        np.testing.assert_allclose(float(e), float(batched[0][i]), rtol=1e-5)
        assert bool(legal) == bool(batched[1][i])
