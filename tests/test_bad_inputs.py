"""Inputs that once ended in a traceback: each exits 2 with one line naming the field or file,
and leaves nothing behind that blocks a retry."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from atr_jax import cli, sweep

ROOT = Path(__file__).resolve().parents[1]


def _one_line(capsys, *words):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for w in words:
        assert w in err[0], (w, err[0])


def test_memory_budget_out_of_range(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('preset = "smoke"\nmemory_budget_gb = 1e300\n')
    out = tmp_path / "run"
    assert cli.main(["run", "--config", str(cfg), "--out", str(out), "--quiet"]) == 2
    _one_line(capsys, "config.memory_budget_gb")
    assert not out.exists()
    sw = tmp_path / "sweep"
    argv = ["sweep", "--preset", "smoke", "--seeds", "0", "--out", str(sw), "--quiet"]
    assert cli.main([*argv, "--set", "memory_budget_gb=1e300"]) == 2
    _one_line(capsys, "memory_budget_gb")
    assert not (sw / "sweep.json").exists()


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_deeply_nested_config(tmp_path, capsys, suffix):
    cfg = tmp_path / f"deep{suffix}"
    deep = "[" * 100_000 + "]" * 100_000
    cfg.write_text(f"x = {deep}\n" if suffix == ".toml" else f'{{"x": {deep}}}')
    assert cli.main(["run", "--config", str(cfg), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    _one_line(capsys, "config", str(cfg))


def test_deeply_nested_checkpoint_and_bad_report(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.json").write_text("[" * 100_000 + "]" * 100_000)
    assert cli.main(["analyse", str(run)]) == 2
    _one_line(capsys, "checkpoint.json", "nested too deeply")
    # a verified checkpoint beside a report.json that is no report: refused, not trusted
    shutil.copy(ROOT / "docs" / "paper_h100" / "checkpoint.json", run / "checkpoint.json")
    (run / "report.json").write_text("[1, 2]")
    assert cli.main(["analyse", str(run)]) == 2
    _one_line(capsys, "report.json", "not a valid report")


def test_hand_sag_bounds(tmp_path, capsys):
    gripper = ROOT / "examples" / "gripper" / "gripper.xml"
    for sag in ("1e-7", "1e6"):
        cfg = tmp_path / "c.toml"
        cfg.write_text(
            f'preset = "smoke"\n[hand]\nmjcf = "{gripper}"\npalm = "palm"\n'
            f'contacts = "contact*"\nclose = {{ "*_prox" = 1.0 }}\nsag = {sag}\n'
        )
        assert cli.main(["run", "--config", str(cfg), "--out", str(tmp_path / "r")]) == 2
        _one_line(capsys, "hand.sag")
        assert not (tmp_path / "r").exists()


def test_seed_ranges_are_bounded_before_expansion(capsys):
    with pytest.raises(ValueError, match="more than 10000 seeds"):
        sweep.parse_seeds("0-1000000000000")
    assert cli.main(["sweep", "--preset", "smoke", "--seeds", "0-1000000000000", "--out", "x"]) == 2
    _one_line(capsys, "--seeds")


def test_device_flags(capsys):
    assert cli.main(["--platform", "foo", "check", "--preset", "smoke"]) == 2
    _one_line(capsys, "--platform", "'foo'")
    assert cli.main(["--cpu-devices", "-1", "check", "--preset", "smoke"]) == 2
    _one_line(capsys, "--cpu-devices")
    # a platform this machine does not have (a fresh process: JAX picks its backend once)
    p = subprocess.run(
        [sys.executable, "-m", "atr_jax.cli", "--platform", "tpu", "check", "--preset", "smoke"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert "--platform: 'tpu' is not available here" in lines[-1]


def test_malformed_sweep_manifest_on_resume(tmp_path, capsys):
    sw = tmp_path / "sweep"
    sw.mkdir()
    (sw / "sweep.json").write_text(json.dumps({"format": sweep.FORMAT, "replicates": 5}))
    argv = ["sweep", "--preset", "smoke", "--seeds", "0", "--out", str(sw), "--resume", "--quiet"]
    assert cli.main(argv) == 2
    _one_line(capsys, "sweep.json", "malformed manifest")
    (sw / "sweep.json").write_text("{")
    assert cli.main(argv) == 2
    _one_line(capsys, "sweep.json", "not valid JSON")


@pytest.mark.parametrize("text", ["{}", '{"seed": 3}', "not json"])
def test_foreign_config_json_is_refused_untouched(tmp_path, capsys, text):
    """A folder is a run's by its own marker: someone's config.json is never taken over."""
    out = tmp_path / "theirs"
    out.mkdir()
    (out / "config.json").write_text(text)
    for extra in ([], ["--resume"]):
        argv = ["run", "--preset", "smoke", "--out", str(out), "--quiet", *extra]
        assert cli.main(argv) == 2
        _one_line(capsys, str(out))
        assert sorted(p.name for p in out.iterdir()) == ["config.json"]
        assert (out / "config.json").read_text() == text


def test_analyse_takes_the_folder_lock(tmp_path, capsys):
    from atr_jax import fileio

    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.json").write_text("{}")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from atr_jax import fileio; "
         "fileio.lock_dir(sys.argv[1]); print('locked', flush=True); time.sleep(60)", str(run)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert cli.main(["analyse", str(run)]) == 2
        _one_line(capsys, str(run), f"pid {holder.pid}")
    finally:
        holder.kill()
        holder.wait()
    assert fileio.lock_holder(run) is None
