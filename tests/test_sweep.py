"""`atr-jax sweep` (atr_jax/runs/sweep.py): parsing, the replicate product, statistics over seeds
against naive numpy, sweep.md, the banded figures, and (on the smoke preset) the identity of a
sweep's replicate with `atr-jax run` of the same seed and settings alone, and resume."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import fingerprint

from atr_jax import cli
from atr_jax.atr import config
from atr_jax.model import hand
from atr_jax.reports import paper
from atr_jax.runs import sweep

ROOT = Path(__file__).resolve().parents[1]

# ----------------------------------------------------------------------------- parsing


def test_parse_seeds():
    assert sweep.parse_seeds("0-4") == (0, 1, 2, 3, 4)
    assert sweep.parse_seeds("0,2,5") == (0, 2, 5)
    assert sweep.parse_seeds("3") == (3,)
    assert sweep.parse_seeds("0-1, 7") == (0, 1, 7)
    assert sweep.parse_seeds(str(2**64 - 1)) == (2**64 - 1,)
    for bad in ("", "a", "4-1", "0,0", "0-2,1", "-1", str(2**64), "1.5", "0-"):
        with pytest.raises(ValueError, match="--seeds"):
            sweep.parse_seeds(bad)


def test_parse_set_types_values_by_the_field():
    assert sweep.parse_set("energy_threshold=12,15,18") == ("energy_threshold", (12.0, 15.0, 18.0))
    name, values = sweep.parse_set("energy_threshold=12")
    assert isinstance(values[0], float)
    assert sweep.parse_set("n_demote=2,4") == ("n_demote", (2, 4))
    assert sweep.parse_set("hold.check=true,false") == ("hold.check", (True, False))
    # a nested setting's flat name of older versions reads as its dotted name
    assert sweep.parse_set("hold_prune=true") == ("hold.prune", (True,))
    assert sweep.parse_set("utility_variant=range,spread") == (
        "utility_variant",
        ("range", "spread"),
    )


def test_a_sweep_over_a_nested_setting():
    """``--set hold.prune=true,false``: the replicates' configs, folder names, the batched
    loop's rule (hold settings may differ per replicate) and the resume check, which also
    takes a manifest written before the hold settings nested (flat ``hold_*`` keys)."""
    from atr_jax.runs import replicates

    smoke = config.PRESETS["smoke"]
    spec = sweep.SweepSpec.parse(smoke, "0", ["hold.prune=true,false"])
    reps = sweep.replicates(spec)
    assert [r.name for r in reps] == ["hold.prune=true+seed=0", "hold.prune=false+seed=0"]
    assert [r.config.hold.prune for r in reps] == [True, False]
    assert [r.config.replace(**{"hold.prune": False}) for r in reps] == [smoke] * 2
    assert replicates.batch_reason([r.config for r in reps]) is None
    assert "n_chains" in replicates.batch_reason([smoke, smoke.replace(n_chains=8)])
    no_check = sweep.SweepSpec.parse(
        smoke.replace(**{"hold.prune": True}), "0", ["hold.check=false"]
    )
    with pytest.raises(ValueError, match=r"^--set hold\.check=false: config\.hold\.prune"):
        sweep.replicates(no_check)
    saved = json.loads(json.dumps(sweep.manifest(spec, reps)))
    assert saved["replicates"][0]["config"]["hold"]["prune"] is True
    sweep.check_same_sweep(saved, reps, "here")
    for r in saved["replicates"]:  # the flat form of older versions
        r["config"].update({f"hold_{k}": v for k, v in r["config"].pop("hold").items()})
    sweep.check_same_sweep(saved, reps, "here")
    other = sweep.replicates(
        sweep.SweepSpec(smoke.replace(**{"hold.backend": "c"}), (0,), spec.settings)
    )
    with pytest.raises(ValueError, match=r"hold\.backend: 'auto' -> 'c'"):
        sweep.check_same_sweep(saved, other, "here")


def test_an_old_sweep_folder_resumes_as_the_same_sweep():
    """docs/paper_seeds was written with flat ``hold_*`` keys: its manifest is the sweep of
    its own base config and seeds."""
    from atr_jax.atr import checkpoint

    saved = json.loads((ROOT / "docs" / "paper_seeds" / "sweep.json").read_text())
    assert "hold_check" in saved["base"] and "hold" not in saved["base"]
    base = checkpoint.saved_config(saved["base"])
    reps = sweep.replicates(sweep.SweepSpec(base, tuple(saved["seeds"])))
    sweep.check_same_sweep(saved, reps, "docs/paper_seeds")


@pytest.mark.parametrize(
    "text, named",
    [
        ("energy_treshold=12", "energy_treshold"),  # unknown field
        ("n_demote=2.5", "n_demote"),  # not an integer
        ("n_demote=2,,4", "n_demote"),
        ("energy_threshold=inf", "energy_threshold"),
        ("energy_threshold=abc", "energy_threshold"),
        ("hold.check=maybe", "hold.check"),
        ("hold.bakend=c", "hold.bakend"),  # unknown nested field
        ("hold=false", "hold"),  # a settings object, not a single value
        ("n_demote=2,2", "n_demote"),  # repeated value
        ("seed=1,2", "seed"),  # --seeds does that
        ("objects=coffee_cup", "objects"),
        ("n_demote", "n_demote"),  # no '='
    ],
)
def test_parse_set_refuses_naming_the_field(text, named):
    with pytest.raises(ValueError, match=f"--set.*{named}"):
        sweep.parse_set(text)


def test_replicates_are_the_product_with_validated_configs():
    base = config.PRESETS["smoke"]
    spec = sweep.SweepSpec.parse(base, "0,3", ["energy_threshold=50,60", "n_demote=2"])
    reps = sweep.replicates(spec)
    assert [r.name for r in reps] == [
        "energy_threshold=50.0+n_demote=2+seed=0",
        "energy_threshold=50.0+n_demote=2+seed=3",
        "energy_threshold=60.0+n_demote=2+seed=0",
        "energy_threshold=60.0+n_demote=2+seed=3",
    ]
    for r in reps:
        assert r.config == base.replace(seed=r.seed, **r.settings)
    assert [r.name for r in sweep.replicates(sweep.SweepSpec.parse(base, "1-2"))] == [
        "seed=1",
        "seed=2",
    ]
    with pytest.raises(ValueError, match="--set n_demote=99.*config.n_demote"):
        sweep.replicates(sweep.SweepSpec.parse(base, "0", ["n_demote=4,99"]))
    with pytest.raises(ValueError, match="--set n_demote: given more than once"):
        sweep.SweepSpec.parse(base, "0", ["n_demote=4", "n_demote=2"])


# ----------------------------------------------------------------------------- statistics


def _fake_report(rng, n_iter: int, seed: int) -> dict:
    """A report with the fields paper.summary and the sweep read, random but consistent."""
    its, levels = [], [4] * 6 + [1] + [4] * 17
    for i in range(n_iter):
        demoted = sorted(rng.choice(24, 4, replace=False).tolist()) if i else []
        levels = [1 if (j in demoted and rng.random() < 0.5) else v for j, v in enumerate(levels)]
        its.append(
            {
                "index": i,
                "levels": list(levels),
                "demoted": demoted,
                "active_dofs": sum(v > 1 for v in levels),
                "aggregate_range_rad": float(45 - 3 * i + rng.random()),
                "mean_energy": float(30 + rng.normal(0, 3)),
                "quality_fraction": float(rng.uniform(0.5, 0.9)),
                "planning_seconds": float(rng.uniform(5, 10)),
                "planning_seconds_to_threshold": float(rng.uniform(1, 5)),
                "mean_steps_to_threshold": float(rng.uniform(100, 500)),
                "survival": {
                    "median_steps": float(rng.uniform(50, 400)),
                    "median_steps_reached": float(rng.uniform(50, 400)),
                    "draws_per_legal_iteration": float(rng.uniform(2, 8)),
                },
            }
        )
    return {
        "config": {"seed": seed, "energy_threshold": 38.0, "min_fraction": 0.6},
        "iterations": its,
        "minimum_complexity_iteration": int(rng.integers(0, n_iter)),
    }


def _naive(values):
    v = np.array(values, float)
    return v.mean(), v.std(ddof=1), v.min(), v.max()


def test_statistics_against_naive_numpy():
    rng = np.random.default_rng(0)
    base = config.PRESETS["smoke"]
    spec = sweep.SweepSpec.parse(base, "0-4", ["n_demote=2,4"])
    reps = sweep.replicates(spec)
    reports = {r.name: _fake_report(rng, int(rng.integers(2, 6)), r.seed) for r in reps}
    del reports[reps[-1].name]  # an unfinished replicate is left out
    stats = sweep.statistics(reps, reports)
    assert list(stats["combinations"]) == ["n_demote=2", "n_demote=4"]
    for label, n in (("n_demote=2", 5), ("n_demote=4", 4)):
        comb = stats["combinations"][label]
        mine = [reports[r.name] for r in reps if r.name in reports and label in r.name]
        assert comb["n_seeds"] == n == len(mine) and len(comb["seeds"]) == n
        for key, *_ in sweep.QUANTITIES:
            col = []
            for rep in mine:  # the naive computation of paper.summary's quantities
                its, m = rep["iterations"], rep["minimum_complexity_iteration"]
                o, r = its[0], its[m]
                col.append(
                    {
                        "iterations_run": len(its) - 1,
                        "min_complexity_iteration": m,
                        "dofs_removed": o["active_dofs"] - r["active_dofs"],
                        "aggregate_range_change_rel": r["aggregate_range_rad"]
                        / o["aggregate_range_rad"]
                        - 1,
                        "energy_change_rel": r["mean_energy"] / o["mean_energy"] - 1,
                        "quality_change_pp": 100 * (r["quality_fraction"] - o["quality_fraction"]),
                        "quality_change_rel": r["quality_fraction"] / o["quality_fraction"] - 1,
                        **{
                            f"{k}_change_rel": r["survival"][k] / o["survival"][k] - 1
                            for k in (
                                "median_steps",
                                "median_steps_reached",
                                "draws_per_legal_iteration",
                            )
                        },
                        "censored_mean_steps_change_rel": r["mean_steps_to_threshold"]
                        / o["mean_steps_to_threshold"]
                        - 1,
                        "planning_wall_time_change_rel": r["planning_seconds"]
                        / o["planning_seconds"]
                        - 1,
                    }[key]
                )
            s = comb["quantities"][key]
            assert s["n"] == n
            np.testing.assert_allclose(
                [s["mean"], s["std"], s["min"], s["max"]], _naive(col), rtol=1e-9, atol=1e-12
            )
        f = comb["demotion_frequency"]
        assert f["dofs"] == list(hand.DOF_NAMES) and f["n"] == n
        for j in range(24):
            it1 = np.mean([j in rep["iterations"][1]["demoted"] for rep in mine])
            it2 = np.mean(
                [
                    len(rep["iterations"]) > 2 and j in rep["iterations"][2]["demoted"]
                    for rep in mine
                ]
            )
            locked = np.mean(
                [
                    rep["iterations"][rep["minimum_complexity_iteration"]]["levels"][j] == 1
                    for rep in mine
                ]
            )
            assert f["iteration_1"][j] == pytest.approx(it1)
            assert f["iteration_2"][j] == pytest.approx(it2)
            assert f["locked_at_min_complexity"][j] == pytest.approx(locked)
        assert f["locked_at_min_complexity"][6] == 1.0  # middle abduction: locked from the start
        assert sum(comb["first_dofs_demoted"].values()) == n
    assert stats["paper"]["iterations_run"] == paper.PAPER["iterations_run"]
    assert stats["paper"]["aggregate_range_change_rel"] == pytest.approx(19.39 / 44.87 - 1)


def test_spread_edge_cases():
    assert sweep.spread([]) == {
        "n": 0,
        "mean": None,
        "std": None,
        "min": None,
        "max": None,
        "values": [],
    }
    one = sweep.spread([2.0, None])
    assert one["n"] == 1 and one["mean"] == 2.0 and one["std"] is None


def test_markdown_mentions_every_quantity_and_dof(tmp_path):
    rng = np.random.default_rng(1)
    spec = sweep.SweepSpec.parse(config.PRESETS["smoke"], "0-2", ["energy_threshold=50,60"])
    reps = sweep.replicates(spec)
    reports = {r.name: _fake_report(rng, 3, r.seed) for r in reps}
    stats = sweep.statistics(reps, reports)
    md = sweep.markdown(stats)
    for _, label, *_ in sweep.QUANTITIES:
        assert label in md
    for label in ("energy_threshold=50.0", "energy_threshold=60.0"):
        assert f"## {label}" in md
    for name in hand.DOF_NAMES:
        assert f"| {name} |" in md
    assert "-82.0 %" in md and "| 7 |" in md  # the paper's planning-time change, iterations
    assert "demoted in iteration 1" in md and "locked at min. complexity" in md
    sweep.write_summary(stats, reps, reports, tmp_path)
    for f in ("sweep.md", "fig8_sweep.png", "fig9_sweep.png"):
        assert (tmp_path / f).stat().st_size > 0
    assert (tmp_path / "fig8_sweep.png").read_bytes()[:4] == b"\x89PNG"


# ----------------------------------------------------------------------------- the CLI, bad input


@pytest.mark.parametrize(
    "args, named",
    [
        (["--set", "energy_treshold=12"], "energy_treshold"),
        (["--set", "n_demote=two"], "n_demote"),
        (["--set", "n_demote=0,2"], "n_demote"),  # out of range: RunConfig.validate
        (["--seeds", "4-1"], "--seeds"),
        (["--preset", "nope"], "--preset"),
    ],
)
def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, named):
    out = tmp_path / "sweep"
    argv = ["sweep", "--preset", "smoke", "--seeds", "0-1", "--out", str(out), "--quiet"]
    for flag in ("--seeds", "--preset"):
        if flag in args:
            i = argv.index(flag)
            del argv[i : i + 2]
    assert cli.main(argv + args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("atr-jax: error:") and named in err[0], err
    assert not out.exists()


def test_cli_refuses_a_non_empty_folder_and_resume_without_manifest(tmp_path, capsys):
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "x.txt").write_text("mine")
    base = ["sweep", "--preset", "smoke", "--seeds", "0", "--out", str(out), "--quiet"]
    assert cli.main(base) == 2
    assert "not empty" in capsys.readouterr().err
    assert cli.main(base + ["--resume"]) == 2
    assert "no sweep.json" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["x.txt"]


# ----------------------------------------------------------------------------- smoke: identity


# the smoke sweep of the tests below: seed 3 with n_demote = 4 and 2
SMOKE_SWEEP = ("sweep", "--preset", "smoke", "--seeds", "3", "--set", "n_demote=4,2")


def n2_config(tmp_path):
    """The config of the sweep's replicate n_demote=2, as a file for `atr-jax run`."""
    toml = tmp_path / "n2.toml"
    toml.write_text('preset = "smoke"\nn_demote = 2\n')
    return toml


