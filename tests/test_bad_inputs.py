"""Inputs that once ended in a traceback: each exits 2 with one line naming the field or file,
and leaves nothing behind that blocks a retry."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from atr_jax import cli
from atr_jax.runs import sweep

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
    from atr_jax.util import fileio

    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.json").write_text("{}")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from atr_jax.util import fileio; "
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


def test_zero_volume_watertight_mesh(tmp_path, capsys):
    """A closed but flat surface (a tetrahedron squashed into a plane): refused before set-up,
    naming the file (it once passed the checks and failed in qhull)."""
    flat = tmp_path / "flat.off"
    flat.write_text(
        "OFF\n4 4 0\n0 0 0\n0.05 0 0\n0 0.05 0\n0.01 0.01 0\n3 0 2 1\n3 0 1 3\n3 1 2 3\n3 2 0 3\n"
    )
    out = tmp_path / "out"
    assert cli.main(["run", "--objects", str(flat), "--out", str(out), "--quiet"]) == 2
    _one_line(capsys, "config.objects[0].mesh", str(flat), "encloses no volume")
    assert not out.exists()


def _gripper_config(tmp_path, xml_edit=None, close='{ "*_prox" = 1.0 }'):
    gripper = ROOT / "examples" / "gripper" / "gripper.xml"
    if xml_edit is not None:
        text = gripper.read_text()
        (tmp_path / "g.xml").write_text(text.replace(*xml_edit))
        gripper = tmp_path / "g.xml"
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        f'preset = "smoke"\n[hand]\nmjcf = "{gripper}"\npalm = "palm"\n'
        f'contacts = "contact*"\nclose = {close}\n'
    )
    return cfg


@pytest.mark.parametrize("velocity", ["1e308", "-1e6"])
def test_closing_velocity_is_bounded(tmp_path, capsys, velocity):
    cfg = _gripper_config(tmp_path, close=f'{{ "*_prox" = {velocity} }}')
    assert cli.main(["run", "--config", str(cfg), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    _one_line(capsys, "hand.close", "[-100, 100]")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("rng", ["-1e6 1.4", "-0.3 1e6"])
def test_joint_range_is_bounded(tmp_path, capsys, rng):
    edit = ('name="f0_prox" type="hinge" axis="0 -1 0" range="-0.3 1.4"',
            f'name="f0_prox" type="hinge" axis="0 -1 0" range="{rng}"')  # fmt: skip
    cfg = _gripper_config(tmp_path, edit)
    assert cli.main(["run", "--config", str(cfg), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    _one_line(capsys, "hand.mjcf", "'f0_prox'", "rad")
    assert not (tmp_path / "r").exists()


def test_full_disk_is_named_before_the_set_up(tmp_path, capsys, monkeypatch):
    import collections

    from atr_jax.util import fileio

    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(fileio.shutil, "disk_usage", lambda p: usage(1 << 30, 1 << 30, 1 << 20))
    out = tmp_path / "out"
    assert cli.main(["run", "--preset", "smoke", "--out", str(out), "--quiet"]) == 2
    _one_line(capsys, str(out), "MiB free")
    assert not out.exists()


def test_write_errors_name_the_file(tmp_path, monkeypatch):
    import errno
    import os as os_lib

    from atr_jax.util import fileio

    def no_space(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(fileio.os, "fsync", no_space)
    target = tmp_path / "checkpoint.json"
    with pytest.raises(OSError) as e:
        fileio.atomic_write(target, "{}")
    assert e.value.filename == str(target) and e.value.errno == errno.ENOSPC
    assert os_lib.listdir(tmp_path) == []  # no temp file left


def _many_dof_hand(tmp_path, n=70):
    links = "".join(
        f'<body name="l{i}" pos="{0.02 * (i % 10) - 0.09} {0.02 * (i // 10) - 0.07} 0.01"><joint name="j{i}" type="hinge" axis="0 1 0" '
        f'range="-0.5 0.5"/><geom type="sphere" size="0.004"/>'
        f'<site name="contact{i}" pos="0 0 0.002"/></body>'
        for i in range(n)
    )
    xml = (
        '<mujoco><worldbody><body name="palm"><geom type="box" size="0.1 0.08 0.003"/>'
        f"{links}</body></worldbody></mujoco>"
    )
    (tmp_path / "big.xml").write_text(xml)
    cfg = tmp_path / "big.toml"
    cfg.write_text(
        f'preset = "smoke"\nplanner = "PLANNER"\n[hand]\nmjcf = "{tmp_path / "big.xml"}"\n'
        'palm = "palm"\ncontacts = "contact*"\nclose = { "*" = 1.0 }\n'
    )
    return cfg


@pytest.mark.slow
def test_hand_too_big_for_the_native_planner(tmp_path):
    """70 DOFs: "auto" plans with XLA, "fused" is refused naming the limit."""
    from atr_jax.atr import config
    from atr_jax.planning import planner

    cfg = _many_dof_hand(tmp_path)
    text = cfg.read_text()
    cfg.write_text(text.replace("PLANNER", "auto"))
    hand = config.load(cfg).hand
    assert planner.resolve_planner("auto", None, hand) == "xla"
    with pytest.raises(ValueError, match="planner: 'fused' takes at most 66 DOFs .*70"):
        planner.resolve_planner("fused", None, hand)
