"""loop.py: the ATR loop's stop decision on synthetic results, through the run's own step.

The results are made by hand (no planning): two objects of ten chains, four kept grasps each.
The stopping share is over all planned grasps of the iteration, never over the kept ones, so
results whose kept grasps are all good while most planned ones are bad must stop the run;
and over recorded runs (the committed run folders) the report says "quality" exactly when the
last row's quality fraction is below the minimum.
"""

from __future__ import annotations

import json
import types
from pathlib import Path

import numpy as np
import pytest
from conftest import stop_invariant

from atr_jax.atr import checkpoint, config, loop
from atr_jax.grasp import evaluate
from atr_jax.model import hand
from atr_jax.runs import driver

ROOT = Path(__file__).resolve().parents[1]
N, K = 10, 4  # chains per object, kept grasps per object
CFG = config.PRESETS["smoke"].replace(
    n_chains=N,
    top_k=K,
    max_iterations=3,
    energy_threshold=20.0,
    hold=config.HoldSettings(check=False),
)


def _result(energies, seed: int) -> evaluate.ObjectResult:
    """An object's results: planned ``energies``; the K best kept (force closure for all)."""
    rng = np.random.default_rng(seed)
    e = np.asarray(energies, np.float32)
    kept = np.argsort(e, kind="stable")[:K]
    design = hand.paper_hand()
    lo, hi = np.asarray(design.lower), np.asarray(design.upper)
    q = (lo + (hi - lo) * rng.uniform(0.2, 0.8, (N, len(lo)))).astype(np.float32)
    ints = np.full(N, 5, np.int64)
    return evaluate.ObjectResult(
        energies=e,
        planner_energies=e,
        steps_to_threshold=ints,
        reached_threshold=e < CFG.energy_threshold,
        epsilon=np.full(N, 0.1, np.float32),
        force_closure=np.ones(N, bool),
        kept_q=q[kept],
        kept_mask=np.ones(K, bool),
        kept_index=kept,
        preshape_x=np.concatenate([np.zeros((N, 6), np.float32), q], axis=1),
        grasp_q=q,
        grasp_wrist=np.zeros((N, 3, 4), np.float32),
        n_contacts=np.full(N, 3, np.int64),
        n_draws=ints,
        n_legal=ints,
        n_iterations=ints,
        timings={"plan": 1.0, "grasp": 0.1, "rank": 0.0},
        contact_pos=np.zeros((N, 1, 3), np.float32),
        contact_normal=np.zeros((N, 1, 3), np.float32),
        contact_valid=np.zeros((N, 1), bool),
    )


def _results(n_good: int) -> list:
    """Both objects with ``n_good`` of ten planned grasps below the threshold (10 < 20) and the
    rest above it (30); the kept ones are the best four: all good when ``n_good >= 4``."""
    e = [10.0] * n_good + [30.0] * (N - n_good)
    return [_result(e, 0), _result(e[::-1], 1)]


def _setup() -> driver.SetUp:
    plan = types.SimpleNamespace(planner="xla")
    design = hand.paper_hand()
    return driver.SetUp(
        None, design, None, None, types.SimpleNamespace(plan=plan), loop.demotion_params(CFG)
    )


def _step(state, n_good: int):
    design = loop.state_design(state)
    return driver.advance(state, design, _results(n_good), 1.0, _setup(), CFG)


def test_stops_when_the_planned_share_falls_below_although_every_kept_grasp_is_good():
    state = loop.new_state(hand.paper_hand())
    state, design = _step(state, 4)  # 8 of 20 planned below: 0.4 < 0.6; the 8 kept all good
    row = state.rows[-1]
    assert row["quality_fraction"] == pytest.approx(0.4)
    assert row["objects"]["two_liter_bottle"]["n_kept"] == K
    assert state.stopped_because.startswith("quality fraction 0.400 < 0.6")
    assert state.min_complexity is None  # the original design already failed
    # no demotion when the run stops: the next design is the one just evaluated
    np.testing.assert_array_equal(design.lower, hand.paper_hand().lower)
    np.testing.assert_array_equal(loop.state_design(state).upper, hand.paper_hand().upper)
    assert state.pending_demoted == ()


def test_goes_on_at_exactly_the_minimum_and_demotes():
    state = loop.new_state(hand.paper_hand())
    state, design = _step(state, 6)  # 12 of 20: exactly 0.6 does not stop ("falls below")
    assert state.live and state.min_complexity == 0
    assert len(state.pending_demoted) == CFG.n_demote
    assert not np.allclose(design.motion_range, hand.paper_hand().motion_range)
    state, _ = _step(state, 5)  # 10 of 20: 0.5 < 0.6 stops; design 0 stays the minimum
    assert state.stopped_because.startswith("quality fraction 0.500")
    assert state.min_complexity == 0 and state.n_done == 2


def test_max_iterations_and_the_replayed_checkpoint(tmp_path):
    state = loop.new_state(hand.paper_hand())
    for _ in range(CFG.max_iterations + 1):
        state, _ = _step(state, 9)
    assert state.stopped_because == f"reached max_iterations = {CFG.max_iterations}"
    assert state.min_complexity == CFG.max_iterations
    # verification replays the same transitions over the saved rows and agrees
    path = tmp_path / checkpoint.CHECKPOINT
    checkpoint.save(path, CFG, state)
    saved, back = checkpoint.read(path)
    assert back == state and saved == CFG.to_dict()


def test_stop_invariant_on_synthetic_reports():
    for n_good, reason in ((4, "quality"), (9, "max_iterations")):
        state = loop.new_state(hand.paper_hand())
        while state.live:
            state, _ = _step(state, n_good)
        stop_invariant(driver.build_report(CFG, state))
        assert reason in state.stopped_because


RECORDED = sorted(
    p for p in (ROOT / "docs").rglob("report.json") if "stopped_because" in p.read_text()
)


@pytest.mark.parametrize("path", RECORDED, ids=lambda p: str(p.parent.relative_to(ROOT)))
def test_stop_invariant_on_recorded_runs(path):
    stop_invariant(json.loads(path.read_text()))


def test_recorded_runs_are_there():
    """The committed run folders (the study archives' runs: tests/test_threshold.py)."""
    assert {p.parent.name for p in RECORDED} >= {"cpu_run", "paper_h100"}, RECORDED


def test_should_stop_kernel_agrees_with_the_loop_rule():
    """:func:`atr_jax.atr.demotion.should_stop` (the array form, for vmapped what-if sweeps) and
    the loop's rule on the row's fraction decide alike, at the edge too."""
    from atr_jax.atr import demotion

    for n_good in range(0, 11):
        e = np.asarray([10.0] * n_good + [30.0] * (10 - n_good), np.float32)
        share = loop.quality_share(e, 20.0)
        assert bool(demotion.should_stop(e, 20.0, 0.6)) == (not loop.quality_met(share, 0.6))
