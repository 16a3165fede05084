"""Tests for atr_jax.atr.demotion: float64 numpy reference, Table II branches, properties, vmap/jit."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax.atr.demotion import (
    RANGE_TOL,
    DemotionParams,
    demote,
    demoted_indices,
    level_of_std,
    levels,
    levels_from_range,
    quality_fraction,
    range_of_level,
    should_stop,
    utility_index,
)
from atr_jax.model.hand import HandDesign, paper_hand

D = np.deg2rad
ATOL = 2e-5  # radians; float32 means of ~80 values of magnitude <= 4 rad

demote_jit = jax.jit(demote, static_argnames=("n_demote", "variant"))


# ----------------------------------------------------------------------------- reference
def reference_demote(design, solutions, n_demote, mask, variant, params, tol=RANGE_TOL):
    """Naive float64 loop over DOFs, written from the paper's Sec. IV-C and Table II."""
    f64 = lambda a: np.asarray(a, np.float64)  # noqa: E731
    lower, upper, init = f64(design.lower), f64(design.upper), f64(design.init)
    bl, bu = f64(design.bound_lower), f64(design.bound_upper)
    x = f64(solutions)[np.asarray(mask, bool)]
    std_bounds, level_ranges = f64(params.std_bounds), f64(params.level_ranges)
    n = lower.shape[0]

    util = []
    for i in range(n):
        r = upper[i] - lower[i]
        if r <= tol:
            util.append(np.inf)
            continue
        s = x[:, i].std()
        d = r if variant == "range" else x[:, i].max() - x[:, i].min()
        util.append(s / d if d > 0 else 0.0)
    order = sorted(range(n), key=lambda i: (util[i], i))
    chosen = [i for i in order if np.isfinite(util[i])][:n_demote]

    lower, upper, init = lower.copy(), upper.copy(), init.copy()
    for i in chosen:
        s, mu, cur = x[:, i].std(), x[:, i].mean(), upper[i] - lower[i]
        level = 1 + sum(s >= b for b in std_bounds)
        new = level_ranges[level - 1]
        if not new < cur - tol:  # not smaller: next smaller Table II range
            new = max(r for r in level_ranges if r < cur - tol)
        new = min(new, bu[i] - bl[i])
        if new <= tol:
            lo = hi = q = min(max(mu, bl[i]), bu[i])
        else:
            lo, hi = mu - new / 2, mu + new / 2
            if lo < bl[i]:
                lo, hi = bl[i], bl[i] + new
            if hi > bu[i]:
                lo, hi = bu[i] - new, bu[i]
            q = min(max(mu, lo), hi)
        lower[i], upper[i], init[i] = lo, hi, q
    demoted = np.zeros(n, bool)
    demoted[chosen] = True
    return lower, upper, init, demoted


# ----------------------------------------------------------------------------- fixtures
def random_design(rng) -> HandDesign:
    """Random design inside Table I bounds: full, on-grid, free-width and locked DOFs."""
    hand = paper_hand()
    bl = np.asarray(hand.bound_lower, np.float64)
    bu = np.asarray(hand.bound_upper, np.float64)
    lo, hi = bl.copy(), bu.copy()
    for i in range(24):
        width = bu[i] - bl[i]
        if width <= 0:
            continue  # middle abduction stays locked
        kind = rng.choice(["full", "grid", "free", "lock"], p=[0.3, 0.3, 0.2, 0.2])
        if kind == "lock":
            lo[i] = hi[i] = rng.uniform(bl[i], bu[i])
        elif kind in ("grid", "free"):
            r = rng.choice(D([30.0, 60.0, 90.0])) if kind == "grid" else rng.uniform(0.1, 1) * width
            r = min(r, width)
            lo[i] = rng.uniform(bl[i], bu[i] - r)
            hi[i] = min(lo[i] + r, bu[i])
    init = rng.uniform(lo, hi)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return HandDesign(f32(lo), f32(hi), f32(init), hand.bound_lower, hand.bound_upper)