@pytest.fixture(scope="module")
def smoke_sweep(tmp_path_factory):
    """A smoke sweep of seed 3 with n_demote = 4 and 2 (the second replicate runs on the
    programs the first compiled)."""
    out = tmp_path_factory.mktemp("sweep") / "sweep"
    argv = [*SMOKE_SWEEP]
    assert cli.main([*argv, "--out", str(out), "--quiet"]) == 0
    return out


def test_replicate_equals_the_single_run(smoke_sweep, tmp_path):
    toml = n2_config(tmp_path)
    single = tmp_path / "single"
    assert (
        cli.main(["run", "--config", str(toml), "--seed", "3", "--out", str(single), "--quiet"])
        == 0
    )
    rep = smoke_sweep / "n_demote=2+seed=3"  # the batched loop's replicate
    assert json.loads((smoke_sweep / "sweep.json").read_text())["execution"].startswith("batched")
    got, want = fingerprint(rep), fingerprint(single)
    for part in ("report", "grasps", "energies", "solutions"):
        assert got[part] == want[part], part
    # exactly the files `run` writes
    assert sorted(p.name for p in rep.iterdir()) == sorted(p.name for p in single.iterdir())


def test_sweep_outputs_and_shared_compilation(smoke_sweep):
    doc = json.loads((smoke_sweep / "sweep.json").read_text())
    names = ["n_demote=4+seed=3", "n_demote=2+seed=3"]
    assert [r["name"] for r in doc["replicates"]] == names and doc["done"] == names
    assert doc["paused"] is False
    stats = doc["statistics"]["combinations"]
    assert list(stats) == ["n_demote=4", "n_demote=2"]
    for label, name in zip(stats, names, strict=True):
        rep = json.loads((smoke_sweep / name / "report.json").read_text())
        s = paper.summary(rep)
        q = stats[label]["quantities"]
        assert q["dofs_removed"]["mean"] == s["dofs_removed"] and q["dofs_removed"]["std"] is None
        assert math.isclose(q["energy_change_rel"]["mean"], s["energy_change_rel"])
        assert len(rep["iterations"][1]["demoted"]) == rep["config"]["n_demote"]
    md = (smoke_sweep / "sweep.md").read_text()
    assert "## n_demote=4" in md and "## n_demote=2" in md
    for f in ("fig8_sweep.png", "fig9_sweep.png"):
        assert (smoke_sweep / f).is_file()


