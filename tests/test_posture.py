"""GraspIt's posture spaces: the identity-eigengrasp space (POSE_EIGEN) against a float64 numpy
reference of GraspIt's neighbour law (amplitude draw, redraw until in limits, clamp to the
joint limits), the per-DOF space's map as the identity, the config field, and a run in the
eigengrasp space end to end."""

import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax import cli
from atr_jax.atr import config
from atr_jax.model import hand
from atr_jax.planning import anneal

AMP, JUMP = 4.0, 2.0  # GraspIt's amplitude limits [-4, 4] and maxJump (8 / 4)


def _ingber_s64(y, t):
    """float64 inverse of Ingber's map: ``sign(y) log(1 + |y|/T) / log(1 + 1/T)``."""
    return np.sign(y) * np.log1p(np.abs(y) / t) / np.log1p(1.0 / t)


def _ingber_y64(s, t):
    """float64 Ingber map of ``s = 2u - 1``: ``sign(s) T ((1 + 1/T)^|s| - 1)``."""
    return np.sign(s) * t * np.expm1(np.abs(s) * np.log1p(1.0 / t))


def _graspit_eigen_truncated(a, u, t):
    """GraspIt's amplitude neighbour as its truncated law: ``u`` mapped into the in-limits part of
    the jump's distribution (float64)."""
    s_lo = _ingber_s64(np.clip((-AMP - a) / JUMP, -1.0, 0.0), t)
    s_hi = _ingber_s64(np.clip((AMP - a) / JUMP, 0.0, 1.0), t)
    return a + _ingber_y64(s_lo + u * (s_hi - s_lo), t) * JUMP


def _graspit_eigen_redraw(a, t, rng, n):
    """GraspIt's own law (float64): draw ``a + y maxJump`` and redraw while outside [-4, 4]."""
    out = np.full(n, np.nan)
    todo = np.arange(n)
    for _ in range(100):
        v = a + _ingber_y64(2.0 * rng.uniform(size=todo.size) - 1.0, t) * JUMP
        ok = np.abs(v) <= AMP
        out[todo[ok]] = v[ok]
        todo = todo[~ok]
        if not todo.size:
            break
    return out


def _dof_values(design, amplitude):
    """GraspIt's ``checkSetDOFVals``: DOF = mid-range + amplitude, clamped to the limits."""
    lo, hi = np.asarray(design.lower, np.float64), np.asarray(design.upper, np.float64)
    return np.clip(0.5 * (lo + hi) + amplitude, lo, hi)


def _put(values, free):
    """``(m, 24)`` amplitudes: ``values (m, free.sum())`` on the free DOFs, 0 on the locked."""
    out = np.zeros((len(values), free.size))
    out[:, free] = values
    return out


def test_eigen_space_is_graspits_identity_eigengrasps():
    d = hand.paper_hand()
    space = anneal.search_space(d, posture="graspit_eigen")
    dof = anneal.search_space(d)
    lo, hi = np.asarray(d.lower), np.asarray(d.upper)
    j = slice(anneal.N_POSE, None)
    free = hi > lo
    np.testing.assert_array_equal(np.asarray(space.lower[j])[free], -AMP)
    np.testing.assert_array_equal(np.asarray(space.upper[j])[free], AMP)
    np.testing.assert_array_equal(np.asarray(space.max_jump[j])[free], JUMP)
    np.testing.assert_allclose(np.asarray(space.offset[j])[free], (0.5 * (lo + hi))[free])
    np.testing.assert_array_equal(np.asarray(space.clamp_lower[j]), lo)
    np.testing.assert_array_equal(np.asarray(space.clamp_upper[j]), hi)
    for f in ("lower", "upper", "max_jump", "circular", "default"):  # the wrist pose as in "dof"
        np.testing.assert_array_equal(getattr(space, f)[:6], getattr(dof, f)[:6])
    # GraspIt's default state maps to the same configuration: every DOF at its lower limit
    np.testing.assert_allclose(
        space.configuration(anneal.initial_state(jax.random.key(0), space)),
        anneal.initial_state(jax.random.key(0), dof),
        atol=1e-6,
    )
    # a locked DOF (zero range) is not free and stays at its value
    locked = anneal.search_space(
        d.replace(upper=d.upper.at[3].set(d.lower[3])), posture="graspit_eigen"
    )
    assert not bool(locked.free[6 + 3]) and float(locked.lower[6 + 3]) == 0.0
    x = anneal.neighbour(jax.random.key(1), locked.default, locked, jnp.float32(0.0))
    assert float(locked.configuration(x)[6 + 3]) == float(d.lower[3])
    with pytest.raises(ValueError, match="posture"):
        anneal.search_space(d, posture="eigen")