def random_solutions(rng, design, n=40):
    """(n, 24) solutions inside the limits with varied spread, and an (n,) mask."""
    lo = np.asarray(design.lower, np.float64)
    hi = np.asarray(design.upper, np.float64)
    a, b = rng.uniform(0.3, 3.0, (2, 24))
    x = lo[None, :] + (hi - lo)[None, :] * rng.beta(a[None, :], b[None, :], (n, 24))
    mask = rng.random(n) < 0.75
    mask[:3] = True
    return jnp.asarray(x, jnp.float32), jnp.asarray(mask)


def two_point(mu_deg, std_deg, n=20, base=None):
    """Solutions whose column values are mu +- std (population std exactly std)."""
    mu, s = D(np.asarray(mu_deg, np.float64)), D(np.asarray(std_deg, np.float64))
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)[:, None]
    return jnp.asarray(mu[None, :] + sign * s[None, :], jnp.float32)


def spread_solutions(design, n=20):
    """Every DOF at centre +- range (std = range, utility 1): never the lowest utility."""
    lo, hi = np.rad2deg(np.asarray(design.lower)), np.rad2deg(np.asarray(design.upper))
    return np.asarray(two_point((lo + hi) / 2, hi - lo, n))


def with_column(design, i, mu_deg, std_deg, n=20):
    x = spread_solutions(design, n).copy()
    x[:, i] = np.asarray(two_point(np.full(24, mu_deg), np.full(24, std_deg), n))[:, i]
    return jnp.asarray(x)


def set_limits(design, i, lo_deg, hi_deg, init_deg=None):
    lo = design.lower.at[i].set(D(lo_deg))
    hi = design.upper.at[i].set(D(hi_deg))
    q = design.init.at[i].set(D((lo_deg + hi_deg) / 2 if init_deg is None else init_deg))
    return design.replace(lower=lo, upper=hi, init=q)


def deg(x):
    return np.rad2deg(np.asarray(x, np.float64))


# ----------------------------------------------------------------------------- reference tests
@pytest.mark.parametrize("variant", ["range", "spread"])
def test_demote_matches_float64_reference(variant):
    params = DemotionParams()
    rng = np.random.default_rng(0 if variant == "range" else 1)
    for n_demote in (4, 24):
        for _ in range(6):
            design = random_design(rng)
            sols, mask = random_solutions(rng, design)
            new, demoted = demote_jit(design, sols, n_demote, mask, variant)
            lo, hi, q, ref_dem = reference_demote(design, sols, n_demote, mask, variant, params)
            np.testing.assert_array_equal(np.asarray(demoted), ref_dem)
            np.testing.assert_allclose(np.asarray(new.lower), lo, atol=ATOL)
            np.testing.assert_allclose(np.asarray(new.upper), hi, atol=ATOL)
            np.testing.assert_allclose(np.asarray(new.init), q, atol=ATOL)
            assert new.lower.dtype == jnp.float32 and new.lower.shape == (24,)


def test_utility_index_matches_reference_and_locked_is_inf():
    rng = np.random.default_rng(2)
    design = random_design(rng)
    sols, mask = random_solutions(rng, design)
    x = np.asarray(sols, np.float64)[np.asarray(mask)]
    r = np.asarray(design.upper, np.float64) - np.asarray(design.lower, np.float64)
    locked = r <= RANGE_TOL
    for variant, denom in [("range", r), ("spread", x.max(0) - x.min(0))]:
        u = np.asarray(utility_index(sols, design.lower, design.upper, variant, mask))
        assert u.shape == (24,)
        assert np.all(np.isinf(u[locked])) and np.all(u[locked] > 0)
        with np.errstate(invalid="ignore"):  # locked columns: 0 / 0 in the reference
            ref = x.std(0) / denom
        np.testing.assert_allclose(u[~locked], ref[~locked], rtol=1e-4)
    with pytest.raises(ValueError, match="variant"):
        utility_index(sols, design.lower, design.upper, "bogus")


def test_masked_rows_are_inert():
    rng = np.random.default_rng(3)
    design = random_design(rng)
    sols, _ = random_solutions(rng, design, n=30)
    garbage = jnp.full((10, 24), 1e3, jnp.float32)
    padded = jnp.concatenate([sols, garbage])
    mask = jnp.arange(40) < 30
    a, da = demote_jit(design, sols, 4, None, "spread")
    b, db = demote_jit(design, padded, 4, mask, "spread")
    np.testing.assert_array_equal(np.asarray(da), np.asarray(db))
    for f in ("lower", "upper", "init"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-6)