def test_resume_skips_finished_and_resumes_partial(smoke_sweep, tmp_path, strip_timings):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(smoke_sweep, out)
    before = fingerprint(out / "n_demote=2+seed=3")
    # the second replicate "killed" after its checkpoint, before its final outputs
    for p in (out / "n_demote=2+seed=3").iterdir():
        if p.name not in ("checkpoint.json", "config.json", ".atr-jax-run", ".atr-jax-key"):
            p.unlink()
    doc = json.loads((out / "sweep.json").read_text())
    doc["done"] = doc["done"][:1]
    del doc["statistics"]
    (out / "sweep.json").write_text(json.dumps(doc))
    argv = [*SMOKE_SWEEP]
    assert cli.main([*argv, "--out", str(out), "--quiet", "--resume"]) == 0
    assert fingerprint(out / "n_demote=2+seed=3") == before
    doc = json.loads((out / "sweep.json").read_text())
    assert len(doc["done"]) == 2 and "statistics" in doc
    # another sweep into the folder: refused, naming the difference
    bad = ["sweep", "--preset", "smoke", "--seeds", "3", "--set", "n_demote=4,3"]
    assert cli.main([*bad, "--out", str(out), "--quiet", "--resume"]) == 2
    other = [*SMOKE_SWEEP, "--set", "energy_threshold=55"]
    assert cli.main([*other, "--out", str(out), "--quiet", "--resume"]) == 2


