"""The planner on the real energy: the two-liter bottle (a CPU check; the long one is slow)."""

import jax
import numpy as np
import pytest

from atr_jax.grasp import evaluate
from atr_jax.model import hand, objects, scene
from atr_jax.planning import anneal, planner


@pytest.mark.slow
def test_bottle_64_chains_20k_iterations_reach_threshold():
    design = hand.paper_hand()
    sc = scene.compile_scene(design, objects.load("two_liter_bottle")).scene
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    chain = anneal.ChainSettings(n_steps=20_000, init="random_legal", record_every=1000)
    settings = planner.PlanSettings(n_chains=64, chain=chain)
    res = planner.plan(jax.random.key(0), fn, anneal.search_space(design), settings)
    best = np.asarray(res.best_energy)
    trace = np.asarray(res.trace)
    print(f"median best {np.median(best):.2f}, share < 15: {np.mean(best < 15):.2f}")
    assert np.mean(best < 15.0) > 0.5  # most chains reach the paper's satisfactory energy
    # annealing: the median best energy decreases block after block
    med = np.median(trace, axis=0)
    assert np.all(np.diff(med) <= 1e-6) and med[-1] < 0.5 * med[0]


def test_bottle_short_plan_improves():
    """Quick version: 16 chains x 400 iterations lower the energy of their start."""
    design = hand.paper_hand()
    sc = scene.compile_scene(design, objects.load("two_liter_bottle")).scene
    fn = evaluate.energy_fn(sc, design.lower, design.upper)
    chain = anneal.ChainSettings(n_steps=400, init="random_legal", record_every=100)
    settings = planner.PlanSettings(n_chains=16, chain=chain)
    res = planner.plan(jax.random.key(1), fn, anneal.search_space(design), settings)
    trace = np.asarray(res.trace)
    assert np.all(np.isfinite(trace[:, -1]))
    assert np.median(trace[:, -1]) < np.median(trace[:, 0])
    assert np.all(np.asarray(res.legal_rate) > 0.5)
