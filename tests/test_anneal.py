"""Tests of atr_jax.planning.anneal (one chain) and atr_jax.planning.planner (many): GraspIt's simulated annealing
(GRASPIT.md Sec. 2) with toy energies."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from atr_jax.model.hand import paper_hand
from atr_jax.planning import anneal as A
from atr_jax.planning import planner as P

SPACE = A.search_space(paper_hand())
CENTRE = 0.5 * (SPACE.lower + SPACE.upper)
SCALE = jnp.maximum(SPACE.upper - SPACE.lower, 1e-6)
N = A.N_POSE + 24  # the paper hand's state size


def quadratic(x):
    """Toy energy, minimum 0 at the centre of the box; ~600 at GraspIt's default state."""
    r = jnp.where(SPACE.free, (x - CENTRE) / SCALE, 0.0)
    return 100.0 * jnp.sum(r * r), jnp.bool_(True)


def _toy(mode, x):
    """Toy energies selected by a traced ``mode`` (one compilation serves them all).

    mode 0 ("forbidden"): attractive quadratic whose minimum sits inside forbidden regions:
    Tx > 0.02 gives a NaN energy (legal flag True); Ty > 0.02 a very low energy but illegal;
    Tz < 0.30 gives +inf. A trajectory must never enter any of them.
    mode 1: never legal. mode 2: constant 1e30, always legal.
    """
    target = SPACE.default.at[0].set(0.2).at[1].set(0.2).at[2].set(0.1)
    r = jnp.where(SPACE.free, (x - target) / SCALE, 0.0)
    e = 100.0 * jnp.sum(r * r)
    e = jnp.where(x[0] > 0.02, jnp.nan, e)
    e = jnp.where(x[1] > 0.02, -1e3, e)
    e = jnp.where(x[2] < 0.30, jnp.inf, e)
    legal = x[1] <= 0.02
    e = jnp.where(mode == 2, jnp.float32(1e30), e)
    legal = jnp.where(mode == 1, False, jnp.where(mode == 2, True, legal))
    return e, legal


def forbidden(x):
    return _toy(0, x)


# a Partial's array leaves are traced by plan: these three share one compilation.
FORBIDDEN, NEVER_LEGAL, HUGE = (jax.tree_util.Partial(_toy, jnp.int32(m)) for m in range(3))


def rastrigin(x):
    r = jnp.where(SPACE.free, 4.0 * (x - CENTRE) / SCALE, 0.0)  # 4 bumps across each range
    return jnp.sum(r * r - jnp.cos(2 * math.pi * r) + 1.0), jnp.bool_(True)


_PLAN_FIELDS = ("threshold", "chunk_size", "memory_budget")


def _settings(n_chains=8, n_steps=200, **kw):
    plan_kw = {k: kw.pop(k) for k in _PLAN_FIELDS if k in kw}
    chain = A.ChainSettings(n_steps=n_steps, **kw)
    return P.PlanSettings(n_chains=n_chains, chain=chain, **plan_kw)


def _run(key, fn, n_chains=8, n_steps=200, mesh=None, **kw):
    return P.plan(key, fn, SPACE, _settings(n_chains, n_steps, **kw), mesh)


# one GraspIt iteration per A.step: all 11 tries in one turn
ITERATION = A.ChainSettings(n_steps=0, tries_per_turn=11)


def _assert_same(a: P.PlanResult, b: P.PlanResult, exact=True):
    for name, x, y in zip(P.PlanResult._fields, a, b, strict=True):
        if exact:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
        else:
            np.testing.assert_allclose(
                np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6, err_msg=name
            )


@jax.jit
def _trajectory(keys, space, params):
    """States visited by each chain (test-side scan over A.step): (C, n_steps, n)."""

    def chain(key):
        key_init, key_steps = jax.random.split(key)
        state = A.init(key_init, space, params, "default")

        def body(state, t):
            key_t = jax.random.fold_in(key_steps, t)
            state = A.step(key_t, state, forbidden, space, params, 15.0, ITERATION)
            return state, (state.x, state.energy, state.k)

        return jax.lax.scan(body, state, jnp.arange(400))[1]

    return jax.vmap(chain)(keys)