def test_eigen_neighbour_matches_graspits_law_on_fixed_uniforms():
    """anneal.neighbour in the eigengrasp space, then the configuration map, against the float64
    reference on the same uniforms: amplitude draw with maxJump 2 truncated to [-4, 4], DOF =
    mid-range + amplitude clamped to its limits; 500 states from hot to cold temperatures."""
    d = hand.paper_hand()
    space = anneal.search_space(d, posture="graspit_eigen")
    keys = jax.random.split(jax.random.key(3), 500)
    rng = np.random.default_rng(1)
    a = rng.uniform(-AMP, AMP, (500, 24)).astype(np.float32)
    a[:50] = rng.choice([-AMP, AMP], (50, 24))  # at the amplitude limits
    free = np.asarray(space.free[6:])  # Table I's Original locks the middle abduction
    a[:, ~free] = 0.0
    x = jnp.concatenate([jnp.tile(space.default[:6], (500, 1)), jnp.asarray(a)], axis=1)
    log_t = rng.uniform(np.log(1e-10), np.log(1e3), 500).astype(np.float32)
    got = jax.vmap(lambda k, xi, lt: anneal.neighbour(k, xi, space, lt))(keys, x, log_t)
    q_got = np.asarray(jax.vmap(space.configuration)(got))[:, 6:]
    u = np.asarray(jax.vmap(lambda k: jax.random.uniform(k, (30,)))(keys), np.float64)[:, 6:]
    t = np.exp(log_t.astype(np.float64))[:, None]
    amp = np.where(free, _graspit_eigen_truncated(a.astype(np.float64), u, t), 0.0)
    assert np.all(np.abs(amp) <= AMP)
    np.testing.assert_allclose(np.asarray(got)[:, 6:], amp, atol=2e-5)
    np.testing.assert_allclose(q_got, _dof_values(d, amp), atol=2e-5)
    lo, hi = np.asarray(d.lower), np.asarray(d.upper)
    assert np.all((q_got >= lo) & (q_got <= hi))


@pytest.mark.parametrize("a0", [0.0, 3.0, -3.9])
def test_truncated_draw_is_graspits_redraw_law(a0):
    """The planner's one-draw truncated amplitude law has GraspIt's redraw-until-in-limits
    distribution (float64 simulation of GraspIt's loop): the empirical CDFs of 46,000 draws
    each agree to the sampling error, and so do the shares of DOFs clamped at each limit."""
    d = hand.paper_hand()
    space = anneal.search_space(d, posture="graspit_eigen")
    t = 0.05  # hot enough that a jump from near a limit often leaves [-4, 4]
    keys = jax.random.split(jax.random.key(7), 2000)
    x = space.default.at[6:].set(a0)
    got = jax.vmap(lambda k: anneal.neighbour(k, x, space, jnp.log(jnp.float32(t))))(keys)
    free = np.asarray(space.free[6:])
    ours = np.asarray(got)[:, 6:][:, free].astype(np.float64)  # iid draws: 23 per key
    ref = _graspit_eigen_redraw(a0, t, np.random.default_rng(5), ours.size).reshape(ours.shape)
    grid = np.linspace(-AMP, AMP, 401)
    f_ours = np.searchsorted(np.sort(ours.ravel()), grid, side="right") / ours.size
    f_ref = np.searchsorted(np.sort(ref.ravel()), grid, side="right") / ref.size
    assert np.max(np.abs(f_ours - f_ref)) < 0.015  # KS distance, 1 % critical value ~0.0105
    q_ours, q_ref = (_dof_values(d, _put(v, free)) for v in (ours, ref))
    for limit in (np.asarray(d.lower, np.float64), np.asarray(d.upper, np.float64)):
        np.testing.assert_allclose(
            np.mean(q_ours == limit, axis=0), np.mean(q_ref == limit, axis=0), atol=0.04
        )


