"""`atr-jax run --preset smoke` end to end: every output file, the schema, resume after a kill."""

import contextlib
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import mujoco
import numpy as np
import pytest
from conftest import readme_quick_start, stop_invariant

from atr_jax import cli
from atr_jax.reports import report

FILES = [
    "config.json",
    "report.json",
    "report.md",
    "table3.csv",
    "table3.md",
    "fig8_planning.png",
    "fig9_energy_quality.png",
    "table3_heatmap.png",
    "hand_iter00.xml",
    "hand_iter01.xml",
    "checkpoint.json",
    "grasps_iter00.npz",
    "grasps_iter01.npz",
    "sim_hand_iter01.xml",
    "scene_iter01_two_liter_bottle.xml",
]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """The README's quick-start ``atr-jax run`` on the smoke preset: its run folder."""
    run = readme_quick_start()[0][0]
    assert run[0] == "run" and "--out" in run, run
    cwd = tmp_path_factory.mktemp("smoke")
    # as a batch job's `2>log 1>out`: streams that are no terminal (console lines, no bars)
    err, out = io.StringIO(), io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        assert cli.main(run) == 0
    folder = cwd / run[run.index("--out") + 1]
    (folder.parent / "stderr.log").write_text(err.getvalue())  # beside the run folder
    (folder.parent / "stdout.log").write_text(out.getvalue())
    return folder


def test_a_run_off_a_terminal_logs_a_line_per_stage_and_no_escape_codes(smoke_run):
    """The smoke run's stderr (no terminal): one line per set-up stage with its elapsed time
    (each object, the hand, each scene, the compiled programs, the whole set-up), one line per
    ATR iteration with its figures, no carriage return or escape code; stdout ends with the
    closing summary: the whole command's wall time, the outputs' folder, rounded numbers."""
    err = (smoke_run.parent / "stderr.log").read_text()
    assert "\x1b" not in err and "\r" not in err, err
    lines = err.splitlines()
    stages = [line.split(" set-up: ", 1)[1] for line in lines if " set-up: " in line]
    rep = json.loads((smoke_run / "report.json").read_text())
    names = [o if isinstance(o, str) else o["name"] for o in rep["config"]["objects"]]
    expected = (
        [f"object {n!r} loaded" for n in names]
        + ["hand loaded"]
        + [f"scene of {n!r} compiled" for n in names]
        + ["planning and autograsp programs compiled", "done"]
    )
    assert len(stages) == len(expected), stages
    for got, want in zip(stages, expected, strict=True):
        assert got.startswith(want) and re.search(r"\(\d+\.\d s\)$", got), (got, want)
    n = len(rep["iterations"])
    its = [line for line in lines if " ATR iterations: " in line]
    assert len(its) == n and its[-1].split(" ATR iterations: ")[1].startswith(f"{n}/"), its
    assert "q=" in its[0] and "dofs=" in its[0]
    out = (smoke_run.parent / "stdout.log").read_text().strip().splitlines()
    done = re.fullmatch(r"done in (\d+) s \(set-up (\d+) s, iterations (\d+) s\) on (.+); "
                        r"outputs in (\S+)/ .*", out[-1])  # fmt: skip
    assert done, out[-1]
    wall, setup, iters = (int(done.group(k)) for k in (1, 2, 3))
    assert wall >= setup + iters - 1 and iters == round(rep["seconds_total"])
    run = readme_quick_start()[0][0]
    assert done.group(5) == run[run.index("--out") + 1]
    assert not re.search(r"\d\.\d{4,}", "\n".join(out[-4:]))  # rounded


def test_readme_quick_start(smoke_run, tmp_path):
    """The README's quick start after its ``run`` (the fixture's): the other commands succeed
    on a copy of the run folder, and every file the README says the run writes is there."""
    commands, files = readme_quick_start()
    run = commands[0]
    out = tmp_path / run[run.index("--out") + 1]
    shutil.copytree(smoke_run, out)
    with contextlib.chdir(tmp_path):
        for argv in commands[1:]:
            assert cli.main(argv) == 0, argv
    assert {"report.md", "checkpoint.json", "hand_iter00.xml"} <= set(files), files
    for f in files:
        assert (out / f).is_file(), f


