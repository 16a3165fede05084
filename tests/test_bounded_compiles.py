"""Public kernels called eagerly on many shapes keep a bounded number of compiled programs alive."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax.atr import demotion
from atr_jax.grasp import quality
from atr_jax.model import hand
from atr_jax.util import parallel


def test_guard_bounds_a_jitted_function_over_many_shapes():
    """The guard of plan and grasp_in_chunks (compiling those per shape is too slow here)."""
    f = jax.jit(lambda x: jnp.sum(x * x))
    f.clear_cache()
    most = 0
    for n in range(1, 41):
        parallel.bound_programs(f, max_live=4)
        assert float(f(jnp.ones(n))) == n
        most = max(most, parallel.live_programs(f))
    assert most <= 4


@pytest.mark.parametrize(
    "sizes", [range(1, 21), pytest.param(range(1, 201), marks=pytest.mark.slow)], ids=["20", "200"]
)
def test_demote_over_many_pool_sizes_compiles_a_bounded_number_of_programs(sizes):
    d = hand.paper_hand()
    rng = np.random.default_rng(0)
    demotion.demote_program.clear_cache()
    seen = 0
    for n in sizes:
        x = jnp.asarray(rng.uniform(d.lower, d.upper, (n, 24)), jnp.float32)
        new, demoted = demotion.demote(d, x)
        seen = max(seen, parallel.live_programs(demotion.demote_program))
        if n in (1, 20, 200):  # the padded program gives the unpadded kernel's answer
            ref, ref_demoted = demotion.demote_kernel(
                d, x, 4, None, "range", demotion.DemotionParams()
            )
            np.testing.assert_array_equal(np.asarray(demoted), np.asarray(ref_demoted))
            np.testing.assert_allclose(np.asarray(new.lower), np.asarray(ref.lower), atol=1e-6)
            np.testing.assert_allclose(np.asarray(new.upper), np.asarray(ref.upper), atol=1e-6)
    assert seen <= 6 and seen <= len(sizes)  # 8, 16, ..., 256 rows


@pytest.mark.slow
def test_epsilon_over_200_shapes_stays_bounded():
    """quality.epsilon on 200 wrench counts (7 .. 206): bucketed into a few programs, at most
    EAGER_PROGRAMS alive, the same values as the kernel traced at the exact shape."""
    opts = dict(n_starts=4, n_hops=2, n_wolfe=4)  # a small program: cheap to compile
    w_all, m_all = quality.random_wrench_sets(jax.random.key(0), 1, 208, kind="gauss")
    quality.epsilon_program.clear_cache()
    for k in range(7, 207):
        assert np.isfinite(float(quality.epsilon(w_all[0, :k], m_all[0, :k], **opts)))
        assert parallel.live_programs(quality.epsilon_program) <= quality.EAGER_PROGRAMS
    exact = jax.jit(lambda w, m: quality.epsilon(w, m, **opts))(w_all[0, :50], m_all[0, :50])
    np.testing.assert_allclose(
        float(quality.epsilon(w_all[0, :50], m_all[0, :50], **opts)), float(exact), rtol=1e-5
    )


def test_epsilon_over_many_shapes_quick():
    """The quick suite's loop: 5 wrench counts in 9 .. 32, 2 programs (16 and 32 wrenches)."""
    opts = dict(n_starts=4, n_hops=2, n_wolfe=4)
    w_all, m_all = quality.random_wrench_sets(jax.random.key(1), 1, 64, kind="gauss")
    quality.epsilon_program.clear_cache()
    for k in range(9, 33, 5):
        quality.epsilon(w_all[0, :k], m_all[0, :k], **opts)
    assert parallel.live_programs(quality.epsilon_program) == 2