def test_configuration_is_the_identity_in_the_dof_space():
    """In GraspIt's per-DOF space a state is its configuration, bit for bit: random states,
    their neighbours from hot to cold, and states at the limits."""
    d = hand.paper_hand()
    space = anneal.search_space(d)
    same = jax.tree_util.tree_map(np.array_equal, space, anneal.search_space(d, posture="dof"))
    assert jax.tree_util.tree_all(same)
    np.testing.assert_array_equal(space.offset, 0.0)
    keys = jax.random.split(jax.random.key(2), 300)
    xs = jax.vmap(lambda k: anneal.initial_state(k, space, "random"))(keys)
    log_t = jnp.linspace(jnp.log(1e-10), jnp.log(1e3), 300)
    nbr = jax.vmap(lambda k, x, lt: anneal.neighbour(k, x, space, lt))(keys, xs, log_t)
    edges = jnp.stack([space.lower, space.upper, space.default])
    for states in (xs, nbr, edges):
        np.testing.assert_array_equal(jax.vmap(space.configuration)(states), states)


def test_eigen_random_start_draws_joint_values_as_the_dof_space_does():
    """``init="random"`` (and so ``"random_legal"``'s candidates) in the eigengrasp space starts
    from the same joint values as the per-DOF space from the same key (uniform in the joint
    limits), up to the float rounding of ``q - mid + mid``."""
    d = hand.paper_hand()
    eig, dof = anneal.search_space(d, posture="graspit_eigen"), anneal.search_space(d)
    keys = jax.random.split(jax.random.key(4), 200)
    q_eig = jax.vmap(lambda k: eig.configuration(anneal.initial_state(k, eig, "random")))(keys)
    q_dof = jax.vmap(lambda k: anneal.initial_state(k, dof, "random"))(keys)
    np.testing.assert_allclose(q_eig, q_dof, atol=1e-6)


def test_config_records_posture_and_resume_refuses_a_change():
    cfg = config.RunConfig()
    assert cfg.posture == "dof" and cfg.plan_settings().posture == "dof"
    eig = cfg.replace(posture="graspit_eigen").validate()
    assert eig.plan_settings().posture == "graspit_eigen"
    saved = cfg.to_dict()
    saved.pop("posture")  # a checkpoint written before the field: the per-DOF space
    assert config.result_differences(saved, cfg) == []
    assert config.result_differences(saved, eig) == ["posture: 'dof' -> 'graspit_eigen'"]
    with pytest.raises(ValueError, match=r"^config\.posture: invalid value 'eigen'"):
        cfg.replace(posture="eigen").validate()