# ----------------------------------------------------------------------------- Table II
def test_level_of_std_and_range_of_level():
    std = D(np.array([0.0, 14.9, 15.0, 29.9, 30.0, 44.9, 45.0, 120.0]))
    lv = level_of_std(jnp.asarray(std, jnp.float32))
    np.testing.assert_array_equal(np.asarray(lv), [1, 1, 2, 2, 3, 3, 4, 4])
    assert lv.dtype == jnp.int32
    np.testing.assert_allclose(
        deg(range_of_level(jnp.array([1, 2, 3, 4]))), [0, 30, 60, 90], atol=1e-4
    )
    np.testing.assert_array_equal(np.asarray(level_of_std(jnp.zeros((2, 3)))), np.ones((2, 3)))


def test_levels_from_range():
    r = jnp.asarray(
        D([0.0, 1e-6, 10.0, 30.0, 45.0, 59.999, 60.0, 89.999, 90.0, 180.0]), jnp.float32
    )
    np.testing.assert_array_equal(np.asarray(levels_from_range(r)), [1, 1, 2, 2, 2, 3, 3, 4, 4, 4])


def test_paper_hand_levels_are_table_iii_original_row():
    expected = [4] * 24
    expected[6] = 1  # middle abduction locked
    np.testing.assert_array_equal(np.asarray(levels(paper_hand())), expected)


@pytest.mark.parametrize(
    "std_deg, new_range_deg",
    [(50.0, 90.0), (45.0, 90.0), (35.0, 60.0), (20.0, 30.0), (10.0, 0.0)],
)
def test_each_level_from_full_abduction_range(std_deg, new_range_deg):
    """Left abduction (range 180): std in each Table II level gives that level's range."""
    hand = paper_hand()
    sols = with_column(hand, 0, -90.0, std_deg)
    new, dem = demote_jit(hand, sols, 1, None, "range")
    assert demoted_indices(dem) == (0,)
    assert deg(new.upper[0] - new.lower[0]) == pytest.approx(new_range_deg, abs=1e-3)
    assert deg(new.init[0]) == pytest.approx(-90.0, abs=1e-3)
    if new_range_deg > 0:  # centred on the mean
        assert deg(new.lower[0]) == pytest.approx(-90.0 - new_range_deg / 2, abs=1e-3)
    else:
        assert deg(new.lower[0]) == deg(new.upper[0]) == pytest.approx(-90.0, abs=1e-3)


@pytest.mark.parametrize(
    "range_deg, std_deg, new_range_deg",
    [
        (90.0, 50.0, 60.0),
        (60.0, 40.0, 30.0),
        (60.0, 31.0, 30.0),
        (30.0, 20.0, 0.0),
        (45.0, 35.0, 30.0),
    ],
)
def test_not_smaller_moves_one_level_down(range_deg, std_deg, new_range_deg):
    """Base rotation with a narrowed range; the std's level range is not smaller -> next one."""
    hand = set_limits(paper_hand(), 1, -range_deg / 2, range_deg / 2)
    sols = with_column(hand, 1, 0.0, std_deg)  # samples may leave the limits: std > range/2
    new, dem = demote_jit(hand, sols, 1, None, "range")
    assert demoted_indices(dem) == (1,)
    assert deg(new.upper[1] - new.lower[1]) == pytest.approx(new_range_deg, abs=1e-3)


@pytest.mark.parametrize(
    "i, mu_deg, lo_deg, hi_deg", [(0, -170.0, -180.0, -90.0), (12, 170.0, 90.0, 180.0)]
)
def test_shift_inside_bounds(i, mu_deg, lo_deg, hi_deg):
    """Left abduction near its lower bound, right abduction near its upper bound."""
    hand = paper_hand()
    sols = with_column(hand, i, mu_deg, 50.0)
    new, dem = demote_jit(hand, sols, 1, None, "range")
    assert demoted_indices(dem) == (i,)
    assert deg(new.lower[i]) == pytest.approx(lo_deg, abs=1e-3)
    assert deg(new.upper[i]) == pytest.approx(hi_deg, abs=1e-3)
    assert deg(new.init[i]) == pytest.approx(mu_deg, abs=1e-3)  # mean kept, range shifted