# ----------------------------------------------------------------------------- schedule, space


def test_schedule_matches_graspit_md():
    p = A.AnnealParams()
    k = jnp.asarray([30000, 70000, 100000])
    log_ty, log_th = A.log_temperatures(p, k)
    np.testing.assert_allclose(np.exp(log_ty), [9.4e-6, 5.5e-7, 1.5e-7], rtol=0.02)
    ref = 1e6 * np.exp(-7.0 * np.asarray([30000, 70000, 100000], np.float64) ** (1 / 8))
    np.testing.assert_allclose(np.exp(log_th), ref, rtol=1e-4)


def test_graspit_steps():
    assert A.graspit_steps() == 95_000
    assert A.graspit_steps(70_000) == 40_000
    assert A.graspit_steps(125_000, reading="iterations") == 125_000
    with pytest.raises(ValueError, match="reading"):
        A.graspit_steps(reading="bogus")


def test_search_space_values():
    d = paper_hand()
    s = SPACE
    assert s.lower.shape == (N,) and s.circular.dtype == jnp.bool_
    np.testing.assert_allclose(s.default[:6], [0, 0, 0.35, 0, 0, math.pi / 2], rtol=1e-6)
    np.testing.assert_allclose(s.max_jump[:6], [0.15] * 3 + [math.pi / 5] + [math.pi / 2] * 2)
    np.testing.assert_array_equal(np.asarray(s.circular), [0, 0, 0, 0, 1, 0] + [0] * 24)
    np.testing.assert_array_equal(s.default[6:], d.lower)
    np.testing.assert_allclose(s.max_jump[6:], 0.5 * (d.upper - d.lower))
    np.testing.assert_array_equal(~s.free[6:], d.locked)  # middle/abduction is locked
    big = A.search_space(d, translation_scale=2.0)
    np.testing.assert_allclose(big.upper[2], 0.7)
    with pytest.raises(ValueError, match="default"):
        s.replace(default=s.default.at[0].set(1.0)).validate()


def test_wrist_pose_is_rodrigues():
    rng = np.random.default_rng(0)
    for th, ph, al in rng.uniform([0, -math.pi, 0], [math.pi, math.pi, math.pi], (5, 3)):
        x = jnp.zeros(N).at[:6].set(jnp.asarray([0.1, -0.2, 0.3, th, ph, al], jnp.float32))
        pos, rot = A.wrist_pose(x)
        axis = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        ref = Rotation.from_rotvec(al * axis).as_matrix()
        np.testing.assert_allclose(rot, ref, atol=2e-6)
        np.testing.assert_allclose(pos, [0.1, -0.2, 0.3], rtol=1e-6)
    assert A.joints(x).shape == (24,)


# ----------------------------------------------------------------------------- neighbour law


def _ingber_cdf(y, t):
    """Analytic CDF of Ingber's y: 1/2 + sign(y)/2 log(1 + |y|/T) / log(1 + 1/T) (float64)."""
    y = np.clip(np.asarray(y, np.float64), -1.0, 1.0)  # |y| <= 1
    return 0.5 + 0.5 * np.sign(y) * np.log1p(np.abs(y) / t) / np.log1p(1.0 / t)


def _one_var_space(lo, hi, circular=False):
    f = lambda v: jnp.asarray([v], jnp.float32)  # noqa: E731
    return A.SearchSpace(
        f(lo), f(hi), f(1.0), jnp.asarray([circular]), f(0.5 * (lo + hi)), f(0.0), f(lo), f(hi)
    )


def _draws(space, x, t, n=20000, seed=0):
    keys = jax.random.split(jax.random.key(seed), n)
    draw = jax.vmap(A.neighbour, in_axes=(0, None, None, None))
    return np.asarray(draw(keys, jnp.asarray([x], jnp.float32), space, jnp.log(t)))[:, 0]


@pytest.mark.parametrize("t", [1e-2, 9.4e-6, 1.5e-7])
def test_ingber_draw_matches_cdf(t):
    # limits far away: no redraws, so v' - v = y * maxJump with maxJump = 1.
    y = _draws(_one_var_space(-10.0, 10.0), 0.0, t)
    assert np.abs(y).max() <= 1.0 + 1e-6
    assert stats.kstest(y, lambda v: _ingber_cdf(v, t)).pvalue > 1e-3


