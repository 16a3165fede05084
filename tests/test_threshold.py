"""The stopping threshold: ``quantile:Q`` resolved at iteration 0, and the rule re-applied to a
recorded run (``atr-jax analyse --threshold``), checked on the committed 5-seed paper study."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import extracted_runs, stop_invariant

from atr_jax import cli
from atr_jax.atr import checkpoint, config
from atr_jax.bench import designs
from atr_jax.planning import survival
from atr_jax.reports import rethreshold
from atr_jax.runs import sweep

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "docs" / "paper_seeds" / "cpu_fused_sweep.tgz"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The paper study's five finished seed folders (checkpoints and reports)."""
    return extracted_runs(tmp_path_factory, STUDY, "*/seed=*", 5)


def _load(d: Path):
    _, state = checkpoint.read(d / "checkpoint.json")
    return json.loads((d / "report.json").read_text()), state


def test_stop_invariant_on_the_study(study):
    """Each recorded run says it stopped for quality exactly when its last row's quality
    fraction is below the minimum."""
    for d in study:
        stop_invariant(json.loads((d / "report.json").read_text()))


@pytest.mark.parametrize(
    "value, want",
    [
        (15, 15.0),
        ("12.5", 12.5),
        ("quantile:0.72", ("quantile", 0.72)),
        (" QUANTILE:0.5", ("quantile", 0.5)),
    ],
)
def test_parse_threshold(value, want):
    assert config.parse_threshold(value, text_numbers=True) == want
    if isinstance(value, str) and not value.strip().lower().startswith("quantile"):
        with pytest.raises(ValueError, match="invalid value '12.5'"):  # a config file's string
            config.parse_threshold(value)


@pytest.mark.parametrize(
    "bad",
    ["eigen", "quantile:1.5", "quantile:0", "quantile:", float("nan"), -3, 0, True, [15], 10**400],
)
def test_bad_threshold_names_field_and_value(bad):
    with pytest.raises(ValueError, match=r"config\.energy_threshold: invalid value"):
        config.RunConfig(energy_threshold=bad).validate(files=False)


def test_quantile_resolution():
    e = np.array([4.0, 1.0, 3.0, 2.0, np.inf])
    assert config.resolve_threshold("quantile:0.5", e) == 3.0
    assert config.resolve_threshold(15.0, e) == 15.0
    with pytest.raises(ValueError, match="no legal state"):
        config.resolve_threshold("quantile:0.9", e)


def test_sweep_set_takes_both_forms():
    name, values = sweep.parse_set("energy_threshold=quantile:0.72,15,12.5")
    assert name == "energy_threshold" and values == ("quantile:0.72", 15.0, 12.5)
    with pytest.raises(ValueError, match="--set energy_threshold: invalid value 'quantile:1.5'"):
        sweep.parse_set("energy_threshold=quantile:1.5")


