"""A sweep's replicates as one batched ATR loop (atr_jax/runs/replicates.py): when it applies, and
(on a smoke-like preset) the identity of every replicate with `atr-jax run` of its seed and
settings alone: the same report (designs, levels, demotions, stopping point, every metric),
kept grasps, planned energies and solutions, bit for bit, with one replicate masked (stopped)
while the others go on; and the batched planning program against per-object calls."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from conftest import fingerprint

from atr_jax.atr import config
from atr_jax.grasp import evaluate
from atr_jax.model import hand, objects, scene
from atr_jax.runs import driver, replicates, sweep

# smoke, with two demotion steps, so that the replicates stop at different iterations; no hold
# check, for time (tests/test_sweep.py runs the batched loop with it)
BASE = config.PRESETS["smoke"].replace(max_iterations=2, hold=config.HoldSettings(check=False))


def _rep(seed: int, **settings) -> sweep.Replicate:
    label = "+".join([sweep.settings_label(settings)] * bool(settings) + [f"seed={seed}"])
    return sweep.Replicate(label, seed, settings, BASE.replace(seed=seed, **settings).validate())


def test_batch_reason():
    smoke = config.PRESETS["smoke"]
    same = [smoke.replace(seed=s) for s in range(3)]
    assert replicates.batch_reason(same) is None
    host = [smoke.replace(energy_threshold=40.0, n_demote=2, utility_variant="spread")]
    assert replicates.batch_reason(same + host) is None  # applied per replicate
    for change in ({"n_chains": 8}, {"top_k": 3}, {"n_steps": 400}, {"friction": 0.5}):
        reason = replicates.batch_reason([smoke, smoke.replace(**change)])
        assert reason is not None and next(iter(change)) in reason, change
    mixed = smoke.replace(objects=("two_liter_bottle", objects.MeshObject("mug", "/x/mug.stl")))
    assert "built-in and mesh objects" in replicates.batch_reason([mixed, mixed])
    big = smoke.replace(n_chains=config.MAX_CHAINS // 2)
    assert "chains in one planning program" in replicates.batch_reason([big, big])
    with pytest.raises(ValueError, match="batched replicates: the replicates differ in n_chains"):
        replicates.run(
            [_rep(0), sweep.Replicate("x", 1, {}, BASE.replace(n_chains=8))], "unused", None
        )


@pytest.mark.slow  # ~3 min on 2 cores: a batched loop of 3 replicates and 3 single runs
def test_batched_replicates_equal_single_runs(tmp_path):
    reps = [_rep(0), _rep(1), _rep(2, energy_threshold=40.0)]
    done = []
    opts = sweep.SweepOptions(progress=False, log=lambda m: None)
    res = replicates.run(reps, tmp_path / "sweep", opts, lambda n, r: done.append(n))
    assert res["paused"] is False and sorted(done) == sorted(r.name for r in reps)
    stops = set()
    for r in reps:
        single = tmp_path / f"single-{r.name}"
        driver.run(r.config, single, progress=False, log=lambda m: None)
        got, want = fingerprint(tmp_path / "sweep" / r.name), fingerprint(single)
        for part in ("report", "grasps", "energies", "solutions"):
            assert got[part] == want[part], (r.name, part)
        sub = tmp_path / "sweep" / r.name
        assert sorted(p.name for p in sub.iterdir()) == sorted(p.name for p in single.iterdir())
        stops.add(len(got["report"]["iterations"]))
    assert len(stops) > 1  # a replicate stopped (was masked) while others went on
    # a resumed finished loop only writes the outputs again: the same results
    before = {r.name: fingerprint(tmp_path / "sweep" / r.name) for r in reps}
    for r in reps:
        (tmp_path / "sweep" / r.name / "report.json").unlink()
    replicates.run(reps, tmp_path / "sweep", opts)
    for r in reps:
        assert fingerprint(tmp_path / "sweep" / r.name) == before[r.name], r.name


@pytest.mark.slow  # compiles the entry-batched planning program (~1 min on 2 cores)
def test_entries_equal_per_object_calls():
    """Entries with their own scene, joint limits, threshold and key plan the chains of
    per-object calls, bit for bit; a masked entry (config None) gives None."""
    d = hand.paper_hand()
    scenes = [scene.compile_scene(None, objects.load(n)).scene for n in BASE.objects]
    cfg = evaluate.EvalConfig(BASE.replace(n_chains=4, n_steps=60).plan_settings(), top_k=2)
    narrow = d.lower + 0.25 * (d.upper - d.lower), d.upper - 0.25 * (d.upper - d.lower)
    limits = [(d.lower, d.upper), narrow, narrow]
    cfgs = [cfg, cfg.replace(plan=cfg.plan.replace(threshold=45.0)), None]
    keys = [jax.random.key(k) for k in range(3)]
    ent = [scenes[0], scenes[1], scenes[0]]
    got = evaluate.evaluate(keys, ent, [lo for lo, _ in limits], [hi for _, hi in limits], cfgs)
    assert got[2] is None
    for e in range(2):
        want = evaluate.evaluate_object(keys[e], ent[e], *limits[e], cfgs[e])
        for f in ("planner_energies", "energies", "preshape_x", "steps_to_threshold", "epsilon"):
            np.testing.assert_array_equal(getattr(got[e], f), getattr(want, f), err_msg=f)
    assert json.dumps(config.PER_REPLICATE)  # a plain tuple of field names