@pytest.mark.parametrize("mu_deg, at_deg", [(-60.0, -60.0), (-190.0, -180.0)])
def test_lock_at_mean_clipped_into_bounds(mu_deg, at_deg):
    hand = paper_hand()
    sols = with_column(hand, 0, mu_deg, 5.0)
    new, dem = demote_jit(hand, sols, 1, None, "range")
    assert demoted_indices(dem) == (0,)
    for f in ("lower", "upper", "init"):
        assert deg(getattr(new, f)[0]) == pytest.approx(at_deg, abs=1e-3)
    assert levels(new)[0] == 1 and bool(new.locked[0])


# ----------------------------------------------------------------------------- properties
def test_properties_on_random_designs():
    rng = np.random.default_rng(4)
    for k in range(8):
        design = random_design(rng)
        sols, mask = random_solutions(rng, design)
        n_demote = (4, 1, 24)[k % 3]
        new, dem = demote_jit(design, sols, n_demote, mask, "range")
        dem = np.asarray(dem)
        r0 = np.asarray(design.motion_range)
        r1 = np.asarray(new.motion_range)
        locked0 = r0 <= RANGE_TOL
        assert np.all(r1 <= r0 + 1e-6), "ranges never grow"
        assert np.all(r1[dem] < r0[dem]), "a demoted DOF's range strictly shrinks"
        assert np.all(r1[locked0] <= RANGE_TOL) and not dem[locked0].any(), "locked stay locked"
        assert dem.sum() == min(n_demote, (~locked0).sum())
        for f in ("lower", "upper", "init"):  # untouched DOFs keep their values bit for bit
            np.testing.assert_array_equal(
                np.asarray(getattr(new, f))[~dem], np.asarray(getattr(design, f))[~dem]
            )
        lo, hi, q = (np.asarray(getattr(new, f)) for f in ("lower", "upper", "init"))
        assert np.all(lo <= q) and np.all(q <= hi), "init inside limits"
        assert np.all(np.asarray(new.bound_lower) <= lo) and np.all(
            hi <= np.asarray(new.bound_upper)
        )
        assert np.all(np.asarray(levels(new)) <= np.asarray(levels(design)))


def test_fewer_unlocked_than_n_demote_and_zero():
    hand = paper_hand()
    keep = np.zeros(24, bool)
    keep[[3, 20]] = True
    mid = (hand.lower + hand.upper) / 2
    design = hand.replace(
        lower=jnp.where(keep, hand.lower, mid), upper=jnp.where(keep, hand.upper, mid), init=mid
    )
    sols = jnp.asarray(spread_solutions(hand))
    _, dem = demote_jit(design, sols, 4, None, "range")
    assert demoted_indices(dem) == (3, 20)
    new, dem = demote_jit(design, sols, 0, None, "range")
    assert not np.asarray(dem).any()
    with pytest.raises(ValueError, match="n_demote"):
        demote(design, sols, n_demote=-1)


def test_no_valid_rows_demotes_nothing():
    hand = paper_hand()
    sols = jnp.asarray(spread_solutions(hand))
    new, dem = demote_jit(hand, sols, 4, jnp.zeros(20, bool), "range")
    assert not np.asarray(dem).any()
    np.testing.assert_array_equal(np.asarray(new.lower), np.asarray(hand.lower))


def test_ties_broken_by_lowest_index():
    hand = paper_hand()
    # Distal twists (5, 11, 17, 23) share range 90 and identical columns: equal utilities.
    x = np.array(spread_solutions(hand))
    col = np.asarray(two_point(np.zeros(24), np.full(24, 5.0)))[:, 0]
    for i in (23, 11, 5, 17):
        x[:, i] = col
    _, dem = demote_jit(hand, jnp.asarray(x), 2, None, "range")
    assert demoted_indices(dem) == (5, 11)
    # All-constant solutions: every unlocked utility is 0, the first four unlocked are demoted
    # (middle abduction, index 6, is locked and skipped).
    design = hand.replace(init=hand.init)
    zeros = jnp.broadcast_to(hand.init[None, :], (10, 24))
    _, dem = demote_jit(design, zeros, 8, None, "spread")
    assert demoted_indices(dem) == (0, 1, 2, 3, 4, 5, 7, 8)