def test_smoke_writes_every_file(smoke_run):
    for f in FILES:
        assert (smoke_run / f).is_file(), f
    rep = json.loads((smoke_run / "report.json").read_text())
    report.validate_report(rep)
    first = rep["iterations"][0]["levels"]
    assert first == [4] * 6 + [1] + [4] * 17  # Table III "Original": all 4, middle abduction 1
    assert rep["iterations"][1]["demoted"] and len(rep["iterations"][1]["demoted"]) == 4
    for k in range(len(rep["iterations"])):
        m = mujoco.MjModel.from_xml_path(str(smoke_run / f"hand_iter{k:02d}.xml"))
        assert m.nq == 31
    assert rep["iterations"][0]["n_force_closure"] > 0  # real grasps with epsilon > 0
    energies_ok = [it["mean_energy"] for it in rep["iterations"]]
    assert all(np.isfinite(energies_ok))
    for it in rep["iterations"]:  # neighbours per iteration: >= 1, <= n_tries (11)
        d = it["draws_per_iteration"]
        assert 1.0 <= d["mean"] <= d["max"] <= 11.0
    assert "draws / iteration" in (smoke_run / "report.md").read_text()
    budget = rep["config"]["n_steps"]  # the smoke preset reads n_steps as iterations
    assert rep["config"]["step_reading"] == "iterations"
    for it in rep["iterations"]:  # GraspIt's budget: legal iterations; the paper's planning time
        b = it["budget"]
        assert b["legal_iterations"] == budget
        assert b["mean_legal_iterations"] == budget and b["n_capped"] == 0
        assert b["mean_iterations"] >= budget and b["mean_draws"] >= b["mean_iterations"]
        assert 1 <= it["mean_steps_to_threshold"] <= budget
        assert 0 <= it["planning_seconds_to_threshold"] <= it["planning_seconds"]
        assert 0 <= it["reached_threshold_fraction"] <= 1
        surv = it["survival"]  # planning time as survival data (atr_jax.planning.survival)
        assert surv["reached_share"] == it["reached_threshold_fraction"]
        assert surv["restricted_mean_steps"] <= surv["horizon"] == budget
        assert surv["median_steps_reached"] == it["median_steps_to_threshold"]
        assert surv["draws_per_legal_iteration"] >= 1.0
        assert set(it["objects"]) == {o for o in it["objects"] if "survival" in it["objects"][o]}
    state = json.loads((smoke_run / "checkpoint.json").read_text())["state"]
    n = rep["config"]["n_chains"] * len(rep["config"]["objects"])
    for i in range(len(rep["iterations"])):  # the records behind them, and the preshapes
        assert len(state["chains"][str(i)]["steps"]) == n
        assert len(state["preshapes"][str(i)]) == len(state["solutions"][str(i)])
    # provenance in config.json, report.json and report.md
    cfg = json.loads((smoke_run / "config.json").read_text())
    for prov in (cfg["provenance"], rep["provenance"]):
        assert prov["git_commit"] or prov["git_commit"] is None
        assert prov["versions"]["jax"] and prov["versions"]["mujoco"] and prov["cpu_model"]
    assert cfg["config"] == rep["config"]
    md = (smoke_run / "report.md").read_text()
    assert f"jax {rep['provenance']['versions']['jax']}" in md
    assert rep["provenance"]["cpu_model"] in md
    for it in rep["iterations"]:  # the physics check of every design (atr_jax/grasp/hold.py)
        h = it["hold"]
        assert h["n_kept"] == sum(o["n_kept"] for o in it["objects"].values()) > 0
        assert 0.0 <= h["hold_fraction"] <= 1.0
        assert set(h["objects"]) == set(rep["config"]["objects"])
        assert sum(h["epsilon_vs_hold"].values()) == sum(
            o["n_checked"] for o in h["objects"].values()
        )
    assert "## Physics check: does the grasp hold?" in (smoke_run / "report.md").read_text()


