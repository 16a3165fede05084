"""Sharding, object batching and chunking give the same results (4 forced CPU devices)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax.model.hand import paper_hand
from atr_jax.planning import anneal, planner
from atr_jax.util import parallel

SPACE = anneal.search_space(paper_hand())


def _plan(key, fn, n_chains, n_steps, mesh=None, tries_per_turn=1, **plan_kw):
    chain = anneal.ChainSettings(n_steps=n_steps, init="random", tries_per_turn=tries_per_turn)
    settings = planner.PlanSettings(n_chains=n_chains, chain=chain, **plan_kw)
    return planner.plan(key, fn, SPACE, settings, mesh)


def _chunk_size(key, fn, n_chains, n_steps, mesh=None, **plan_kw):
    chain = anneal.ChainSettings(n_steps=n_steps, init="random")
    settings = planner.PlanSettings(n_chains=n_chains, chain=chain, **plan_kw)
    return planner.plan_chunk_size(key, fn, SPACE, settings, mesh)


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


def test_one_try_per_turn_equals_whole_iterations():
    fn = jax.tree_util.Partial(_toy, _centres(1)[0])
    key = jax.random.key(0)
    a = _plan(key, fn, 8, 150, tries_per_turn=1)
    b = _plan(key, fn, 8, 150, tries_per_turn=11)
    _close(a, b)


def test_object_batch_equals_per_object_and_sharded():
    centres = _centres(3)
    keys = jax.random.split(jax.random.key(1), 3)
    batched_fn = jax.tree_util.Partial(_toy, centres)  # array leaf with a leading object axis
    res = _plan(keys, batched_fn, 8, 120)
    assert res.best_energy.shape == (3, 8)
    for o in range(3):
        single = _plan(keys[o], jax.tree_util.Partial(_toy, centres[o]), 8, 120)
        _close(jax.tree_util.tree_map(lambda v, o=o: v[o], res), single)
    mesh = parallel.chain_mesh()
    assert mesh.devices.size == 4
    sharded = _plan(keys, batched_fn, 8, 120, mesh)
    assert len(sharded.best_energy.sharding.device_set) == 4
    _close(res, sharded)
    chunked = _plan(keys, batched_fn, 8, 120, chunk_size=4)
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


def test_auto_chunk_fits_budget_and_matches_unchunked():
    fn = jax.tree_util.Partial(_toy, _centres(1)[0])
    key = jax.random.key(3)
    full = _plan(key, fn, 16, 60)
    # plan's program at 16 and 4 chains, compiled whole (the key and the energy function as
    # arguments, as the chunk program takes them), measured as plan measures them
    sizes = {}
    chain = anneal.ChainSettings(n_steps=60, init="random")
    for c in (16, 4):
        settings = planner.PlanSettings(n_chains=c, chain=chain)
        program = jax.jit(lambda k, f, s=settings: planner.plan(k, f, SPACE, s))
        sizes[c] = parallel.program_bytes(program.lower(key, fn).compile())
    assert sizes[16] > sizes[4] > 0
    budget = (sizes[16] + sizes[4]) // 2
    chunk = _chunk_size(key, fn, 16, 60, chunk_size="auto", memory_budget=budget)
    assert 4 <= chunk < 16
    auto = _plan(key, fn, 16, 60, chunk_size="auto", memory_budget=budget)
    _close(full, auto)
    mesh = parallel.chain_mesh()
    chunk4 = _chunk_size(key, fn, 16, 60, mesh, chunk_size="auto", memory_budget=10**9)
    assert chunk4 == 16
    # the default budget (this process's first mesh device) holds the toy problem at once
    assert _chunk_size(key, fn, 16, 60, mesh, chunk_size="auto") == 16
    with pytest.raises(parallel.DoesNotFit, match="more than the budget"):
        _plan(key, fn, 16, 60, chunk_size="auto", memory_budget=16)
    with pytest.raises(ValueError, match="PlanSettings.chunk_size"):
        _plan(key, fn, 16, 60, chunk_size="big")