def test_bad_posture_exits_2_naming_the_field_and_writes_nothing(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('preset = "smoke"\nposture = "eigen"\n')
    out = tmp_path / "out"
    rc = cli.main(["run", "--config", str(cfg), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "config.posture" in err[0], err
    assert not out.exists()


def test_plan_in_the_eigen_space_returns_joint_values():
    """:func:`atr_jax.planning.planner.plan` in the eigengrasp space (the fused planner where it builds:
    it compiles in a second) returns configurations: wrist pose and joint values within the
    limits, the chains' states mapped by the space's configuration."""
    from atr_jax.grasp import evaluate
    from atr_jax.model import objects, scene
    from atr_jax.planning import native, planner

    d = hand.paper_hand()
    sc = scene.compile_scene(None, objects.load("two_liter_bottle")).scene
    space = anneal.search_space(d, posture="graspit_eigen")
    fn = evaluate.energy_fn(sc, d.lower, d.upper)
    name = "fused" if native.available() else "xla"
    chain = anneal.ChainSettings(n_steps=30, init="random_legal")
    res = planner.plan(jax.random.key(0), fn, space, planner.PlanSettings(8, chain, planner=name))
    q = np.asarray(res.best_x)[:, 6:]
    lo, hi = np.asarray(d.lower), np.asarray(d.upper)
    assert np.all((q >= lo) & (q <= hi))
    assert np.mean((q == lo) | (q == hi)) > 0.2  # GraspIt's clamp: many DOFs at a limit
    found = np.isfinite(np.asarray(res.best_energy))
    assert found.any()
    kernel = native.energy_fn(sc, d.lower, d.upper) if name == "fused" else fn
    e, legal = jax.jit(jax.vmap(kernel))(res.best_x[found])  # the configuration's energy
    assert np.all(np.asarray(legal))
    np.testing.assert_allclose(e, np.asarray(res.best_energy)[found], rtol=1e-4)


def test_report_records_posture_and_chains_without_a_legal_state():
    from atr_jax.reports import report_md
    from atr_jax.runs import driver

    results = [
        types.SimpleNamespace(planner_energies=np.asarray([1.0, np.inf, 3.0])),
        types.SimpleNamespace(planner_energies=np.asarray([np.inf, np.inf])),
    ]
    assert driver.n_no_legal_state(results) == 3
    rep = {"config": {"posture": "graspit_eigen"}, "iterations": [{"n_no_legal_state": 3}]}
    line = report_md.posture_markdown(rep)
    assert line.startswith("- posture space: graspit_eigen (identity eigengrasps")
    assert line.endswith("per design: 3\n")
    assert report_md.posture_markdown({"config": {}, "iterations": [{}]}).startswith(
        "- posture space: dof ("
    )


@pytest.mark.slow  # ~40 s, most of it compiling the grasp program
def test_run_in_graspit_eigen_space_smoke_sized(tmp_path):
    """``atr-jax run`` in the eigengrasp space, one object, 8 chains, 200 steps, one demotion:
    the report records the posture space and the chains without a legal state, and the kept
    solutions (and their planned preshapes) lie within each design's joint limits."""
    cfg = tmp_path / "eigen.toml"
    cfg.write_text(
        "\n".join(
            [
                'preset = "smoke"',
                'objects = ["two_liter_bottle"]',
                "n_chains = 8",
                "n_steps = 200",
                "top_k = 2",
                "max_iterations = 1",
                "energy_threshold = 1000.0",  # every grasp counts: the loop demotes
                "hold.check = false",
                "chunk_size = 8",  # no memory pre-check (it compiles the programs)
                'posture = "graspit_eigen"',
            ]
        )
        + "\n"
    )
    out = tmp_path / "run"
    assert cli.main(["run", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["config"]["posture"] == "graspit_eigen" and len(rep["iterations"]) == 2
    assert "- posture space: graspit_eigen" in (out / "report.md").read_text()
    state = json.loads((out / "checkpoint.json").read_text())["state"]
    for it in rep["iterations"]:
        i = str(it["index"])
        lo, hi = np.asarray(it["lower"]), np.asarray(it["upper"])
        assert 0 <= it["n_no_legal_state"] <= it["n_planned"] == 8
        for sol in (state["solutions"][i], state["preshapes"][i]):  # kept, in joint space
            q = np.asarray(sol).reshape(-1, 24)
            assert np.all((q >= lo - 1e-6) & (q <= hi + 1e-6))
    assert sum(len(v) for v in state["solutions"].values()) > 0