def test_batched_time_limit_pauses_every_replicate_then_resume_finishes_the_same(
    smoke_sweep, tmp_path
):
    """The batched loop (the default) pauses at an iteration boundary: every replicate has
    the checkpoint of iteration 0 and no final outputs; --resume ends with the same results."""
    out = tmp_path / "paused"
    argv = [*SMOKE_SWEEP, "--out", str(out), "--quiet"]
    assert cli.main([*argv, "--time-limit", "0.001"]) == cli.EXIT_PAUSED
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["paused"] is True and doc["done"] == [] and doc["execution"].startswith("batched")
    for name in ("n_demote=4+seed=3", "n_demote=2+seed=3"):
        state = json.loads((out / name / "checkpoint.json").read_text())["state"]
        assert len(state["rows"]) == 1 and not (out / name / "report.json").exists(), name
    assert cli.main([*argv, "--resume"]) == 0
    for name in ("n_demote=4+seed=3", "n_demote=2+seed=3"):
        assert fingerprint(out / name) == fingerprint(smoke_sweep / name), name


def test_time_limit_pauses_then_resume_finishes_the_same(smoke_sweep, tmp_path):
    """The replicates one after another (--sequential) pause in replicate 1; resumed, they end
    with the results of the batched sweep."""
    out = tmp_path / "paused"
    argv = [*SMOKE_SWEEP, "--out", str(out), "--quiet", "--sequential"]
    assert cli.main([*argv, "--time-limit", "0.001"]) == cli.EXIT_PAUSED
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["paused"] is True and doc["done"] == []
    assert not (out / "n_demote=2+seed=3").exists()  # the sweep stopped in replicate 1
    assert cli.main([*argv, "--resume"]) == 0
    for name in ("n_demote=4+seed=3", "n_demote=2+seed=3"):
        assert fingerprint(out / name) == fingerprint(smoke_sweep / name), name
    assert json.loads((out / "sweep.json").read_text())["paused"] is False


