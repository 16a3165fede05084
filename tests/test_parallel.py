"""Sharding, object batching and chunking give the same results (4 forced CPU devices)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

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
    np.testing.assert_allclose(
        np.asarray(a.best_energy), np.asarray(b.best_energy), rtol=1e-4, atol=1e-5
    )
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
        single = anneal.plan(
            keys[o], jax.tree_util.Partial(_toy, centres[o]), SPACE, 8, 120, init="random"
        )
        _close(jax.tree_util.tree_map(lambda v, o=o: v[o], res), single)
    mesh = parallel.chain_mesh()
    assert mesh.devices.size == 4
    sharded = anneal.plan(keys, batched_fn, SPACE, 8, 120, init="random", objects=True, mesh=mesh)
    assert len(sharded.best_energy.sharding.device_set) == 4
    _close(res, sharded)
    chunked = anneal.plan(
        keys, batched_fn, SPACE, 8, 120, init="random", objects=True, chunk_size=4
    )
    _close(res, chunked)


def test_mesh_helpers():
    mesh = parallel.chain_mesh()
    assert mesh.axis_names == (parallel.AXIS,) and mesh.devices.size == 4
    assert parallel.device_memory_budget() > 0


def test_choose_chunk_affine_model():
    calls = []

    def bytes_at(c):  # 1000 fixed + 10 per row
        calls.append(c)
        return 1000 + 10 * c

    assert parallel.choose_chunk(bytes_at, 50, 10**6) == 50  # fits: one compilation
    assert calls == [50]
    assert parallel.choose_chunk(bytes_at, 500, 1000 + 10 * 123) == 123
    assert parallel.choose_chunk(bytes_at, 500, 1000 + 10 * 123, multiple=4) == 120
    assert parallel.choose_chunk(bytes_at, 7, 10**6, multiple=4) == 8  # rounded up to the mesh
    with pytest.raises(parallel.DoesNotFit, match=r"plan: the smallest chunk \(4 per call"):
        parallel.choose_chunk(bytes_at, 500, 1030, multiple=4, what="plan")


def test_auto_chunk_fits_budget_and_matches_unchunked(monkeypatch):
    fn = jax.tree_util.Partial(_toy, _centres(1)[0])
    key = jax.random.key(3)
    full = anneal.plan(key, fn, SPACE, 16, 60, init="random")
    # the program's bytes at 16 and 4 chains, as plan measures them (plan of 4 chains compiles
    # the same program as a chunk of 4)
    measured = []

    def spy(compiled):
        measured.append(program_bytes(compiled))
        return measured[-1]

    program_bytes = parallel.program_bytes
    monkeypatch.setattr(parallel, "program_bytes", spy)
    sizes = {}
    for c in (16, 4):
        anneal.plan_chunk_size(
            key, fn, SPACE, c, 60, init="random", chunk_size="auto", memory_budget=10**12
        )
        sizes[c] = measured[-1]
    monkeypatch.undo()
    assert sizes[16] > sizes[4] > 0
    budget = (sizes[16] + sizes[4]) // 2
    chunk = anneal.plan_chunk_size(
        key, fn, SPACE, 16, 60, init="random", chunk_size="auto", memory_budget=budget
    )
    assert 4 <= chunk < 16
    auto = anneal.plan(
        key, fn, SPACE, 16, 60, init="random", chunk_size="auto", memory_budget=budget
    )
    _close(full, auto)
    mesh = parallel.chain_mesh()
    chunk4 = anneal.plan_chunk_size(
        key, fn, SPACE, 16, 60, init="random", chunk_size="auto", memory_budget=10**9, mesh=mesh
    )
    assert chunk4 == 16
    # the default budget (this process's first mesh device) holds the toy problem at once
    assert (
        anneal.plan_chunk_size(key, fn, SPACE, 16, 60, init="random", chunk_size="auto", mesh=mesh)
        == 16
    )
    with pytest.raises(parallel.DoesNotFit, match="more than the budget"):
        anneal.plan(key, fn, SPACE, 16, 60, init="random", chunk_size="auto", memory_budget=16)
    with pytest.raises(ValueError, match="chunk_size"):
        anneal.plan(key, fn, SPACE, 16, 60, chunk_size="big")
