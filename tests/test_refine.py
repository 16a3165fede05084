"""Gradient refinement (atr_jax.planning.refine): its gradient against central differences in float64,
its guarantees (never illegal, never worse, locked DOFs fixed), and the ``search`` setting."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax import cli
from atr_jax.atr import config
from atr_jax.grasp import evaluate
from atr_jax.model import hand, objects, scene
from atr_jax.planning import anneal, energy, planner, refine

OBJECT = "two_liter_bottle"


@pytest.fixture(scope="module")
def bottle():
    return scene.compile_scene(None, objects.load(OBJECT)).scene


def _legal_configurations(sc, design, n=256, want=8, seed=0):
    """Random configurations near the object that the planner's test calls legal."""
    space = anneal.search_space(design)
    keys = jax.random.split(jax.random.key(seed), n)
    x = jax.vmap(lambda k: space.configuration(anneal.initial_state(k, space, "random")))(keys)
    x = x.at[:, :3].multiply(0.5)  # wrist towards the object: sites within ~150 mm
    e, legal = jax.jit(jax.vmap(evaluate.state_energy, in_axes=(None, None, None, 0)))(
        sc, design.lower, design.upper, x
    )
    idx = np.nonzero(np.asarray(legal))[0][:want]
    return x[idx], e[idx]


def test_penalty_is_zero_on_clear_gaps_and_quadratic_in_the_violation():
    clear = energy.Gaps(jnp.full(4, 1e-3), jnp.full(3, 5e-4), jnp.full(2, 1.0))
    assert float(refine.penalty(clear)) == 0.0
    # one sphere 1 mm inside: (MARGIN + 1 mm) in mm, squared, times the weight
    hit = clear._replace(sphere=clear.sphere.at[0].set(-1e-3))
    want = refine.PENALTY_WEIGHT * ((refine.MARGIN + 1e-3) * 1000.0) ** 2
    np.testing.assert_allclose(float(refine.penalty(hit)), want, rtol=1e-5)


def test_settings_name_the_field():
    with pytest.raises(ValueError, match=r"^RefineSettings\.n_steps"):
        refine.RefineSettings(n_steps=0)
    with pytest.raises(ValueError, match=r"^RefineSettings\.learning_rate"):
        refine.RefineSettings(learning_rate=float("nan"))
    chain = anneal.ChainSettings(n_steps=100)
    with pytest.raises(ValueError, match=r"^PlanSettings\.search"):
        planner.PlanSettings(4, chain, search="sgd")
    with pytest.raises(ValueError, match=r"^PlanSettings\.refine"):
        planner.PlanSettings(4, chain, search="anneal+refine")  # 100 refine steps of 100
    assert refine.n_restarts(1000, refine.RefineSettings(n_steps=300)) == 3
    assert refine.n_restarts(10, refine.RefineSettings(n_steps=300)) == 1


def test_config_records_search_and_resume_refuses_a_change():
    cfg = config.RunConfig()
    assert cfg.search == "anneal" and cfg.plan_settings().search == "anneal"
    ar = cfg.replace(search="anneal+refine", refine_steps=50).validate()
    ps = ar.plan_settings()
    assert ps.search == "anneal+refine" and ps.refine.n_steps == 50
    saved = cfg.to_dict()
    for k in ("search", *config.REFINE_FIELDS):
        saved.pop(k)  # a checkpoint written before the fields: annealing
    assert config.result_differences(saved, cfg) == []
    assert "search: 'anneal' -> 'anneal+refine'" in config.result_differences(saved, ar)
    # the gradient settings are unused by annealing: changing them alone changes nothing
    assert config.result_differences(saved, cfg.replace(refine_steps=7)) == []
    assert config.result_differences(ar.to_dict(), ar.replace(refine_steps=60)) == [
        "refine_steps: 50 -> 60"
    ]


