"""Epsilon quality: float64 references (scipy qhull, nnls min-norm point) and properties.

Every batched epsilon call (``evaluate.epsilons``, the one batch edge of ``quality.epsilon``)
uses one padded shape, ``(32, 64, 6)``, so the file compiles the kernel only a few times.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import nnls

from atr_jax.bench import bench_quality
from atr_jax.grasp.evaluate import epsilons
from atr_jax.grasp.quality import (
    epsilon,
    grasp_wrenches,
    qhull_epsilon,
    random_wrench_sets,
)

B, K = 32, 64


def _eps(sets):
    """Epsilon of up to 32 ``(w, mask)`` sets, padded with masked garbage to ``(32, 64, 6)``."""
    rng = np.random.default_rng(123)
    w = 1e3 * rng.standard_normal((B, K, 6))  # garbage in every masked slot
    m = np.zeros((B, K), bool)
    for i, (wi, mi) in enumerate(sets):
        w[i, : len(wi)] = np.where(mi[:, None], wi, w[i, : len(wi)])
        m[i, : len(wi)] = mi
    out = epsilons(jnp.asarray(w, jnp.float32), jnp.asarray(m))
    return np.asarray(out, np.float64)[: len(sets)]


def _min_norm_dist(w):
    """float64 distance from the origin to conv(w): nnls with a heavily weighted sum-to-one row."""
    big = 1e4
    a = np.vstack([w.T, big * np.ones((1, len(w)))])
    lam, _ = nnls(a, np.concatenate([np.zeros(6), [big]]), maxiter=10_000)
    return float(np.linalg.norm(w.T @ (lam / lam.sum())))


def _reference(w):
    """Signed float64 epsilon: qhull inside, minus the nnls distance outside."""
    q = qhull_epsilon(w)
    return q if q > 0 else -_min_norm_dist(w)


def _gauss_sets(rng, n, offset):
    sets = []
    for _ in range(n):
        k = int(rng.integers(7, K + 1))
        w = rng.standard_normal((k, 6)) + offset * rng.standard_normal(6)[None, :]
        sets.append((w, np.ones(k, bool)))
    return sets


def _cylinder_sets(n, seed):
    w, m = random_wrench_sets(jax.random.key(seed), n, K, "cylinder")
    w, m = np.asarray(w, np.float64), np.asarray(m)
    return [(w[i][m[i]], np.ones(m[i].sum(), bool)) for i in range(n)]


def _check_against_reference(sets):
    eps = _eps(sets)
    ref = np.array([_reference(w[m]) for w, m in sets])
    scale = np.array([np.linalg.norm(w[m], axis=1).max() for w, m in sets])
    ok = np.isfinite(ref)
    # Inside: 1e-4 relative; float32 limits near-zero epsilons to ~1e-6 of the wrench scale.
    inside = ok & (ref > 1e-2 * scale)
    outside = ok & (ref < -1e-2 * scale)
    rel = np.abs(eps - ref) / np.abs(ref)
    err = np.abs(eps - ref) / scale
    print(
        f"\n{inside.sum()} inside: max rel err {rel[inside].max(initial=0):.2e}; "
        f"{outside.sum()} outside: max rel err {rel[outside].max(initial=0):.2e}; "
        f"max abs err / scale {err[ok].max():.2e}"
    )
    assert np.all(rel[inside] <= 1e-4), (eps[inside], ref[inside])
    assert np.all(rel[outside] <= 1e-3), (eps[outside], ref[outside])
    bad = err > 1e-5
    assert not np.any(bad[ok]), (eps[bad], ref[bad], scale[bad])
    assert np.all(np.sign(eps[inside | outside]) == np.sign(ref[inside | outside]))
    return inside.sum(), outside.sum()


def test_epsilon_matches_qhull_gaussian():
    rng = np.random.default_rng(0)
    n_in, n_out = _check_against_reference(_gauss_sets(rng, 24, 0.3) + _gauss_sets(rng, 8, 1.5))
    assert n_in >= 10 and n_out >= 5


def test_epsilon_matches_qhull_cylinder_grasps():
    n_in, _ = _check_against_reference(_cylinder_sets(32, seed=1))
    assert n_in >= 10


def test_known_polytopes():
    cross = np.concatenate([np.eye(6), -np.eye(6)])
    cube = np.array(np.meshgrid(*[[-1.0, 1.0]] * 6, indexing="ij")).reshape(6, -1).T
    scaled = 2.5 * cross
    eps = _eps([(cross, np.ones(12, bool)), (cube, np.ones(64, bool)), (scaled, np.ones(12, bool))])
    np.testing.assert_allclose(eps, [1 / math.sqrt(6), 1.0, 2.5 / math.sqrt(6)], rtol=1e-5)


def test_padding_is_inert():
    rng = np.random.default_rng(2)
    w = rng.standard_normal((B, K, 6)).astype(np.float32)
    m = np.arange(K)[None, :] < rng.integers(7, K + 1, B)[:, None]
    base = epsilons(jnp.asarray(np.where(m[..., None], w, 0.0)), jnp.asarray(m))
    garbage = np.where(m[..., None], w, rng.standard_normal(w.shape) * 1e6).astype(np.float32)
    garbage[~m & (np.arange(K)[None, :] % 5 == 0)] = np.nan  # NaN rows are masked too
    out = epsilons(jnp.asarray(garbage), jnp.asarray(m))
    np.testing.assert_array_equal(np.asarray(out), np.asarray(base))


def test_degenerate_sets_never_positive():
    rng = np.random.default_rng(3)
    basis5 = np.linalg.qr(rng.standard_normal((6, 6)))[0][:, :5]
    sets = [
        # rank 5: the origin is in the relative interior of a flat hull
        (rng.standard_normal((40, 5)) @ basis5.T, np.ones(40, bool)),
        # rank 3
        (rng.standard_normal((64, 3)) @ basis5[:, :3].T, np.ones(64, bool)),
        # fewer than 7 valid
        (rng.standard_normal((6, 6)), np.ones(6, bool)),
        (np.concatenate([np.eye(3), -np.eye(3)]) @ np.eye(3, 6), np.ones(6, bool)),
        # all masked
        (rng.standard_normal((20, 6)), np.zeros(20, bool)),
        # symmetric but flat: +-e_i for 5 axes
        (np.concatenate([np.eye(6)[:5], -np.eye(6)[:5]]), np.ones(10, bool)),
    ]
    eps = _eps(sets)
    print("\ndegenerate eps:", eps)
    assert np.all(eps <= 0.0)
    assert eps[4] == 0.0


def test_scale_and_batch_shapes_and_loop():
    w, m = random_wrench_sets(jax.random.key(4), B, K, "gauss")
    eps = epsilons(w, m)
    assert eps.shape == (B,)
    np.testing.assert_allclose(epsilons(3.0 * w, m), 3.0 * eps, rtol=1e-5)
    # vmap at one edge: batched == one grasp at a time.
    one = jax.jit(epsilon)
    loop = np.array([float(one(w[i], m[i])) for i in range(3)])
    np.testing.assert_allclose(loop, np.asarray(eps)[:3], rtol=1e-6)
    with pytest.raises(ValueError, match="expected shape"):
        epsilon(w, m)  # one grasp: (K, 6), (K,)
    with pytest.raises(ValueError, match="epsilons"):
        epsilons(w.reshape(4, 8, K, 6), m.reshape(4, 8, K))  # one batch axis: (N, K, 6)


def _wrenches_numpy(points, normals, mask, mu, com, rho, n_edges):
    """Naive float64 loop with the same tangent basis (Duff et al. 2017)."""
    w, wm = [], []
    for k in range(len(points)):
        n = normals[k] / np.linalg.norm(normals[k])
        sign = 1.0 if n[2] >= 0 else -1.0
        a = -1.0 / (sign + n[2])
        b = n[0] * n[1] * a
        t1 = np.array([1.0 + sign * n[0] ** 2 * a, sign * b, -sign * n[0]])
        t2 = np.array([b, sign + n[1] ** 2 * a, -n[1]])
        for j in range(n_edges):
            th = 2 * math.pi * j / n_edges
            f = n + mu[k] * (math.cos(th) * t1 + math.sin(th) * t2)
            w.append(np.concatenate([f, np.cross(points[k] - com, f) / rho]))
            wm.append(mask[k])
    return np.array(w), np.array(wm)


def test_grasp_wrenches_matches_numpy_loop():
    rng = np.random.default_rng(5)
    kc = 6
    points = rng.standard_normal((kc, 3))
    normals = rng.standard_normal((kc, 3))
    normals[0] = [0, 0, 1.0]
    normals[1] = [0, 0, -1.0]
    normals[2] = [1e-7, 0, -1.0]
    mask = np.array([True, True, False, True, True, False])
    mu = rng.uniform(0.2, 1.0, kc)
    com = rng.standard_normal(3)
    w, wm = grasp_wrenches(
        jnp.asarray(points, jnp.float32),
        jnp.asarray(normals, jnp.float32),
        jnp.asarray(mask),
        jnp.asarray(mu, jnp.float32),
        jnp.asarray(com, jnp.float32),
        2.0,
        n_edges=8,
    )
    ref, ref_m = _wrenches_numpy(points, normals, mask, mu, com, 2.0, 8)
    assert w.shape == (kc * 8, 6) and wm.shape == (kc * 8,)
    np.testing.assert_allclose(np.asarray(w), ref, atol=2e-6)
    np.testing.assert_array_equal(np.asarray(wm), ref_m)
    # Cone edges: unit normal component, tangential part of length mu, orthogonal tangents.
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    f = np.asarray(w[:, :3], np.float64).reshape(kc, 8, 3)
    np.testing.assert_allclose(np.einsum("kec,kc->ke", f, n), 1.0, atol=1e-6)
    tang = f - n[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(tang, axis=-1), mu[:, None] * np.ones(8), atol=1e-6)
    # Scalar friction broadcasts.
    w2, _ = grasp_wrenches(
        jnp.asarray(points, jnp.float32),
        jnp.asarray(normals, jnp.float32),
        jnp.asarray(mask),
        0.5,
        jnp.asarray(com, jnp.float32),
        2.0,
    )
    ref2, _ = _wrenches_numpy(points, normals, mask, np.full(kc, 0.5), com, 2.0, 8)
    np.testing.assert_allclose(np.asarray(w2), ref2, atol=2e-6)


def test_bench_quality_rows():
    rows = bench_quality((32,), K, "cylinder", n_qhull=4, repeats=1)
    assert [r["name"] for r in rows] == ["epsilon", "qhull"]
    assert all(r["grasps_per_s"] > 0 for r in rows)
    assert {"batch", "device", "compile_s"} <= set(rows[0])


@pytest.mark.slow
def test_epsilon_matches_qhull_many():
    rng = np.random.default_rng(6)
    for seed in range(8):
        _check_against_reference(_gauss_sets(rng, 24, 0.3) + _gauss_sets(rng, 8, 1.5))
        _check_against_reference(_cylinder_sets(32, seed=100 + seed))


def test_paper_constants_eight_cone_edges_everywhere():
    """Eight friction-pyramid edges (GraspIt, GRASPIT.md Sec. 4) in every path that has a
    default: a changed default would silently change every epsilon."""
    import inspect

    from atr_jax.grasp import evaluate

    for fn in (grasp_wrenches, random_wrench_sets, evaluate.grasp_and_score):
        assert inspect.signature(fn).parameters["n_edges"].default == 8, fn.__name__
    w, m = grasp_wrenches(jnp.zeros((2, 3)), jnp.ones((2, 3)), jnp.ones(2, bool), 0.5,
                          jnp.zeros(3), 1.0)  # fmt: skip
    assert w.shape == (16, 6) and m.shape == (16,)


# ---- Many contact sets of 12 contacts against qhull (float64) --------------------------------


def _pyramid_numpy(p, n, mu, com, rho, n_edges=8):
    """float64 edge wrenches with the Duff et al. tangent basis (as in _wrenches_numpy)."""
    return _wrenches_numpy(p, n, np.ones(len(p), bool), mu, com, rho, n_edges)[0]


def _twelve_contact_sets(rng, n):
    """Sets of 12 contacts (96 wrenches): sphere-like objects with noisy normals, cylinder
    sides, and near-degenerate clusters (two tight groups of 6 contacts) in turn."""
    sets = []
    for i in range(n):
        kind = i % 3
        if kind == 0:
            p = rng.standard_normal((12, 3))
            p /= np.linalg.norm(p, axis=1, keepdims=True)
            p *= rng.uniform(0.5, 1.5, 3)
            nrm = -p / np.linalg.norm(p, axis=1, keepdims=True) + 0.3 * rng.standard_normal((12, 3))
        elif kind == 1:
            ang, z = rng.uniform(0, 2 * np.pi, 12), rng.uniform(-1.5, 1.5, 12)
            p = np.stack([np.cos(ang), np.sin(ang), z], 1)
            nrm = -np.stack([np.cos(ang), np.sin(ang), 0 * z], 1)
        else:
            c = rng.standard_normal(3)
            p = np.concatenate([c + 0.05 * rng.standard_normal((6, 3)),
                                -c + 0.05 * rng.standard_normal((6, 3))])  # fmt: skip
            nrm = -p / np.linalg.norm(p, axis=1, keepdims=True)
        mu = rng.uniform(0.2, 1.0, 12)
        sets.append(_pyramid_numpy(p, nrm, mu, np.zeros(3), np.linalg.norm(p, axis=1).max()))
    return np.stack(sets)


def _twelve_contact_errors(seed, n):
    w = _twelve_contact_sets(np.random.default_rng(seed), n)
    ref = np.array([qhull_epsilon(wi) for wi in w])
    eps = np.asarray(epsilons(jnp.asarray(w, jnp.float32), jnp.ones(w.shape[:2], bool)), np.float64)
    scale = np.linalg.norm(w, axis=2).max(1)
    inside = np.isfinite(ref) & (ref > 1e-3 * scale)
    rel = (eps - ref) / np.abs(ref)
    print(f"\n{inside.sum()}/{n} inside: rel err max {rel[inside].max():.2e} "
          f"min {rel[inside].min():.2e}")  # fmt: skip
    return rel[inside], eps, ref, inside


def test_epsilon_twelve_contact_sets_against_qhull():
    rel, eps, ref, inside = _twelve_contact_errors(seed=7, n=96)
    assert inside.sum() >= 60
    # never below the true value by more than float32 rounding (every candidate is an upper
    # bound); above it within the documented 1e-4 (docs/architecture.md)
    assert rel.min() >= -1e-5 and rel.max() <= 1e-4


@pytest.mark.slow
def test_epsilon_twelve_contact_sets_against_qhull_many():
    """The measured bound of docs/architecture.md: 6,000 sets (4 seeds x 1,500)."""
    worst = []
    for seed in range(1, 5):
        rel, *_ = _twelve_contact_errors(seed, 1500)
        worst.append(rel.max())
        assert rel.min() >= -1e-5
    assert max(worst) <= 1e-4, worst


# ---- Bounded compilations in a long-lived process ------------------------------------------


def _run_sweep(n_calls, k_range, n_range, max_live, timeout):
    """``n_calls`` eager epsilon calls with random (batch, K) shapes in a fresh process (a crash
    fails the test cleanly); returns (distinct shapes, compiles, live programs, max maps)."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(f"""
        import numpy as np, jax.numpy as jnp
        from atr_jax.grasp import evaluate
        evaluate._MAX_LIVE_PROGRAMS = {max_live}
        rng = np.random.default_rng(0)
        shapes, maps, live = set(), 0, 0
        cross = np.concatenate([np.eye(6), -np.eye(6)])
        combos = [(n, k) for n in range({n_range[0]}, {n_range[1]} + 1)
                  for k in range({k_range[0]}, {k_range[1]} + 1)]
        pick = rng.choice(len(combos), size=min({n_calls}, len(combos)), replace=False)
        pick = np.resize(pick, {n_calls})  # distinct shapes first, then repeats
        for n, k in (combos[j] for j in pick):
            shapes.add((n, k))
            w = np.zeros((n, k, 6), np.float32)
            w[:, :12] = cross
            m = np.zeros((n, k), bool)
            m[:, :12] = True
            eps = np.asarray(evaluate.epsilons(jnp.asarray(w), jnp.asarray(m)))
            assert eps.shape == (n,) and np.allclose(eps, 1 / 6 ** 0.5, rtol=1e-5), eps
            maps = max(maps, sum(1 for _ in open("/proc/self/maps")))
            live = max(live, evaluate.epsilon_compilations()["live"])
        print("RESULT", len(shapes), evaluate.epsilon_compilations()["compiled"], live, maps)
    """)
    env = {**__import__("os").environ, "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=timeout, env=env)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    line = [x for x in out.stdout.splitlines() if x.startswith("RESULT")][0]
    return tuple(int(v) for v in line.split()[1:])


@pytest.mark.slow
def test_epsilon_200_varied_shapes_compile_a_bounded_number_of_programs():
    """200 calls, 128 distinct (batch, K) shapes: K 33..64 pads to 2 buckets (48, 64), the
    batch 5..8 to 8, so 2 compilations (unpadded: one per shape, ~540 memory maps each)."""
    shapes, compiled, live, maps = _run_sweep(200, (33, 64), (5, 8), max_live=8, timeout=600)
    print(f"\n{shapes} shapes, {compiled} compilations, {live} live, max {maps} memory maps")
    assert shapes == 128
    assert compiled == 2 and live == 2
    assert maps < 20_000


@pytest.mark.slow
def test_epsilon_wide_shape_sweep_stays_within_memory_maps():
    """200 calls over K 12..300 and batch 1..100 (before: a segfault after ~80 shapes)."""
    shapes, compiled, live, maps = _run_sweep(200, (12, 300), (1, 100), max_live=8, timeout=3000)
    print(f"\n{shapes} shapes, {compiled} compilations, <= {live} live, max {maps} memory maps")
    assert shapes == 200
    assert compiled > 8  # enough buckets that the oldest programs were dropped
    assert live <= 8
    assert maps < 30_000