def test_redraw_equals_graspit_redraw_loop():
    """Inverse-CDF truncation == GraspIt's redraw-until-in-limits loop (float64 reference)."""
    t, x, lo, hi = 1e-2, 0.03, 0.0, 2.0  # maxJump = 1 = range / 2, as for joints
    ours = _draws(_one_var_space(lo, hi), x, t, seed=1)
    assert ours.min() >= lo and ours.max() <= hi
    rng = np.random.default_rng(1)
    ref = np.empty(ours.size)
    for i in range(ref.size):
        while True:  # SimAnn::variableNeighbor, never reaching its 100-loop cap here
            u = rng.uniform()
            s = abs(2 * u - 1)
            v = x + math.copysign(t * ((1 + 1 / t) ** s - 1), u - 0.5)
            if lo <= v <= hi:
                break
        ref[i] = v
    assert stats.ks_2samp(ours, ref).pvalue > 1e-3
    # and the analytic truncated law
    fa, fb = _ingber_cdf(lo - x, t), _ingber_cdf(hi - x, t)
    cdf = lambda v: (_ingber_cdf(v - x, t) - fa) / (fb - fa)  # noqa: E731
    assert stats.kstest(ours, cdf).pvalue > 1e-3


def test_circular_variable_wraps():
    t, x = 1e-1, math.pi - 0.05
    v = _draws(_one_var_space(-math.pi, math.pi, circular=True), x, t, seed=2)
    assert v.min() >= -math.pi and v.max() <= math.pi
    assert (v < 0).mean() > 0.05  # many draws crossed +pi and wrapped to the far side
    y = np.mod(v - x + math.pi, 2 * math.pi) - math.pi  # unwrapped displacement: untruncated law
    assert stats.kstest(y, lambda w: _ingber_cdf(w, t)).pvalue > 1e-3


# ----------------------------------------------------------------------------- trajectories


def test_states_stay_legal_in_limits_and_locked():
    keys = jax.random.split(jax.random.key(3), 4)
    xs, es, ks = _trajectory(keys, SPACE, A.AnnealParams())
    xs, es = np.asarray(xs), np.asarray(es)
    lo, hi = np.asarray(SPACE.lower), np.asarray(SPACE.upper)
    assert (xs >= lo).all() and (xs <= hi).all()  # never out of limits
    locked = ~np.asarray(SPACE.free)
    assert locked.sum() == 1
    assert (xs[..., locked] == lo[locked]).all()  # locked DOF never moves
    visited = np.isfinite(es)  # states after the first accepted neighbour
    assert visited.mean() > 0.5
    x = xs[visited]
    # NaN region, illegal region, +inf region: never entered
    assert np.isfinite(es[visited]).all()
    assert (x[:, 0] <= 0.02).all() and (x[:, 1] <= 0.02).all() and (x[:, 2] >= 0.30).all()
    assert (np.diff(np.asarray(ks), axis=1) >= 0).all()


def test_nan_and_illegal_never_best_or_final():
    res = _run(jax.random.key(4), FORBIDDEN)
    for x in (res.best_x, res.final_x):
        x = np.asarray(x)
        assert (x[:, 0] <= 0.02).all() and (x[:, 1] <= 0.02).all() and (x[:, 2] >= 0.30).all()
    assert np.isfinite(np.asarray(res.best_energy)).all()
    assert (np.asarray(res.best_energy) > 0).all()


def test_no_legal_neighbour_k_does_not_advance():
    res = _run(jax.random.key(5), NEVER_LEGAL)
    np.testing.assert_array_equal(res.k_final, 30000)
    np.testing.assert_array_equal(res.legal_rate, 0.0)
    assert np.isinf(np.asarray(res.best_energy)).all()
    np.testing.assert_array_equal(res.final_x, jnp.broadcast_to(SPACE.default[None], (8, N)))