def test_all_demotions_may_land_on_one_finger():
    hand = paper_hand()
    x = np.array(spread_solutions(hand))
    for i in range(18, 22):  # opposing finger
        x[:, i] = np.asarray(two_point(np.full(24, 0.0), np.full(24, 3.0)))[:, 0] + hand.init[i]
    _, dem = demote_jit(hand, jnp.asarray(x), 4, None, "range")
    assert demoted_indices(dem) == (18, 19, 20, 21)


# ----------------------------------------------------------------------------- jit / vmap
def test_vmap_over_solutions_and_params_equals_loop():
    rng = np.random.default_rng(5)
    design = random_design(rng)
    batch = [random_solutions(rng, design) for _ in range(3)]
    sols = jnp.stack([s for s, _ in batch])
    masks = jnp.stack([m for _, m in batch])
    plist = [
        DemotionParams(),
        DemotionParams.from_degrees((10.0, 20.0, 40.0), (0.0, 20.0, 50.0, 80.0)),
        DemotionParams.from_degrees((5.0, 25.0, 35.0), (0.0, 40.0, 70.0, 100.0)),
    ]
    params = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *plist)

    f = functools.partial(demote, n_demote=4, variant="range")
    out, dem = jax.jit(jax.vmap(lambda s, m, p: f(design, s, mask=m, params=p)))(
        sols, masks, params
    )
    assert out.lower.shape == (3, 24) and dem.shape == (3, 24)
    for b in range(3):
        ref, ref_dem = f(design, sols[b], mask=masks[b], params=plist[b])
        np.testing.assert_array_equal(np.asarray(dem[b]), np.asarray(ref_dem))
        for fld in ("lower", "upper", "init"):
            np.testing.assert_allclose(getattr(out, fld)[b], getattr(ref, fld), atol=1e-6)
        lo, hi, q, rd = reference_demote(design, sols[b], 4, masks[b], "range", plist[b])
        np.testing.assert_array_equal(np.asarray(dem[b]), rd)
        np.testing.assert_allclose(np.asarray(out.lower[b]), lo, atol=ATOL)


def test_vmap_over_designs_equals_loop():
    rng = np.random.default_rng(6)
    designs = [random_design(rng) for _ in range(3)]
    sols = [random_solutions(rng, d)[0] for d in designs]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *designs)
    out, dem = jax.vmap(lambda d, s: demote(d, s, 4))(stacked, jnp.stack(sols))
    for b in range(3):
        ref, ref_dem = demote_jit(designs[b], sols[b], 4, None, "range")
        np.testing.assert_array_equal(np.asarray(dem[b]), np.asarray(ref_dem))
        np.testing.assert_allclose(out.upper[b], ref.upper, atol=1e-6)


def test_from_degrees_validates():
    p = DemotionParams.from_degrees()
    np.testing.assert_allclose(p.std_bounds, DemotionParams().std_bounds)
    with pytest.raises(ValueError, match="level_ranges"):
        DemotionParams.from_degrees(level_ranges_deg=(10.0, 30.0, 60.0, 90.0))
    with pytest.raises(ValueError, match="std_bounds"):
        DemotionParams.from_degrees(std_bounds_deg=(30.0, 15.0, 45.0))


# ----------------------------------------------------------------------------- stopping
def test_should_stop_edges():
    def energies(n_good, n=10):
        return jnp.asarray([5.0] * n_good + [20.0] * (n - n_good), jnp.float32)

    assert not bool(should_stop(energies(6)))  # exactly 60 %: not below
    assert bool(should_stop(energies(5)))
    assert not bool(should_stop(energies(7)))
    assert not bool(should_stop(energies(3, 5)))  # 3/5 = 60 %
    assert float(quality_fraction(energies(6))) == pytest.approx(0.6)
    # Energy exactly at the threshold is not good; NaN is never good.
    e = jnp.asarray([15.0, 14.999, jnp.nan, 1.0, 2.0], jnp.float32)
    assert float(quality_fraction(e)) == pytest.approx(0.6)
    assert not bool(should_stop(e))
    # Masked entries are ignored (padding is inert).
    padded = jnp.concatenate([energies(6), jnp.full((5,), 99.0)])
    mask = jnp.arange(15) < 10
    assert float(quality_fraction(padded, 15.0, mask)) == pytest.approx(0.6)
    assert not bool(should_stop(padded, mask=mask))
    assert bool(should_stop(padded))
    assert bool(should_stop(energies(6), mask=jnp.zeros(10, bool)))  # no grasps: stop


