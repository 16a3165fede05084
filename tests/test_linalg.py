"""atr_jax.linalg against numpy float64 matmuls."""

import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax import linalg


def test_products_match_numpy():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 3, 3))
    b = rng.normal(size=(5, 3, 3))
    v = rng.normal(size=3)
    w = rng.normal(size=(5, 3))
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    np.testing.assert_allclose(linalg.matmul(f(a), f(b)), a @ b, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(linalg.matmul(f(a), f(v)), a @ v, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(linalg.matmul(f(a[0]), f(v)), a[0] @ v, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        linalg.matvec(f(a), f(w)), np.einsum("pij,pj->pi", a, w), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(linalg.dot(f(w), f(w)), np.sum(w * w, -1), rtol=1e-5)
    m = rng.normal(size=(7, 3))
    np.testing.assert_allclose(linalg.matmul(f(m), f(a[0])), m @ a[0], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="ranks differ"):
        linalg.matmul(f(a), f(a[0]))