def test_first_legal_neighbour_always_accepted():
    res = _run(jax.random.key(6), HUGE)
    np.testing.assert_array_equal(
        res.final_energy, np.float32(1e30)
    )  # accepted from the initial +inf
    np.testing.assert_array_equal(res.k_final, 30200)


def test_n_draws_counts_tries_up_to_the_first_legal():
    assert (np.asarray(_run(jax.random.key(5), NEVER_LEGAL).n_draws) == 11 * 200).all()
    assert (np.asarray(_run(jax.random.key(6), HUGE).n_draws) == 200).all()
    # reference: redraw every iteration's 11 neighbours from the visited states and keys
    key = jax.random.key(13)
    keys = jax.random.split(key, 4)
    res = _run(key, FORBIDDEN, n_chains=4, n_steps=400)
    xs, _, ks = _trajectory(keys, SPACE, A.AnnealParams())
    p = A.AnnealParams()
    x_prev = jnp.concatenate([jnp.broadcast_to(SPACE.default, (4, 1, N)), xs[:, :-1]], axis=1)
    k_prev = jnp.concatenate([jnp.full((4, 1), p.k0, ks.dtype), ks[:, :-1]], axis=1)

    @jax.jit
    def legal(key, x, k, t):
        key_nbr = jax.random.split(jax.random.fold_in(jax.random.split(key)[1], t))[0]
        log_ty = A.log_temperatures(p, k)[0]
        xt = jax.vmap(lambda j: A.neighbour(jax.random.fold_in(key_nbr, j), x, SPACE, log_ty))(
            jnp.arange(11)
        )
        e, ok = jax.vmap(forbidden)(xt)
        return ok & jnp.isfinite(e)

    t = jnp.arange(400)
    ok = np.asarray(
        jax.vmap(jax.vmap(legal, in_axes=(None, 0, 0, 0)))(keys, x_prev, k_prev, jnp.stack([t] * 4))
    )
    draws = np.where(ok.any(-1), ok.argmax(-1) + 1, 11).sum(-1)
    assert (draws > 400).all()  # some illegal draws: the count is not trivially n_steps
    np.testing.assert_array_equal(np.asarray(res.n_draws), draws)
    failed = 400 - np.rint(np.asarray(res.legal_rate) * 400).astype(int)
    assert (np.asarray(res.n_draws) >= 400 + 10 * failed).all()


def _band(x):
    """Legal only in a thin slab |Tx| < 0.01 mm: ~12 % of iterations fail (all 11 tries
    illegal)."""
    return quadratic(x)[0], jnp.abs(x[0]) < 1e-5


BAND = jax.tree_util.Partial(_band)


def test_budget_counts_legal_iterations_as_graspit():
    """GraspIt's counter advances only on iterations that found a legal neighbour, and the
    budget is that counter: every chain runs exactly n_steps legal iterations, however many
    fail on the way (GRASPIT.md Sec. 2)."""
    res = _run(jax.random.key(21), BAND, n_chains=8, n_steps=150, tries_per_turn=1)
    n_legal, n_it = np.asarray(res.n_legal), np.asarray(res.n_iterations)
    np.testing.assert_array_equal(n_legal, 150)
    np.testing.assert_array_equal(res.k_final, 30000 + 150)
    failed = n_it - n_legal
    assert (failed > 0).all()  # the slab makes iterations fail: the budget is not the loop count
    np.testing.assert_allclose(res.legal_rate, 150 / n_it, rtol=1e-6)
    # every failed iteration drew all 11 tries, every legal one 1..11
    draws = np.asarray(res.n_draws)
    assert (draws >= 11 * failed + 150).all() and (draws <= 11 * n_it).all()
    # the same draws and decisions whatever the loop turn width or chunking
    for kw in ({"tries_per_turn": 11}, {"tries_per_turn": 4}, {"chunk_size": 3}):
        other = _run(jax.random.key(21), BAND, n_chains=8, n_steps=150, **kw)
        for name in ("n_legal", "n_iterations", "n_draws", "k_final", "reached_threshold"):
            np.testing.assert_array_equal(getattr(other, name), getattr(res, name), err_msg=name)
        # float32 rounding of batched vs single neighbour draws drifts the states by ulps
        np.testing.assert_allclose(other.best_x, res.best_x, rtol=1e-3, atol=1e-5)
        np.testing.assert_allclose(other.best_energy, res.best_energy, rtol=1e-3)