@pytest.mark.parametrize(
    "line, field",
    [
        ('search = "sgd"', "config.search"),
        ("search = 3", "config.search"),
        ('search = "refine"\nrefine_steps = 0', "config.refine_steps"),
        ('search = "anneal+refine"\nrefine_steps = 800', "config.refine_steps"),
        ("refine_learning_rate = -1.0", "config.refine_learning_rate"),
    ],
)
def test_bad_search_settings_exit_2_with_one_line(tmp_path, capsys, line, field):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f'preset = "smoke"\n{line}\n')
    out = tmp_path / "out"
    rc = cli.main(["run", "--config", str(cfg), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and field in err[0], err
    assert not out.exists()


def test_report_line_names_the_search():
    from atr_jax.reports import report_md

    assert report_md.search_markdown({"config": {}}) == ""
    line = report_md.search_markdown(
        {"config": {"search": "refine", "refine_steps": 50, "refine_learning_rate": 0.02}}
    )
    assert line.startswith("- search: refine (multi-start") and "50 steps" in line


@pytest.mark.slow  # ~30 s: compiling the float64 gradient
def test_gradient_matches_central_differences_in_float64(bottle):
    design = hand.paper_hand()
    x, _ = _legal_configurations(bottle, design, want=4)
    assert len(x) >= 3
    with jax.enable_x64(True):
        sc = jax.tree_util.tree_map(
            lambda a: a.astype(jnp.float64) if getattr(a, "dtype", None) == jnp.float32 else a,
            bottle,
        )
        lo = jnp.asarray(design.lower, jnp.float64)
        hi = jnp.asarray(design.upper, jnp.float64)
        f = jax.jit(lambda z: refine.objective(sc, lo, hi, z)[0])
        g = jax.jit(jax.grad(lambda z: refine.objective(sc, lo, hi, z)[0]))
        h = 1e-6
        eye = jnp.eye(x.shape[1], dtype=jnp.float64)
        central = jax.jit(jax.vmap(lambda z, e: (f(z + h * e) - f(z - h * e)) / (2 * h), (None, 0)))
        for z in np.asarray(x, np.float64):
            z = jnp.asarray(z)
            fd = np.asarray(central(z, eye))
            ga = np.asarray(g(z))
            assert np.all(np.isfinite(ga))
            assert np.abs(ga).max() > 1.0  # the energy does depend on the pose and joints
            np.testing.assert_allclose(ga, fd, rtol=1e-5, atol=1e-4 * np.abs(fd).max())


@pytest.mark.slow  # ~40 s: compiling the refinement
def test_refine_never_illegal_never_worse_and_locked_dofs_fixed(bottle):
    base = hand.paper_hand()
    locked = np.array([1, 5, 9, 17])  # demoted DOFs: zero-width ranges
    lower = np.asarray(base.lower, np.float32).copy()
    upper = np.asarray(base.upper, np.float32).copy()
    upper[locked] = lower[locked] = 0.5 * (lower[locked] + upper[locked])
    design = base.replace(lower=jnp.asarray(lower), upper=jnp.asarray(upper))
    x, e = _legal_configurations(bottle, design, want=8)
    # a few illegal starts too (inside the object), with energy +inf: they must stay as given
    inside = x[:2].at[:, :3].set(0.0)
    x0 = jnp.concatenate([x, inside])
    e0 = jnp.concatenate([e, jnp.full((2,), jnp.inf)])
    space = anneal.search_space(design)
    efn = evaluate.energy_fn(bottle, design.lower, design.upper)
    ofn = refine.objective_fn(bottle, design.lower, design.upper)
    settings = refine.RefineSettings(n_steps=60, learning_rate=0.02)
    d = jax.jit(jax.vmap(lambda a, b: refine.refine(efn, ofn, a, b, space, settings, 15.0)))(x0, e0)
    xr, er = np.asarray(d.best_x), np.asarray(d.best_energy)
    e_chk, legal = jax.jit(jax.vmap(efn))(d.best_x)
    n = len(x)
    assert np.all(np.asarray(legal)[:n])  # every refined state is legal by the exact test
    np.testing.assert_allclose(np.asarray(e_chk)[:n], er[:n], rtol=1e-5)
    assert np.all(er[:n] <= np.asarray(e)), (er, e)  # never a higher energy
    assert np.mean(er[:n] < np.asarray(e) - 1.0) >= 0.5  # and mostly a lower one
    np.testing.assert_array_equal(xr[:, 6 + locked], np.asarray(x0)[:, 6 + locked])
    assert np.all((xr[:, 6:] >= lower - 1e-7) & (xr[:, 6:] <= upper + 1e-7))
    np.testing.assert_array_equal(xr[n:], np.asarray(inside))  # no legal result: kept
    assert np.all(np.isinf(er[n:]))


@pytest.mark.slow  # ~60 s: three planning programs
@pytest.mark.parametrize("search", ["anneal+refine", "refine"])
def test_plan_with_a_gradient_search(bottle, search):
    """:func:`atr_jax.planning.planner.plan` with each gradient search: legal configurations whose
    energies the exact test reproduces, the budget counted in steps, and for
    ``"anneal+refine"`` never a worse energy than annealing alone on the same keys."""
    d = hand.paper_hand()
    space = anneal.search_space(d)
    fn = evaluate.energy_fn(bottle, d.lower, d.upper)
    ofn = refine.objective_fn(bottle, d.lower, d.upper)
    chain = anneal.ChainSettings(n_steps=120, init="random_legal")
    rs = refine.RefineSettings(n_steps=40)
    settings = planner.PlanSettings(6, chain, threshold=60.0, search=search, refine=rs)
    res = planner.plan(jax.random.key(1), fn, space, settings, objective_fn=ofn)
    found = np.isfinite(np.asarray(res.best_energy))
    assert found.any()
    e, legal = jax.jit(jax.vmap(fn))(res.best_x[found])
    assert np.all(np.asarray(legal))
    np.testing.assert_allclose(e, np.asarray(res.best_energy)[found], rtol=1e-4)
    steps = np.asarray(res.steps_to_threshold)
    assert np.all((steps >= 1) & (steps <= chain.n_steps))
    assert np.array_equal(np.asarray(res.reached_threshold), np.asarray(res.best_energy) < 60.0)
    if search == "anneal+refine":
        alone = settings.replace(search="anneal", chain=chain.replace(n_steps=80))
        plain = planner.plan(jax.random.key(1), fn, space, alone)
        assert np.all(np.asarray(res.best_energy) <= np.asarray(plain.best_energy))
    with pytest.raises(ValueError, match="objective_fn"):
        planner.plan(jax.random.key(1), fn, space, settings)
