"""CLI and config: bad input gives one clear line, exit code 2, and writes nothing."""

import json
import subprocess
import sys

import pytest

from atr_jax import cli
from atr_jax.atr import checkpoint, config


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
    from atr_jax.atr.config import PRESETS, result_differences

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
    assert r.returncode == 2 and "--objects" in r.stderr and "teapot" in r.stderr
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
    from atr_jax.model import hand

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


# --- reliability ---------------------------------------------------------------------------

TINY = (  # the smallest run: one object, 2 chains, 20 iterations (set-up dominates)
    'preset = "smoke"\nobjects = ["two_liter_bottle"]\nn_chains = 2\nn_steps = 20\ntop_k = 1\n'
    "max_iterations = 1\n"
)


def _start(args, cwd):
    import os

    return subprocess.Popen(
        [sys.executable, "-m", "atr_jax.cli", *args],
        cwd=cwd,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(path, proc, timeout=120.0):
    import time

    t0 = time.time()
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.time() - t0 < timeout, f"{path} did not appear"
        time.sleep(0.05)


def test_second_run_into_a_held_folder_exits_2_naming_the_holder(tmp_path, capsys):
    from atr_jax.atr import checkpoint
    from atr_jax.util import fileio

    out = tmp_path / "D"
    first = _start(
        ["run", "--preset", "smoke", "--seed", "0", "--out", str(out), "--quiet"], tmp_path
    )
    try:
        _wait_for(out / fileio.LOCK_NAME, first)
        rc = cli.main(["run", "--preset", "smoke", "--seed", "1", "--out", str(out), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert str(out) in err[0] and f"pid {first.pid}" in err[0], err
        assert cli.main(["run", "--preset", "smoke", "--out", str(out), "--resume"]) == 2
        assert first.poll() is None  # the first run goes on
    finally:
        first.kill()  # SIGKILL: the lock dies with the process
        first.communicate()
    # a killed run does not leave the folder stuck: both forms may take it over
    checkpoint.check_out_dir(out, resume=False)
    checkpoint.check_out_dir(out, resume=True)
    fileio.lock_dir(out).release()


def test_lock_is_exclusive_between_processes_and_reentrant_within_one(tmp_path):
    from atr_jax.util import fileio

    out = tmp_path / "D"
    a = fileio.lock_dir(out)
    b = fileio.lock_dir(out)  # the CLI and atr.run both take it
    assert b is a and fileio.lock_holder(out) is None  # this process is not "another run"
    code = "from atr_jax.util import fileio; import sys; fileio.lock_dir(sys.argv[1])"
    r = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True)
    assert r.returncode != 0 and f"pid {__import__('os').getpid()}" in r.stderr
    b.release()
    a.release()
    assert not out.exists()  # it made the folder and wrote nothing else: removed again
    r = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_unwritable_out_is_one_line_before_set_up(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("x")
    out = f / "sub"  # cannot be made: its parent is a file
    assert cli.main(["run", "--preset", "smoke", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1
        and err[0].startswith("atr-jax: error: out: cannot write")
        and str(out) in err[0]
    )


def test_unreadable_config_is_one_line(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_bytes(b"seed = 1\n\xff\n")
    r = _run(["run", "--config", str(cfg), "--out", "o"], tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and str(cfg) in r.stderr


@pytest.mark.parametrize(
    "argv, toml, field",
    [
        (["--memory-budget-gb", "inf"], "", "config.memory_budget_gb"),
        (["--time-limit", "nan"], "", "--time-limit"),
        (["--time-limit", "inf"], "", "--time-limit"),
        (["--seed", str(2**64)], "", "config.seed"),
        ([], "friction = inf\n", "config.friction"),
        ([], "friction = nan\n", "config.friction"),
        ([], "friction = -0.5\n", "config.friction"),
        ([], "energy_threshold = inf\n", "config.energy_threshold"),
        ([], "n_chains = 1000000000\n", "config.n_chains"),
        ([], "n_demote = 0\n", "config.n_demote"),
        ([], "n_demote = 99\n", "config.n_demote"),
        ([], "[hold]\nshake_steps = 0\n", "config.hold.shake_steps: invalid value 0"),
        ([], 'hold.backend = "gpu"\n', "config.hold.backend: invalid value 'gpu'"),
        ([], "hold_max_rotation_deg = 181.0\n", "config.hold.max_rotation_deg"),  # older flat key
        ([], "[hold]\nbakend = 1\n", "config.hold.bakend: unknown key"),
        ([], "hold = 3\n", "config.hold: expected a table"),
    ],
)
def test_bad_numbers_exit_2_naming_the_field(tmp_path, capsys, argv, toml, field):
    cfg = tmp_path / "c.toml"
    cfg.write_text(toml)
    out = tmp_path / "out"
    rc = cli.main(["run", "--config", str(cfg), *argv, "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith(f"atr-jax: error: {field}"), err
    assert not out.exists()


def test_run_killed_in_iteration_0_is_not_a_non_empty_folder(tmp_path):
    from atr_jax.atr import checkpoint
    from atr_jax.util import fileio

    out = tmp_path / "D"
    out.mkdir()
    # what a run killed in iteration 0 leaves: its marker and config, a stale lock, a cut write
    checkpoint.write_marker(out)
    cfg_doc = {"config": config.PRESETS["smoke"].to_dict(), "provenance": {"git_commit": "x"}}
    (out / "config.json").write_text(json.dumps(cfg_doc))
    (out / fileio.LOCK_NAME).write_text("pid 1 on nowhere\n")
    (out / ".checkpoint.json.abc123.tmp").write_text("{")
    checkpoint.check_out_dir(out, resume=False)  # a fresh run starts
    checkpoint.check_out_dir(out, resume=True)  # and so does --resume (there is nothing to resume)
    (out / "report.md").write_text("x")  # results without a checkpoint: refused
    with pytest.raises(ValueError, match="not empty"):
        checkpoint.check_out_dir(out, resume=False)
    with pytest.raises(ValueError, match="resume: no checkpoint.json"):
        checkpoint.check_out_dir(out, resume=True)
    (out / "report.md").unlink()
    # without the marker a config.json is anybody's, whatever it holds: refused
    (out / checkpoint.MARKER).unlink()
    for text in (json.dumps(cfg_doc), "{}", "my own notes"):
        (out / "config.json").write_text(text)
        with pytest.raises(ValueError, match="not an atr-jax run's folder"):
            checkpoint.check_out_dir(out, resume=False)
        with pytest.raises(ValueError, match="resume: no checkpoint.json"):
            checkpoint.check_out_dir(out, resume=True)
    (out / checkpoint.MARKER).write_text("{}")  # a marker file that is not one
    with pytest.raises(ValueError, match="not an atr-jax run's folder"):
        checkpoint.check_out_dir(out, resume=False)


def _interrupt_in(proc, timeout=60.0):
    import signal

    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, [line for line in err.splitlines() if line.strip()]


def test_ctrl_c_during_set_up_is_one_line_and_exit_130(tmp_path):
    import signal
    import time

    from atr_jax.atr import checkpoint
    from atr_jax.util import fileio

    (tmp_path / "tiny.toml").write_text(TINY)
    out = tmp_path / "D"
    proc = _start(["run", "--config", "tiny.toml", "--out", str(out), "--quiet"], tmp_path)
    _wait_for(out / fileio.LOCK_NAME, proc)
    time.sleep(2.0)  # in atr.run's set-up: loading the object, tracing, compiling
    # suspended past the Ctrl-C watcher's wait and continued (Ctrl-Z, fg): the run goes on
    proc.send_signal(signal.SIGSTOP)
    time.sleep(0.6)
    proc.send_signal(signal.SIGCONT)
    time.sleep(1.0)
    assert proc.poll() is None, proc.communicate()
    rc, err = _interrupt_in(proc)
    assert rc == cli.EXIT_INTERRUPTED, (rc, err)
    assert len(err) == 1 and err[0].startswith("atr-jax: interrupted during "), err
    assert "continue with: atr-jax run --config tiny.toml --out" in err[0] and "--resume" in err[0]
    assert not (out / "checkpoint.json").exists()
    checkpoint.check_out_dir(out, resume=True)  # the printed command may continue it


@pytest.mark.parametrize(
    "signame, code, word",
    [("SIGTERM", cli.EXIT_TERMINATED, "terminated"), ("SIGHUP", cli.EXIT_HUNG_UP, "hung up")],
)
def test_sigterm_and_sighup_take_the_ctrl_c_path(tmp_path, signame, code, word):
    """A batch system's preemption (SIGTERM) or a closed terminal (SIGHUP): one line, the
    signal's own exit code, and the run continues with --resume."""
    import signal
    import time

    from atr_jax.atr import checkpoint
    from atr_jax.util import fileio

    (tmp_path / "tiny.toml").write_text(TINY)
    out = tmp_path / "D"
    proc = _start(["run", "--config", "tiny.toml", "--out", str(out), "--quiet"], tmp_path)
    _wait_for(out / fileio.LOCK_NAME, proc)
    time.sleep(1.0)  # in atr.run's set-up
    proc.send_signal(getattr(signal, signame))
    _, err = proc.communicate(timeout=60)
    err = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == code == 128 + getattr(signal, signame), (proc.returncode, err)
    assert len(err) == 1 and err[0].startswith(f"atr-jax: {word} during "), err
    assert "continue with: atr-jax run --config tiny.toml --out" in err[0] and "--resume" in err[0]
    checkpoint.check_out_dir(out, resume=True)  # the printed command may continue it


@pytest.mark.slow
def test_large_seeds_run_their_own_streams(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    energies = {}
    for seed in (0, 2**32, 2**63):
        out = tmp_path / f"s{seed}"
        args = ["run", "--config", "tiny.toml", "--seed", str(seed), "--out", str(out), "--quiet"]
        r = _run(args, tmp_path)
        assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
        ckpt = json.loads((out / "checkpoint.json").read_text())
        assert ckpt["config"]["seed"] == seed
        energies[seed] = ckpt["state"]["energies"]["0"]
    assert energies[0] != energies[2**32] and energies[0] != energies[2**63]


@pytest.mark.slow
def test_folder_of_a_run_killed_in_iteration_0_starts_the_run(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    cfg = config.load(tmp_path / "tiny.toml")
    for resume in (False, True):
        out = tmp_path / f"D{int(resume)}"
        out.mkdir()
        checkpoint.write_marker(out)
        (out / "config.json").write_text(json.dumps(cfg.to_dict()))
        args = ["run", "--config", "tiny.toml", "--out", str(out), "--quiet"]
        r = _run([*args, "--resume"] if resume else args, tmp_path)
        assert r.returncode == 0, r.stderr[-2000:]
        assert (out / "report.json").is_file() and (out / "checkpoint.json").is_file()


def test_show_draws_a_mesh_file_and_refuses_an_unknown_target(tmp_path, monkeypatch):
    import trimesh

    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path / "cache"))
    mesh = tmp_path / "block.stl"
    trimesh.creation.box((0.06, 0.04, 0.08)).export(mesh)
    out = tmp_path / "block.png"
    args = ["show", str(mesh), "--out", str(out), "--backend", "matplotlib"]
    assert cli.main(args) == 0
    assert out.stat().st_size > 5_000
    assert cli.main(["show", "teapot", "--out", str(tmp_path / "t.png")]) == 2
    assert not (tmp_path / "t.png").exists()


def test_config_flags_are_generated_from_the_fields():
    args = cli.build_parser().parse_args(
        ["run", "--chunk-size", "64", "--memory-budget-gb", "1.5", "--planner", "xla"]
    )
    assert (args.chunk_size, args.memory_budget_gb, args.planner) == (64, 1.5, "xla")
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["run", "--planner", "other"])


@pytest.mark.parametrize(
    "value, named",
    [
        ("n_demote=2,3", "one value"),
        ("objects=x", "not settable"),
        ("n_demote=99", "n_demote"),
        ("n_chains=1", "config.top_k"),  # the value reached the config: 4 kept of 1 chain
        # nested settings by their dotted names (and the flat names of older versions)
        ("hold.settle_steps=-1", "config.hold.settle_steps: invalid value -1"),
        ("hold.backend=gpu", "config.hold.backend: invalid value 'gpu'"),
        ("hold_shake_steps=0", "config.hold.shake_steps: invalid value 0"),
        ("hold.bakend=c", "--set hold.bakend: unknown config field"),
        # both values reach the one nested object: pruning needs the check
        (("hold.check=false", "hold.prune=true"), "config.hold.prune: invalid value True"),
    ],
)
def test_run_set_refuses_naming_the_field(tmp_path, capsys, value, named):
    out = tmp_path / "run"
    sets = [x for v in ((value,) if isinstance(value, str) else value) for x in ("--set", v)]
    rc = cli.main(["run", "--preset", "smoke", *sets, "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and named in err[0], err
    assert not out.exists()