def test_draw_cap_ends_a_stuck_chain():
    res = _run(jax.random.key(5), NEVER_LEGAL, n_steps=200, max_draws=55)
    np.testing.assert_array_equal(res.n_draws, 55)  # 5 failed iterations of 11 draws
    np.testing.assert_array_equal(res.n_iterations, 5)
    np.testing.assert_array_equal(res.n_legal, 0)
    np.testing.assert_array_equal(res.k_final, 30000)
    assert not np.asarray(res.reached_threshold).any()
    np.testing.assert_array_equal(res.steps_to_threshold, 200)  # the budget where never reached
    # the default cap: what n_steps iterations that all fail would draw
    assert A.default_max_draws(200, 11) == 2200
    res = _run(jax.random.key(5), NEVER_LEGAL, n_steps=200)
    np.testing.assert_array_equal(res.n_draws, 2200)
    # a cap that falls inside an iteration: the iteration completes (cap checked in between)
    res = _run(jax.random.key(21), BAND, n_steps=150, max_draws=100, tries_per_turn=1)
    draws = np.asarray(res.n_draws)
    assert (draws >= 100).all() and (draws <= 110).all()
    assert (np.asarray(res.n_legal) < 150).all()
    with pytest.raises(ValueError, match="max_draws"):
        _run(jax.random.key(5), NEVER_LEGAL, max_draws=-1)


# ----------------------------------------------------------------------------- determinism


def test_vmap_equals_loop_of_single_chains():
    key = jax.random.key(7)
    res = _run(key, FORBIDDEN)
    chain = A.ChainSettings(n_steps=200)
    one = jax.jit(lambda k: A.run(k, forbidden, SPACE, A.AnnealParams(), 15.0, chain)[0])
    for i, k in enumerate(jax.random.split(key, 8)[:3]):
        s = one(k)
        np.testing.assert_allclose(s.best_energy, res.best_energy[i], rtol=1e-5)
        np.testing.assert_allclose(s.best_x, res.best_x[i], rtol=1e-5, atol=1e-6)
        assert int(s.k) == int(res.k_final[i])
        assert int(s.n_accept) == round(float(res.accept_rate[i]) * (int(s.k) - 30000))


def _naive_chain(key, fn, n_steps, n_tries=11):
    """GraspIt's SimAnn loop written out eagerly, one iteration and one try at a time: the
    independent reference of the planner's loop (turns, tries per turn, vmap, chunks)."""
    p = A.AnnealParams()
    nbr, ev = jax.jit(A.neighbour), jax.jit(fn)
    key_init, key_steps = jax.random.split(key)
    x = A.initial_state(key_init, SPACE, "default")
    e_cur = best_e = jnp.float32(jnp.inf)
    best_x = x
    k, n_legal, n_accept, t, draws = A.K0, 0, 0, 0, 0
    while n_legal < n_steps and draws < n_tries * n_steps:
        key_nbr, key_acc = jax.random.split(jax.random.fold_in(key_steps, t))
        log_ty, log_th = A.log_temperatures(p, jnp.int32(k))
        t += 1
        for j in range(n_tries):
            x_new = nbr(jax.random.fold_in(key_nbr, j), x, SPACE, log_ty)
            e_new, ok = ev(x_new)
            draws += 1
            if bool(ok) and np.isfinite(float(e_new)):
                break
        else:
            continue  # a failed iteration: k does not advance
        n_legal += 1
        k += 1
        log_u = jnp.log(jax.random.uniform(key_acc, (), dtype=jnp.float32))
        log_p = p.err_adj * (e_cur - e_new) * jnp.exp(-log_th)
        if bool(e_new < e_cur) or bool(log_u < log_p):
            n_accept += 1
            x, e_cur = x_new, jnp.float32(e_new)
            if bool(e_new < best_e):
                best_x, best_e = x_new, jnp.float32(e_new)
    return dict(
        k_final=k, n_draws=draws, n_iterations=t, n_legal=n_legal, n_accept=n_accept,
        best_energy=float(best_e), best_x=np.asarray(best_x), final_energy=float(e_cur),
    )  # fmt: skip