def test_a_replicate_continued_alone_then_the_sweep_resumed_finishes_the_same(
    smoke_sweep, tmp_path
):
    """The paper study's workflow: a paused batched sweep, one replicate continued on its own
    with `atr-jax run --resume` (its folder is a run folder) to its end, then `sweep --resume`
    over the mixed state (one replicate stopped, not in the manifest's done list; one at
    iteration 0). Every replicate ends as in the uninterrupted sweep."""
    out = tmp_path / "mixed"
    argv = [*SMOKE_SWEEP, "--out", str(out), "--quiet"]
    assert cli.main([*argv, "--time-limit", "0.001"]) == cli.EXIT_PAUSED
    toml = n2_config(tmp_path)
    alone = out / "n_demote=2+seed=3"
    run = ["run", "--config", str(toml), "--seed", "3", "--out", str(alone), "--resume"]
    assert cli.main([*run, "--quiet"]) == 0
    assert json.loads((out / "sweep.json").read_text())["done"] == []
    assert cli.main([*argv, "--resume"]) == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["done"] == ["n_demote=4+seed=3", "n_demote=2+seed=3"] and doc["paused"] is False
    for name in doc["done"]:
        assert fingerprint(out / name) == fingerprint(smoke_sweep / name), name
    assert (out / "sweep.md").read_text().count("## n_demote=") == 2