def test_cli_bad_threshold_exits_2_writing_nothing(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('preset = "smoke"\nenergy_threshold = "eigen"\n')
    out = tmp_path / "run"
    assert cli.main(["run", "--config", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "config.energy_threshold" in err[0] and "'eigen'" in err[0]
    assert not out.exists()
    sw = tmp_path / "sweep"
    argv = ["sweep", "--preset", "smoke", "--seeds", "0", "--out", str(sw)]
    assert cli.main([*argv, "--set", "energy_threshold=quantile:1.5"]) == 2
    assert not sw.exists()


def test_analyse_bad_threshold_exits_2_writing_nothing(study, capsys):
    d = study[0]
    before = sorted(p.name for p in d.iterdir())
    for bad in ("nan", "quantile:1.5", "eigen"):
        assert cli.main(["analyse", str(d), "--threshold", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--threshold" in err[0] and bad in err[0]
    assert sorted(p.name for p in d.iterdir()) == before


def test_own_threshold_reproduces_the_recorded_run(study):
    """Re-applied at the run's own threshold, the rule stops where the run stopped."""
    for d in study:
        report, state = _load(d)
        r = rethreshold.reapply(report, state, report["config"]["energy_threshold"])
        assert r["minimum_complexity_iteration"] == report["minimum_complexity_iteration"]
        assert r["quality_fractions"] == pytest.approx(
            [it["quality_fraction"] for it in report["iterations"]], abs=1e-12
        )
        n = len(report["iterations"])
        assert r["complete"] and len(r["report"]["iterations"]) == n
        quality_stop = report["stopped_because"].startswith("quality fraction")
        assert r["stop_iteration"] == (n - 1 if quality_stop else None)


def test_looser_threshold_is_a_lower_bound(study):
    report, state = _load(study[0])
    r = rethreshold.reapply(report, state, 40.0)  # every design meets it
    assert r["stop_iteration"] is None and not r["complete"]
    assert r["minimum_complexity_iteration"] == len(report["iterations"]) - 1
    assert "not within the recorded iterations" in r["report"]["stopped_because"]


def test_paper_study_at_the_72nd_percentile(study, tmp_path):
    """The committed study re-judged at the Original design's 72nd percentile: about the
    paper's energy rise (+11 %) and quality drop (-10 points), after about 2.4 demotions."""
    energy, quality, mc = [], [], []
    for d in study:
        assert cli.main(["analyse", str(d), "--threshold", "quantile:0.72"]) == 0
        doc = json.loads((d / "rethreshold_quantile-0.72.json").read_text())
        assert (d / "rethreshold_quantile-0.72.md").is_file()
        _, state = _load(d)
        want = np.quantile(np.asarray(state.energies["0"], np.float64), 0.72)
        assert doc["threshold"] == pytest.approx(want, rel=1e-6)
        assert doc["quality_fractions"][0] == pytest.approx(0.72, abs=0.01)
        energy.append(doc["summary"]["energy_change_rel"])
        quality.append(doc["summary"]["quality_change_pp"])
        mc.append(doc["minimum_complexity_iteration"])
    assert np.mean(energy) == pytest.approx(0.11, abs=0.01)
    assert np.mean(quality) == pytest.approx(-10.3, abs=0.5)
    assert np.mean(mc) == pytest.approx(2.4)


def test_paper_study_planning_effort_falls(study):
    """Original -> minimum complexity in the study: the median steps among the chains that
    reach 15 fall 60 % +- 5, the draws per legal iteration 37 % +- 3 (the censored mean rises)."""
    med, draws, censored = [], [], []
    for d in study:
        report, _ = _load(d)
        o = report["iterations"][0]
        m = report["iterations"][report["minimum_complexity_iteration"]]
        med.append(survival.median_steps_reached(m) / survival.median_steps_reached(o) - 1)
        draws.append(
            survival.draws_per_legal_iteration(m) / survival.draws_per_legal_iteration(o) - 1
        )
        censored.append(m["mean_steps_to_threshold"] / o["mean_steps_to_threshold"] - 1)
    assert np.mean(med) == pytest.approx(-0.60, abs=0.01) and np.std(med, ddof=1) < 0.06
    assert np.mean(draws) == pytest.approx(-0.37, abs=0.01) and np.std(draws, ddof=1) < 0.04
    assert np.mean(censored) > 0  # the censored statistic turns the sign


def test_quantile_run_resolves_at_iteration_0_and_resumes(tmp_path):
    cfg = tmp_path / "q.toml"
    cfg.write_text(
        'preset = "smoke"\nobjects = ["two_liter_bottle"]\nn_chains = 8\nn_steps = 200\n'
        'top_k = 4\nmax_iterations = 1\nhold.check = false\nenergy_threshold = "quantile:0.8"\n'
        'planner = "fused"\n'
    )
    out = tmp_path / "run"
    argv = ["run", "--config", str(cfg), "--out", str(out), "--quiet"]
    assert cli.main([*argv, "--time-limit", "0.001"]) == cli.EXIT_PAUSED  # iteration 0 only
    state = json.loads((out / "checkpoint.json").read_text())["state"]
    t = state["energy_threshold"]
    assert t == config.resolve_threshold("quantile:0.8", state["energies"]["0"])
    assert state["rows"][0]["quality_fraction"] == pytest.approx(0.8, abs=1 / 8)
    assert cli.main([*argv, "--resume"]) == 0  # the resolved threshold is kept, not re-made
    report = json.loads((out / "report.json").read_text())
    assert report["energy_threshold"] == {"setting": "quantile:0.8", "value": t}
    assert len(report["iterations"]) == 2
    e1 = np.asarray(json.loads((out / "checkpoint.json").read_text())["state"]["energies"]["1"])
    assert report["iterations"][1]["quality_fraction"] == pytest.approx(np.mean(e1 < t))
    assert (
        "quantile:0.8 of the original design's planned energies" in (out / "report.md").read_text()
    )
    # the run's two designs re-planned in one process: the same energies, their time ratio
    rows = designs.bench_designs(out, "0,1", repeats=1, log=lambda m: None)
    assert [r["iteration"] for r in rows] == [0, 1] and all(r["same_energies"] for r in rows)
    assert rows[0]["ratio"] == 1.0 and rows[1]["ratio"] > 0
    for r, it in zip(rows, report["iterations"], strict=True):
        assert r["median_steps"] == it["survival"]["median_steps"]
    assert "| 1 |" in designs.ratio_table(rows)
    for bad in (["--iterations", "0,7"], ["--iterations", "x"], []):
        assert cli.main(["bench", "designs", str(out), *bad]) == 2
    # an edited resolved threshold is refused on resume
    doc = json.loads((out / "checkpoint.json").read_text())
    doc["state"]["energy_threshold"] = t * 2
    doc["sha256"] = checkpoint.content_hash(doc["config"], doc["state"])
    (out / "checkpoint.json").write_text(json.dumps(doc))
    with pytest.raises(checkpoint.CheckpointError, match="energy_threshold"):
        checkpoint.load(out / "checkpoint.json")