@pytest.mark.parametrize("tries_per_turn", [1, 4, 11])
def test_plan_equals_naive_loop(tries_per_turn):
    key = jax.random.key(16)
    res = _run(key, FORBIDDEN, n_chains=3, n_steps=40, tries_per_turn=tries_per_turn)
    assert (np.asarray(res.n_draws) > np.asarray(res.n_iterations)).all()  # illegal tries
    for i, k in enumerate(jax.random.split(key, 3)):
        ref = _naive_chain(k, forbidden, 40)
        for name in ("k_final", "n_draws", "n_iterations", "n_legal"):
            assert int(getattr(res, name)[i]) == ref[name], (i, name)
        assert round(float(res.accept_rate[i]) * ref["n_legal"]) == ref["n_accept"]
        for name in ("best_energy", "final_energy"):
            np.testing.assert_allclose(float(getattr(res, name)[i]), ref[name], rtol=1e-5)
        np.testing.assert_allclose(res.best_x[i], ref["best_x"], rtol=1e-5, atol=1e-6)


def test_same_key_same_result_and_chunking():
    key = jax.random.key(8)
    a = _run(key, FORBIDDEN)
    b = _run(key, FORBIDDEN)
    _assert_same(a, b)
    c = _run(key, FORBIDDEN, chunk_size=3)  # 3 + 3 + 2 (padded)
    _assert_same(a, c, exact=False)


def test_result_independent_of_batch_size():
    key = jax.random.key(9)
    a = _run(key, FORBIDDEN)
    b = _run(key, FORBIDDEN, n_chains=16)
    _assert_same(a, jax.tree_util.tree_map(lambda v: v[:8], b), exact=False)


def test_sharded_equals_unsharded():
    devices = jax.devices()
    assert len(devices) == 4
    mesh = jax.sharding.Mesh(np.asarray(devices), ("chains",))
    key = jax.random.key(10)
    a = _run(key, FORBIDDEN)
    b = _run(key, FORBIDDEN, mesh=mesh)
    assert len(b.best_energy.sharding.device_set) == 4
    _assert_same(a, b, exact=False)


def test_tries_per_turn_gives_identical_results():
    key = jax.random.key(14)
    a = _run(key, FORBIDDEN, n_steps=300)
    assert (np.asarray(a.n_draws) > 300).all()  # illegal draws: several tries per iteration
    for m in (3, 11):  # 3 does not divide n_tries: the last turn of an iteration overshoots
        _assert_same(a, _run(key, FORBIDDEN, n_steps=300, tries_per_turn=m))
    for bad in ({"tries_per_turn": 0}, {"tries_per_turn": 12}, {"tries_per_turn": 1.0}):
        with pytest.raises(ValueError, match="ChainSettings.tries_per_turn"):
            _run(key, FORBIDDEN, **bad)


def test_params_sweep_by_vmap():
    params = jax.tree_util.tree_map(lambda v: jnp.stack([v, v]), A.AnnealParams())
    params = params.replace(err_adj=jnp.asarray([1e-6, 1e-3], jnp.float32))
    keys = jax.random.split(jax.random.key(12), 2)
    sweep = jax.jit(
        jax.vmap(
            lambda k, p: A.run(k, quadratic, SPACE, p, 15.0, A.ChainSettings(n_steps=100))[0],
            in_axes=(0, 0),
        )
    )
    s = sweep(keys, params)
    assert s.best_energy.shape == (2,)
    assert float(s.n_accept[1]) < float(s.n_accept[0])  # colder acceptance: fewer uphill moves


def test_random_init_within_limits():
    keys = jax.random.split(jax.random.key(13), 64)
    x = jax.vmap(A.initial_state, in_axes=(0, None, None))(keys, SPACE, "random")
    assert (x >= SPACE.lower[None]).all() and (x <= SPACE.upper[None]).all()
    assert float(jnp.std(x[:, 0])) > 0.05


# ----------------------------------------------------------------------------- optimisation