@pytest.mark.slow  # 55 s; the quick suite resumes after --time-limit pauses (below, test_sweep)
def test_resume_after_kill_gives_same_report(tmp_path, strip_timings):
    """The XLA planner: its smoke iterations last seconds, so the run is still in iteration 1
    when it is killed (a fused smoke run can end before the kill)."""
    whole = tmp_path / "whole"
    assert cli.main(["run", "--preset", "smoke", "--out", str(whole), "--planner", "xla"]) == 0
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "atr_jax.cli",
            "run",
            "--preset",
            "smoke",
            "--out",
            str(out),
            "--quiet",
            "--planner",
            "xla",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ckpt = out / "checkpoint.json"
    t0 = time.time()
    while time.time() - t0 < 600:
        if ckpt.is_file():
            rows = json.loads(ckpt.read_text())["state"]["rows"]
            if len(rows) == 1:
                break
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert ckpt.is_file() and not (out / "report.json").exists(), "the run was not killed mid-way"
    resume = [
        "run",
        "--preset",
        "smoke",
        "--out",
        str(out),
        "--resume",
        "--quiet",
        "--planner",
        "xla",
    ]
    assert cli.main(resume) == 0
    a = json.loads((whole / "report.json").read_text())
    b = json.loads((out / "report.json").read_text())
    assert strip_timings(a["iterations"]) == strip_timings(b["iterations"])
    assert a["minimum_complexity_iteration"] == b["minimum_complexity_iteration"]
    assert a["stopped_because"] == b["stopped_because"]


def test_smoke_stop_invariant(smoke_run):
    stop_invariant(json.loads((smoke_run / "report.json").read_text()))


def test_analyse_rebuilds(smoke_run):
    (smoke_run / "table3.md").unlink()
    assert cli.main(["analyse", str(smoke_run)]) == 0
    assert (smoke_run / "table3.md").is_file()


def test_time_limit_pauses_at_iteration_boundary_then_resumes(smoke_run, tmp_path, strip_timings):
    import atr_jax

    out = tmp_path / "paused"
    args = ["run", "--preset", "smoke", "--out", str(out), "--quiet"]
    assert cli.main([*args, "--time-limit", "0.001"]) == cli.EXIT_PAUSED  # one iteration runs
    rows = json.loads((out / "checkpoint.json").read_text())["state"]["rows"]
    assert len(rows) == 1 and not (out / "report.json").exists()
    paused = atr_jax.load_run(out)  # the partial report of its checkpoint
    assert not paused.finished and len(paused.designs) == 1
    assert paused.report["stopped_because"].startswith("interrupted after iteration 0")
    other = tmp_path / "other"
    assert cli.main(["run", "--preset", "smoke", "--out", str(other), "--time-limit", "-5"]) == 2
    assert not other.exists()
    assert cli.main([*args, "--resume", "--time-limit", "1e6"]) == 0
    a = json.loads((smoke_run / "report.json").read_text())
    b = json.loads((out / "report.json").read_text())
    assert strip_timings(a["iterations"]) == strip_timings(b["iterations"])
    assert a["stopped_because"] == b["stopped_because"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "signame, word", [("SIGINT", "interrupted"), ("SIGTERM", "terminated"), ("SIGHUP", "hung up")]
)
def test_ctrl_c_during_an_iteration_keeps_the_checkpoint(tmp_path, strip_timings, signame, word):
    """The XLA planner: its smoke iteration lasts seconds, so a Ctrl-C 1 s after iteration 0's
    checkpoint lands inside iteration 1 (the fused planner's lasts about half a second).
    SIGTERM (a batch system's preemption) and SIGHUP take the same path."""
    from atr_jax.atr import checkpoint

    xla = ["--planner", "xla", "--quiet"]
    whole = tmp_path / "whole"
    assert cli.main(["run", "--preset", "smoke", "--out", str(whole), *xla]) == 0
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [sys.executable, "-m", "atr_jax.cli", "run", "--preset", "smoke", "--out", str(out)] + xla,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    ckpt = out / "checkpoint.json"
    t0 = time.time()
    while not (ckpt.is_file() and len(json.loads(ckpt.read_text())["state"]["rows"]) == 1):
        assert proc.poll() is None and time.time() - t0 < 600, "the run ended before iteration 1"
        time.sleep(0.2)
    time.sleep(1.0)  # inside iteration 1
    proc.send_signal(getattr(signal, signame))
    _, err = proc.communicate(timeout=60)
    lines = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == 128 + getattr(signal, signame), err
    assert len(lines) == 1 and lines[0].startswith(f"atr-jax: {word} during iteration 1"), err
    assert "checkpoint.json holds iterations 0-0" in lines[0] and "--resume" in lines[0]
    assert len(checkpoint.load(ckpt)["state"]["rows"]) == 1  # whole and verified
    assert cli.main(["run", "--preset", "smoke", "--out", str(out), "--resume", *xla]) == 0
    a = json.loads((whole / "report.json").read_text())
    b = json.loads((out / "report.json").read_text())
    assert strip_timings(a["iterations"]) == strip_timings(b["iterations"])


