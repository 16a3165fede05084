"""Sharding, object batching and chunking give the same results (4 forced CPU devices)."""

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax import anneal, parallel
from atr_jax.hand import paper_hand

SPACE = anneal.search_space(paper_hand())


def _toy(centre, x):
    """A quadratic bowl around ``centre`` with an illegal slab (|Tx| < 0.02)."""
    e = 1e3 * jnp.sum((x[:6] - centre[:6]) ** 2) + jnp.sum((x[6:] - centre[6:]) ** 2)
    return e, jnp.abs(x[0]) >= 0.02


def _centres(n):
    c = np.asarray(SPACE.default, np.float32)[None, :].repeat(n, 0)
    c[:, 0] = np.linspace(-0.1, 0.1, n)
    return jnp.asarray(c)


def _close(a, b):
    np.testing.assert_allclose(np.asarray(a.best_energy), np.asarray(b.best_energy), rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(a.k_final), np.asarray(b.k_final))


def test_async_equals_lazy_tries():
    fn = jax.tree_util.Partial(_toy, _centres(1)[0])
    key = jax.random.key(0)
    a = anneal.plan(key, fn, SPACE, 8, 150, init="random", tries="async")
    b = anneal.plan(key, fn, SPACE, 8, 150, init="random", tries="lazy")
    _close(a, b)


def test_object_batch_equals_per_object_and_sharded():
    centres = _centres(3)
    keys = jax.random.split(jax.random.key(1), 3)
    batched_fn = jax.tree_util.Partial(_toy, centres)  # array leaf with a leading object axis
    res = anneal.plan(keys, batched_fn, SPACE, 8, 120, init="random", objects=True)
    assert res.best_energy.shape == (3, 8)
    for o in range(3):
        single = anneal.plan(keys[o], jax.tree_util.Partial(_toy, centres[o]), SPACE, 8, 120, init="random")
        _close(jax.tree_util.tree_map(lambda v, o=o: v[o], res), single)
    mesh = parallel.chain_mesh()
    assert mesh.devices.size == 4
    sharded = anneal.plan(keys, batched_fn, SPACE, 8, 120, init="random", objects=True, mesh=mesh)
    assert len(sharded.best_energy.sharding.device_set) == 4
    _close(res, sharded)
    chunked = anneal.plan(keys, batched_fn, SPACE, 8, 120, init="random", objects=True, chunk_size=4)
    _close(res, chunked)


def test_mesh_helpers():
    mesh = parallel.chain_mesh()
    x = parallel.shard_chains(jnp.arange(8.0), mesh)
    assert len(x.sharding.device_set) == 4
    r = parallel.replicate(jnp.ones(3), mesh)
    assert r.sharding.is_fully_replicated
    assert parallel.chunk_size_for(1 << 20) >= 1