def test_annealing_optimises_quadratic_and_trace_consistent():
    thr = 60.0
    res = _run(
        jax.random.key(14), quadratic, n_chains=8, n_steps=2000, threshold=thr, record_every=100
    )
    trace = np.asarray(res.trace)
    assert trace.shape == (8, 20)
    assert (np.diff(trace, axis=1) <= 0).all()  # best energy never increases
    np.testing.assert_array_equal(trace[:, -1], res.best_energy)
    e0 = float(quadratic(SPACE.default)[0])  # 625 at GraspIt's default state
    assert (trace[:, 0] <= e0).all()
    assert float(np.median(res.best_energy)) < 0.1 * e0
    sst = np.asarray(res.steps_to_threshold)
    reached = np.asarray(res.reached_threshold)
    assert reached.any()
    np.testing.assert_array_equal(reached, np.asarray(res.best_energy) < thr)
    steps = 100 * np.arange(1, 21)  # the trace's legal-iteration marks
    below = trace < thr
    for i in range(8):
        if not reached[i]:
            assert sst[i] == 2000  # the budget where the threshold was never reached
            assert not below[i].any() and res.best_energy[i] >= thr
        else:
            assert 1 <= sst[i] <= 2000
            np.testing.assert_array_equal(below[i], steps >= sst[i])


@pytest.mark.slow
@pytest.mark.parametrize("fn, frac", [(quadratic, 0.05), (rastrigin, 0.5)])
def test_annealing_graspit_schedule_long(fn, frac):
    """20,000 iterations (k 30,000 -> 50,000) from random states."""
    res = _run(jax.random.key(15), fn, n_chains=8, n_steps=20_000, init="random", record_every=1000)
    trace = np.asarray(res.trace)
    e0 = float(fn(SPACE.default)[0])
    print(fn.__name__, e0, trace[:, 0], trace[:, -1])
    assert float(np.median(trace[:, -1])) < frac * e0
    assert (trace[:, -1] < 0.8 * trace[:, 0]).all()  # still improving after the first 1,000


# ----------------------------------------------------------------------------- Metropolis
@jax.jit
def _accepted(keys, e_cur, e_new, k):
    """Accept (bool per key) of one A.step from energy ``e_cur`` at counter ``k`` when every
    neighbour is legal with energy ``e_new``."""

    def one(key):
        state = A.init(jax.random.key(0), SPACE, A.AnnealParams())._replace(
            energy=jnp.float32(e_cur), k=jnp.int32(k)
        )
        fn = lambda x: (e_new, jnp.bool_(True))  # noqa: E731
        new = A.step(key, state, fn, SPACE, A.AnnealParams(), 0.0, ITERATION)
        return new.n_accept == 1

    return jax.vmap(one)(keys)


def test_metropolis_acceptance_probability():
    """Downhill always accepted; uphill with probability exp(-ERR_ADJ dE / Th(k)), GraspIt's
    constants as literals (ERR_ADJ 1e-6, T0 1e6, HC 7, HDIMS 8), checked with a 5-sigma
    binomial bound over 4,000 draws per case."""
    n = 4000
    keys = jax.random.split(jax.random.key(42), n)
    for k in (30_000, 60_000):
        th = 1e6 * math.exp(-7.0 * k ** (1.0 / 8.0))  # GRASPIT.md: T(k) = T0 e^(-HC k^(1/HDIMS))
        for e_cur, e_new in ((50.0, 10.0), (50.0, 49.999)):  # downhill: always
            assert np.asarray(_accepted(keys, e_cur, e_new, k)).all(), (k, e_cur, e_new)
        for d_e in (0.3, 1.0, 3.0, 10.0):
            d_e_scaled = d_e * th / 1e-6 / 10.0  # ERR_ADJ dE / Th = d_e / 10: p from 0.97 to 0.37
            p = math.exp(-1e-6 * d_e_scaled / th)
            got = int(np.asarray(_accepted(keys, 20.0, 20.0 + d_e_scaled, k)).sum())
            sigma = math.sqrt(n * p * (1 - p))
            assert abs(got - n * p) <= 5 * sigma, (k, d_e_scaled, got, n * p)
    # very far uphill: never
    assert not np.asarray(_accepted(keys, 0.0, 1e9, 30_000)).any()