def test_load_run_reads_back_a_finished_and_a_paused_run(smoke_run, tmp_path):
    """atr_jax.load_run: the finished smoke run's config, report.json, every iteration's
    design (the report rows' limits) and grasps (the paused run: the test below)."""
    import atr_jax

    r = atr_jax.load_run(smoke_run)
    rep = json.loads((smoke_run / "report.json").read_text())
    assert r.finished and r.report == rep and r.config.to_dict() == rep["config"]
    assert len(r.designs) == len(rep["iterations"]) >= 2
    for d, it in zip(r.designs, rep["iterations"], strict=True):
        np.testing.assert_array_equal(np.asarray(d.lower, np.float64), it["lower"])
        np.testing.assert_array_equal(np.asarray(d.upper, np.float64), it["upper"])
    assert r.minimum_complexity_iteration == rep["minimum_complexity_iteration"]
    assert r.grasps().iteration == rep["minimum_complexity_iteration"]
    np.testing.assert_array_equal(r.grasps(0).energy, atr_jax.load_grasps(smoke_run, 0).energy)
    with pytest.raises(ValueError, match="has no checkpoint.json"):
        atr_jax.load_run(tmp_path)


def test_every_planned_grasp_is_in_its_iterations_file(smoke_run):
    """grasps_iterNN.npz against the report: every chain of every object, the kept grasps
    and their ranks, epsilon and force closure, the physics check of the kept ones."""
    import atr_jax

    rep = json.loads((smoke_run / "report.json").read_text())
    cfg = rep["config"]
    assert atr_jax.load_grasps(smoke_run).iteration == rep["minimum_complexity_iteration"]
    for it in rep["iterations"]:
        g = atr_jax.load_grasps(smoke_run, it["index"])
        assert len(g) == cfg["n_chains"] * len(cfg["objects"]) and g.meta["quaternion"] == "w x y z"
        assert g.joint_names == tuple(rep["dof_names"]) and g.object_names == tuple(cfg["objects"])
        np.testing.assert_array_equal(g.force_closure, g.epsilon > 0)
        np.testing.assert_allclose(np.linalg.norm(g.wrist_quat, axis=1), 1.0, atol=1e-12)
        assert g.q.shape == g.preshape_q.shape == (len(g), 24) and not g.q.flags.writeable
        for o, name in enumerate(g.object_names):
            mine = g.object_index == o
            assert int((g.kept & mine).sum()) == it["objects"][name]["n_kept"]
            assert sorted(g.rank[g.kept & mine]) == list(range(it["objects"][name]["n_kept"]))
            assert (g.force_closure[g.kept]).all()
            holds = it["hold"]["objects"][name]["holds"]  # in rank order
            ranked = np.flatnonzero(g.kept & mine)[np.argsort(g.rank[g.kept & mine])]
            assert g.hold_checked[ranked].all() and g.hold[ranked].tolist() == holds
        assert not g.hold_checked[~g.kept].any()
        np.testing.assert_array_equal(g.lower, it["lower"])


def test_grasps_replay_in_the_exported_scenes_of_a_moved_run_folder(smoke_run, tmp_path):
    from conftest import check_simulation_files

    check_simulation_files(smoke_run, tmp_path)


def test_a_grasps_file_the_checkpoint_does_not_hold_is_refused(smoke_run, tmp_path):
    """A file left by a run killed between the grasps file and the checkpoint (its energies
    are not the checkpoint's) is refused; so is a missing one."""
    import atr_jax

    out = tmp_path / "run"
    shutil.copytree(smoke_run, out)
    path = out / "grasps_iter01.npz"
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["energy"] = data["energy"] + 1.0
    np.savez(path, **data)
    with pytest.raises(ValueError, match="does not match the checkpoint's iteration 1"):
        atr_jax.load_grasps(out, 1)
    path.unlink()
    with pytest.raises(ValueError, match="grasps_iter01.npz' is missing"):
        atr_jax.load_grasps(out, 1)
    with pytest.raises(ValueError, match="iteration 7 is not in"):
        atr_jax.load_grasps(out, 7)
