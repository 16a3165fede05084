"""CLI and config: bad input gives one clear line, exit code 2, and writes nothing."""

import json
import subprocess
import sys

import pytest

from atr_jax import cli, config


def _run(args, tmp_path):
    return subprocess.run(
        [sys.executable, "-m", "atr_jax.cli", *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize(
    "toml, field",
    [
        ("n_chainz = 3\n", "config.n_chainz"),
        ("n_chains = 'many'\n", "config.n_chains"),
        ("objects = ['teapot']\n", "config.objects"),
        ("min_fraction = 1.5\n", "config.min_fraction"),
        ("preset = 'huge'\n", "config.preset"),
        ("tries_per_turn = 12\n", "config.tries_per_turn"),
    ],
)
def test_bad_config_exit_2_nothing_written(tmp_path, toml, field):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    out = tmp_path / "out"
    rc = cli.main(["run", "--config", str(cfg), "--out", str(out), "--quiet"])
    assert rc == 2
    assert not out.exists()


def test_error_message_names_field(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("top_k = -1\n")
    assert cli.main(["run", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "config.top_k" in err[0] and "-1" in err[0]


def test_non_empty_out_dir_without_resume(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "something.txt").write_text("x")
    assert cli.main(["run", "--preset", "smoke", "--out", str(out)]) == 2
    assert sorted(p.name for p in out.iterdir()) == ["something.txt"]


def test_resume_ignores_speed_only_settings_and_names_differences():
    from atr_jax.config import PRESETS, result_differences

    cfg = PRESETS["paper"]
    saved = cfg.to_dict()
    del saved["tries_per_turn"]  # a checkpoint written before the field existed
    assert result_differences(saved, cfg) == []
    assert result_differences(saved, cfg.replace(tries_per_turn=11, chunk_size=64)) == []
    assert result_differences(saved, cfg.replace(n_chains=7, seed=3)) == [
        "n_chains: 100 -> 7",
        "seed: 0 -> 3",
    ]


def test_resume_without_checkpoint(tmp_path):
    assert cli.main(["run", "--preset", "smoke", "--out", str(tmp_path / "none"), "--resume"]) == 2


def test_unknown_object_and_preset(tmp_path):
    assert cli.main(["run", "--objects", "teapot", "--out", str(tmp_path / "o")]) == 2
    assert cli.main(["run", "--preset", "gigantic", "--out", str(tmp_path / "o")]) == 2
    assert cli.main(["show", "teapot", "--out", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "o").exists()


def test_subprocess_exit_code(tmp_path):
    r = _run(["run", "--objects", "teapot", "--out", "o"], tmp_path)
    assert r.returncode == 2 and "config.objects" in r.stderr
    assert not (tmp_path / "o").exists()


def test_config_toml_roundtrip(tmp_path):
    for name, cfg in config.PRESETS.items():
        p = tmp_path / f"{name}.toml"
        config.save(cfg, p)
        assert config.load(p) == cfg
    j = tmp_path / "c.json"
    j.write_text(json.dumps({"preset": "smoke", "seed": 3}))
    assert config.load(j) == config.PRESETS["smoke"].replace(seed=3)


def test_inverted_or_nan_limits_rejected():
    from atr_jax import hand

    d = hand.paper_hand()
    with pytest.raises(ValueError, match="inverted"):
        d.replace(lower=d.lower.at[2].set(3.0)).validate()
    with pytest.raises(ValueError, match="not finite"):
        d.replace(upper=d.upper.at[5].set(float("nan"))).validate()


def test_show_hand(tmp_path):
    out = tmp_path / "hand.png"
    assert cli.main(["show", "hand", "--out", str(out), "--backend", "matplotlib"]) == 0
    assert out.stat().st_size > 10_000


def test_run_that_cannot_fit_says_so_before_starting(tmp_path, capsys):
    # 1 MiB of device memory cannot hold the object's distance grids: the memory pre-check
    # (XLA's analysis of the compiled planner) stops the run before anything is written.
    out = tmp_path / "out"
    rc = cli.main(
        [
            "run",
            "--preset",
            "smoke",
            "--objects",
            "two_liter_bottle",
            "--memory-budget-gb",
            "0.001",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "MiB" in err[0] and "budget" in err[0], err
    assert not out.exists()
    assert (
        cli.main(["run", "--preset", "smoke", "--memory-budget-gb", "-1", "--out", str(out)]) == 2
    )
    assert not out.exists()
