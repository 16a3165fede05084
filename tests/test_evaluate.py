"""evaluate.py: rank() on hand-made arrays, evaluate_object on a tiny run, grasp_and_score
batched vs one at a time."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax.grasp import autograsp, evaluate
from atr_jax.model import hand, objects, scene
from atr_jax.planning import anneal, planner

OBJECT = "two_liter_bottle"


def _config(n_chains, n_steps, top_k, tries_per_turn=1, chunk_size=None):
    chain = anneal.ChainSettings(
        n_steps=n_steps, init="random_legal", tries_per_turn=tries_per_turn
    )
    plan = planner.PlanSettings(n_chains=n_chains, chain=chain, chunk_size=chunk_size)
    return evaluate.EvalConfig(plan, top_k=top_k)


CONFIG = _config(8, 300, 3)


def test_rank_filters_orders_and_pads():
    inf = np.inf
    energies = np.array([5.0, 3.0, inf, 3.0, 1.0, 7.0, 3.0])
    eps = np.array([0.4, 0.2, 0.5, 0.3, -0.1, 0.0, 0.3])
    # Force closure (eps > 0) and a found grasp (finite energy): 0, 1, 3, 6. Lowest energy first;
    # 1, 3, 6 tie at 3.0 -> higher epsilon first (3 and 6 tie again: stable, lower index first).
    # Grasp 0 has the highest epsilon but the highest energy: it comes last.
    np.testing.assert_array_equal(evaluate.rank(energies, eps, 6), [3, 6, 1, 0, -1, -1])
    np.testing.assert_array_equal(evaluate.rank(energies, eps, 2), [3, 6])
    # the data tells the two orders apart: a naive sort, energy first, gives the ranking; the
    # same sort with epsilon first would not
    ok = [i for i in range(len(energies)) if eps[i] > 0 and np.isfinite(energies[i])]
    assert sorted(ok, key=lambda i: (energies[i], -eps[i], i)) == [3, 6, 1, 0]
    assert sorted(ok, key=lambda i: (-eps[i], energies[i], i)) == [0, 3, 6, 1]
    out = evaluate.rank(energies, -np.abs(eps), 3)  # nothing in force closure
    np.testing.assert_array_equal(out, [-1, -1, -1])
    assert np.issubdtype(out.dtype, np.integer)
    np.testing.assert_array_equal(evaluate.rank(np.array([2.0]), np.array([1e-9]), 1), [0])


@pytest.fixture(scope="module")
def compiled():
    return scene.compile_scene(None, objects.load(OBJECT))


@pytest.fixture(scope="module")
def result(compiled):
    d = hand.paper_hand()
    return evaluate.evaluate_object(jax.random.key(0), compiled.scene, d.lower, d.upper, CONFIG)


def test_evaluate_object(result):
    r, n, k = result, CONFIG.plan.n_chains, CONFIG.top_k
    shapes = {
        "energies": (n,), "planner_energies": (n,), "steps_to_threshold": (n,), "epsilon": (n,),
        "force_closure": (n,), "kept_q": (k, 24), "kept_mask": (k,), "kept_index": (k,),
        "preshape_x": (n, 30), "grasp_q": (n, 24), "grasp_wrist": (n, 3, 4), "n_contacts": (n,),
        "reached_threshold": (n,), "n_draws": (n,), "n_legal": (n,), "n_iterations": (n,),
    }  # fmt: skip
    for field, shape in shapes.items():
        assert np.shape(getattr(r, field)) == shape, field
    assert set(r.timings) == {"plan", "grasp", "rank"}
    # GraspIt's budget: every chain ran CONFIG.plan.chain.n_steps legal iterations (none hit the draw cap)
    np.testing.assert_array_equal(r.n_legal, CONFIG.plan.chain.n_steps)
    assert (r.n_iterations >= r.n_legal).all() and (r.n_draws >= r.n_iterations).all()
    reached = r.reached_threshold
    assert ((r.steps_to_threshold >= 1) & (r.steps_to_threshold <= CONFIG.plan.chain.n_steps)).all()
    np.testing.assert_array_equal(r.steps_to_threshold[~reached], CONFIG.plan.chain.n_steps)
    found = np.isfinite(r.planner_energies)
    assert found.sum() >= n // 2  # 300 iterations from random legal starts find legal states
    assert np.all(np.isfinite(r.energies[found])) and np.all(np.isinf(r.energies[~found]))
    assert np.all(r.epsilon[~found] == -1.0)
    np.testing.assert_array_equal(r.force_closure, r.epsilon > 0)
    assert np.all((r.n_contacts >= 0) & (r.n_contacts <= 8 + autograsp.N_PALM_SLOTS))  # 8 links
    # The planner's grid energies agree with the exact re-scoring.
    np.testing.assert_allclose(r.planner_energies[found], r.energies[found], rtol=3e-2)
    # Closed grasps: only flexion moved from the planned state; wrists are proper rotations.
    pre_q = r.preshape_x[:, 6:]
    other = np.setdiff1d(np.arange(hand.N_DOF), hand.FLEXION)
    np.testing.assert_allclose(r.grasp_q[found][:, other], pre_q[found][:, other], atol=1e-6)
    rot = r.grasp_wrist[found, :, :3]
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, 1, 2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-5
    )
    # Kept: valid distinct indices of force-closure grasps, ranked by energy then epsilon.
    kept = r.kept_index
    np.testing.assert_array_equal(r.kept_mask, kept >= 0)
    valid = kept[kept >= 0]
    n_ok = int(np.sum(r.force_closure & np.isfinite(r.energies)))
    assert len(valid) == min(k, n_ok)
    assert np.all(kept[len(valid) :] == -1) and np.all(r.kept_mask[: len(valid)])
    assert len(set(valid.tolist())) == len(valid) and np.all(valid < n)
    assert np.all(r.epsilon[valid] > 0)
    e, ep = r.energies[valid], r.epsilon[valid]
    assert np.all((np.diff(e) > 0) | ((np.diff(e) == 0) & (np.diff(ep) <= 0)))
    # No better force-closure grasp was left out.
    rest = np.setdiff1d(np.nonzero(r.force_closure & found)[0], valid)
    if len(valid) == k and len(rest):
        assert r.energies[rest].min() >= e[-1]
    rel = np.abs(r.planner_energies[found] - r.energies[found]) / r.energies[found]
    print(
        f"found {found.sum()}/{n}, force closure {n_ok}, kept {valid.tolist()}, "
        f"energies {np.round(e, 2).tolist()}, planner/exact max rel {rel.max():.1e}"
    )
    np.testing.assert_array_equal(kept, evaluate.rank(r.energies, r.epsilon, k))
    np.testing.assert_array_equal(r.kept_q[r.kept_mask], r.grasp_q[valid])
    np.testing.assert_array_equal(r.kept_q[~r.kept_mask], 0.0)


def test_grasp_and_score_batch_equals_loop(compiled, result):
    """One-grasp calls give what the vmapped call inside evaluate_object gave (all 8 chains in
    one batch): same closed joints, wrist, contact count and epsilon."""
    d = hand.paper_hand()
    params = autograsp.AutograspParams()
    for i in np.nonzero(np.isfinite(result.planner_energies))[0][:3]:
        x = jnp.asarray(result.preshape_x[i : i + 1], jnp.float32)
        one, eps = evaluate.grasp_and_score(compiled.scene, x, d.lower, d.upper, params)
        np.testing.assert_allclose(np.asarray(one.q[0]), result.grasp_q[i], atol=1e-5)
        np.testing.assert_allclose(
            np.asarray(one.wrist_pos[0]), result.grasp_wrist[i, :, 3], atol=1e-6
        )
        np.testing.assert_allclose(
            np.asarray(one.wrist_rot[0]), result.grasp_wrist[i, :, :3], atol=1e-6
        )
        assert int(np.asarray(one.contact_valid[0]).sum()) == result.n_contacts[i]
        np.testing.assert_allclose(float(eps[0]), result.epsilon[i], atol=1e-4)


@pytest.mark.slow  # compiles the object-batched programs (~1.5 min on 2 cores)
def test_objects_in_one_program_equal_per_object_and_memory_check(compiled):
    d = hand.paper_hand()
    scenes = [
        compiled.scene,
        scene.compile_scene(None, objects.load("aerosol_can")).scene,
    ]
    cfg = _config(4, 60, 2)
    keys = [jax.random.key(5), jax.random.key(6)]
    batched = evaluate.evaluate(keys, scenes, d.lower, d.upper, cfg)
    for k, sc, b in zip(keys, scenes, batched, strict=True):
        single = evaluate.evaluate_object(k, sc, d.lower, d.upper, cfg)
        np.testing.assert_allclose(
            b.planner_energies, single.planner_energies, rtol=1e-4, atol=1e-5
        )
        np.testing.assert_array_equal(b.steps_to_threshold, single.steps_to_threshold)
    # tries per loop turn change the speed, not the result (CPU default: 1)
    assert planner.auto_tries_per_turn() == 1
    eleven = evaluate.evaluate(keys, scenes, d.lower, d.upper, _config(4, 60, 2, 11))
    for a, b in zip(batched, eleven, strict=True):
        # the same draws and decisions; the batched energy may round in the last float32 bit
        for name in ("steps_to_threshold", "n_draws", "kept_index"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        for name in ("planner_energies", "preshape_x"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-5, atol=1e-6)
    auto = _config(4, 60, 2, chunk_size="auto")
    for batch_objects in (True, False):
        resolved = evaluate.check_memory(
            scenes, d.lower, d.upper, auto, batch_objects=batch_objects
        )
        assert resolved.plan.chunk_size == 4  # a few chains fit the CPU at once
    grasps, eps = evaluate.grasp_in_chunks(
        scenes[0],
        jnp.asarray(batched[0].preshape_x, jnp.float32),
        d.lower,
        d.upper,
        autograsp.AutograspParams(),
        chunk_size=3,
    )
    np.testing.assert_allclose(
        np.asarray(eps)[batched[0].force_closure],
        batched[0].epsilon[batched[0].force_closure],
        rtol=1e-4,
        atol=1e-6,
    )


def _pyramid_wrenches_numpy(points, normals, mu, com, rho):
    """float64 friction-pyramid wrenches, written from GRASPIT.md Sec. 4 with the paper's EIGHT
    edges as a literal (Duff et al. 2017 tangent basis, as quality.grasp_wrenches documents)."""
    out = []
    for p, n in zip(points, normals, strict=True):
        n = n / np.linalg.norm(n)
        sign = 1.0 if n[2] >= 0 else -1.0
        a = -1.0 / (sign + n[2])
        b = n[0] * n[1] * a
        t1 = np.array([1.0 + sign * n[0] ** 2 * a, sign * b, -sign * n[0]])
        t2 = np.array([b, sign + n[1] ** 2 * a, -n[1]])
        for j in range(8):
            th = 2 * np.pi * j / 8
            f = n + mu * (np.cos(th) * t1 + np.sin(th) * t2)
            out.append(np.concatenate([f, np.cross(p - com, f) / rho]))
    return np.array(out)


def test_epsilon_of_evaluated_grasps_recomputed_independently(compiled, result):
    """evaluate_object's epsilons against numpy wrenches (8 edges) + scipy qhull in float64,
    from the closed grasps' contacts (catches a changed cone in the path evaluate uses)."""
    from scipy.spatial import ConvexHull, QhullError

    d = hand.paper_hand()
    sc = compiled.scene
    x = jnp.asarray(result.preshape_x, jnp.float32)
    grasps, _ = evaluate.grasp_and_score(sc, x, d.lower, d.upper, autograsp.AutograspParams())
    pos, nrm = np.asarray(grasps.contact_pos, np.float64), np.asarray(grasps.contact_normal)
    valid = np.asarray(grasps.contact_valid)
    com, rho, mu = np.asarray(sc.com, np.float64), float(sc.max_radius), float(sc.friction)
    n_inside = 0
    for i in np.nonzero(np.isfinite(result.planner_energies))[0]:
        np.testing.assert_allclose(np.asarray(grasps.q[i]), result.grasp_q[i], atol=1e-5)
        w = _pyramid_wrenches_numpy(pos[i][valid[i]], nrm[i][valid[i]].astype(np.float64), mu,
                                    com, rho)  # fmt: skip
        try:
            ref = float(np.min(-ConvexHull(w).equations[:, -1])) if len(w) >= 7 else -np.inf
        except QhullError:
            ref = -np.inf  # flat hull: no force closure
        eps = result.epsilon[i]
        if ref > 1e-4:
            n_inside += 1
            assert eps == pytest.approx(ref, rel=1e-3), (i, eps, ref)
        else:
            assert eps <= max(ref, 0.0) + 1e-5, (i, eps, ref)
    print(f"{n_inside} force-closure grasps recomputed")
    assert n_inside >= 1
