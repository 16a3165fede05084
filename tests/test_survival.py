"""survival.py: planning time as censored data, against scipy's Kaplan-Meier estimate."""

import numpy as np
import pytest
from scipy import stats

from atr_jax.planning import survival


def _chains(rng, n_reach: int, n_censored: int, budget: int):
    steps = rng.integers(50, 400, n_reach).astype(float)
    times = np.concatenate([steps, np.full(n_censored, float(budget))])
    events = np.concatenate([np.ones(n_reach, bool), np.zeros(n_censored, bool)])
    return times, events


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kaplan_meier_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    n = 300
    times = rng.integers(1, 1000, n).astype(float)  # ties included
    events = rng.random(n) < 0.7  # censored anywhere, not only at the end
    ts, s = survival.kaplan_meier(times, events)
    ref = stats.ecdf(stats.CensoredData(uncensored=times[events], right=times[~events]))
    np.testing.assert_allclose(s, ref.sf.evaluate(ts), rtol=0, atol=1e-12)
    # median: the first event time where S <= 1/2 (scipy's quantile of the sf)
    want = ts[np.flatnonzero(ref.sf.evaluate(ts) <= 0.5)[0]]
    assert survival.median_steps(times, events) == want
    # restricted mean: the area under S up to the horizon, by a fine numeric integral
    horizon = 800.0
    grid = np.linspace(0.0, horizon, 800_001)[:-1]
    area = ref.sf.evaluate(grid).mean() * horizon
    assert survival.restricted_mean(times, events, horizon) == pytest.approx(area, rel=1e-4)


def test_uncensored_chains_give_the_plain_statistics():
    t = np.array([5.0, 1.0, 3.0, 9.0, 7.0])
    e = np.ones(5, bool)
    assert survival.median_steps(t, e) == 5.0
    assert survival.restricted_mean(t, e, horizon=100.0) == pytest.approx(t.mean())
    assert survival.restricted_mean(t, e, horizon=4.0) == pytest.approx(np.minimum(t, 4).mean())


def test_censored_tail_moves_the_censored_mean_only():
    """Chains that never reach the threshold are censored: lengthening the budget they ran
    (what they would have needed beyond it) leaves the median and the restricted mean up to
    a fixed horizon unchanged, but moves the censored mean with it."""
    rng = np.random.default_rng(3)
    t1, e = _chains(rng, n_reach=70, n_censored=30, budget=1000)
    t2 = np.where(e, t1, 100_000.0)  # the same chains with a 100x budget, still unreached
    for t in (t1, t2):
        assert survival.median_steps(t, e) == survival.median_steps(t1, e)
        assert survival.restricted_mean(t, e, 1000.0) == survival.restricted_mean(t1, e, 1000.0)
        assert survival.restricted_mean(t, e, 1000.0) <= 1000.0
    assert survival.censored_mean(t2, e) > 10 * survival.censored_mean(t1, e)
    # a faster design whose chains reach less often: the censored mean rises, the medians fall
    fast_t = np.where(e, t1 / 2, 1000.0)
    fast_e = e.copy()
    fast_e[:15] = False  # 15 more chains never reach
    fast_t[:15] = 1000.0
    assert survival.censored_mean(fast_t, fast_e) > survival.censored_mean(t1, e)
    assert survival.median_steps(fast_t, fast_e) < survival.median_steps(t1, e)


def test_under_half_reaching_has_no_median():
    t, e = _chains(np.random.default_rng(4), n_reach=40, n_censored=60, budget=500)
    assert survival.median_steps(t, e) is None
    s = survival.chain_statistics(np.where(e, t, -1), e, np.full(100, 500), np.full(100, 1200), 500)
    assert s["median_steps"] is None and s["reached_share"] == 0.4
    assert s["median_steps_reached"] == np.median(t[e])
    assert s["draws_per_legal_iteration"] == pytest.approx(1200 / 500)
    assert s["censored_mean_steps"] == pytest.approx(t.mean())
    assert survival.median_steps([], []) is None


def test_row_readers_fall_back_to_older_rows():
    old = {
        "median_steps_to_threshold": 29400.0,
        "budget": {"mean_draws": 740.0, "mean_legal_iterations": 94.0},
    }
    assert survival.median_steps_reached(old) == 29400.0
    assert survival.median_steps_all(old) is None
    assert survival.draws_per_legal_iteration(old) == pytest.approx(740 / 94)


def test_bad_input():
    with pytest.raises(ValueError, match="differ in length"):
        survival.kaplan_meier([1.0, 2.0], [True])
    with pytest.raises(ValueError, match="finite"):
        survival.kaplan_meier([np.inf], [True])