def test_should_stop_vmaps_over_thresholds():
    e = jnp.asarray([1.0, 5.0, 10.0, 14.0, 16.0, 30.0, 2.0, 3.0, 50.0, 12.0], jnp.float32)
    thresholds = jnp.asarray([15.0, 10.0, 100.0], jnp.float32)
    fracs = jnp.asarray([0.6, 0.6, 0.95], jnp.float32)
    got = jax.jit(jax.vmap(lambda t, f: should_stop(e, t, f)))(thresholds, fracs)
    want = [
        bool(should_stop(e, float(t), float(f))) for t, f in zip(thresholds, fracs, strict=True)
    ]
    np.testing.assert_array_equal(np.asarray(got), want)
    np.testing.assert_array_equal(np.asarray(got), [False, True, False])


# ---- HandDesign rejects bad values in its constructor, naming the field ----------------------


def _paper_fields():
    d = paper_hand()
    return {
        f: np.array(getattr(d, f)) for f in ("lower", "upper", "init", "bound_lower", "bound_upper")
    }


def test_hand_design_rejects_inverted_limits():
    f = _paper_fields()
    f["lower"][2] = f["upper"][2] + 1e-3  # just above the upper limit
    with pytest.raises(
        ValueError, match=r"HandDesign\.lower\[2\] \(left/proximal_flexion\).*inverted"
    ):
        HandDesign(**f)
    f = _paper_fields()
    f["bound_lower"][7] = f["bound_upper"][7] + 1e-3
    with pytest.raises(ValueError, match=r"HandDesign\.bound_lower\[7\].*inverted"):
        HandDesign(**f)
    d = paper_hand()
    with pytest.raises(ValueError, match=r"HandDesign\.lower\[2\]"):
        d.replace(lower=d.lower.at[2].set(3.0))


@pytest.mark.parametrize("field", ["lower", "upper", "init", "bound_lower", "bound_upper"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_hand_design_rejects_non_finite(field, value):
    f = _paper_fields()
    f[field][5] = value
    with pytest.raises(
        ValueError, match=rf"HandDesign\.{field}\[5\] \(left/distal_twist\): not finite"
    ):
        HandDesign(**f)


@pytest.mark.parametrize("shape", [(23,), (25,), (), (24, 2)])
def test_hand_design_rejects_wrong_shape(shape):
    f = _paper_fields()
    f["upper"] = np.ones(shape, np.float32)
    with pytest.raises(ValueError, match=r"HandDesign\.upper: expected shape \(24,\)"):
        HandDesign(**f)


def test_hand_design_checks_pass_through_jit_vmap_and_stacking():
    d = paper_hand()
    jax.jit(lambda d: d)(d)
    stacked = jax.tree.map(lambda *a: jnp.stack(a), d, d)  # (2, 24) leaves: a batch of designs
    out = jax.vmap(lambda d: d.replace(upper=d.upper + 0.1))(stacked)
    assert out.upper.shape == (2, 24)
    bad = stacked.lower.at[1, 4].set(9.0)
    with pytest.raises(ValueError, match=r"HandDesign\.lower\[1, 4\] \(left/distal_flexion\)"):
        stacked.replace(lower=bad)


def test_table_ii_and_stopping_defaults_are_the_papers():
    """Table II as literal degrees (std boundaries 15/30/45, ranges 0/30/60/90) and Sec. IV-D's
    thresholds, for both ways of building the params."""
    for p in (DemotionParams(), DemotionParams.from_degrees()):
        np.testing.assert_allclose(deg(p.std_bounds), [15.0, 30.0, 45.0], atol=1e-5)
        np.testing.assert_allclose(deg(p.level_ranges), [0.0, 30.0, 60.0, 90.0], atol=1e-5)
    std = D(np.array([14.99, 15.01, 29.99, 30.01, 44.99, 45.01]))
    np.testing.assert_array_equal(np.asarray(level_of_std(jnp.asarray(std, jnp.float32))),
                                  [1, 2, 2, 3, 3, 4])  # fmt: skip
