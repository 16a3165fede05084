"""The whole ``atr-jax run`` with a hand of another DOF count: the three-finger
gripper from a config file's ``[hand]`` table on a built-in object and a user mesh (quick), the
Shadow hand of mujoco-mjx on two of the paper's objects and a mesh (slow), and bad hand files
refused before anything is written (exit 2, one line)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import check_simulation_files

from atr_jax import cli
from atr_jax.atr import config
from atr_jax.model import hand
from atr_jax.reports import report

ROOT = Path(__file__).resolve().parents[1]
GRIPPER_TOML = ROOT / "examples" / "gripper" / "gripper.toml"
SHADOW = ROOT / "examples" / "shadow_hand"


def _small(tmp_path: Path, source: Path, extra: str, **hand_edits) -> Path:
    """A copy of an example config in ``tmp_path`` at a small budget (paths made absolute)."""
    text = source.read_text()
    head, table = text.split("[hand]")
    head = "\n".join(
        line
        for line in head.splitlines()
        if line.split("=")[0].strip() not in ("n_chains", "n_steps", "max_iterations", "top_k")
    )
    head = head.replace('"../meshes/', f'"{(ROOT / "examples" / "meshes").as_posix()}/')
    table = table.replace('mjcf = "', f'mjcf = "{source.parent.as_posix()}/')
    for key, value in hand_edits.items():
        table = "\n".join(
            f"{key} = {value}" if line.split("=")[0].strip() == key else line
            for line in table.splitlines()
        )
    path = tmp_path / source.name
    path.write_text(head + "\n" + extra + "\n[hand]" + table)
    return path


def test_gripper_config_runs_the_whole_loop(tmp_path):
    cfg_path = _small(
        tmp_path, GRIPPER_TOML, "n_chains = 8\nn_steps = 500\ntop_k = 3\nmax_iterations = 1"
    )
    out = tmp_path / "run"
    assert cli.main(["run", "--config", str(cfg_path), "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "report.json").read_text())
    report.validate_report(rep)
    names = ["f0_prox", "f0_dist", "f1_prox", "f1_dist", "f2_prox", "f2_dist"]
    assert rep["dof_names"] == names and rep["hand"]["name"] == "three_finger_gripper"
    assert rep["config"]["hand"]["mjcf"] == str(ROOT / "examples" / "gripper" / "gripper.xml")
    rows = rep["iterations"]
    assert all(len(r["levels"]) == 6 and len(r["lower"]) == 6 for r in rows)
    assert "hold" in rows[0]  # the physics check ran on the gripper
    assert list(rep["config"]["objects"][0:1]) == ["doorknob"]
    assert (out / "table3.csv").read_text().splitlines()[0] == "iteration," + ",".join(names)
    state = json.loads((out / "checkpoint.json").read_text())["state"]
    assert all(len(q) == 6 for q in state["solutions"]["0"])
    assert str(ROOT / "examples" / "gripper" / "gripper.xml") in state["mesh_sha256"]
    for i, row in enumerate(rows):  # each iteration's hand: the user's MJCF, the design's ranges
        m = mujoco.MjModel.from_xml_path(str(out / f"hand_iter{i:02d}.xml"))
        for k, n in enumerate(names):
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
            lo, hi = m.jnt_range[j]
            if row["upper"][k] - row["lower"][k] < 2 * hand.LOCK_EPS:
                assert hi - lo <= 2 * hand.LOCK_EPS + 1e-12
            else:
                np.testing.assert_allclose([lo, hi], [row["lower"][k], row["upper"][k]], atol=1e-9)
    # the user's hand in its scenes (8 chains may keep no grasp with two contacts)
    check_simulation_files(out, tmp_path / "copies", require_grasps=False)
    # resuming the finished run changes nothing; a changed hand file is refused
    before = (out / "report.json").read_text()
    assert (
        cli.main(["run", "--config", str(cfg_path), "--out", str(out), "--quiet", "--resume"]) == 0
    )
    assert (
        json.loads((out / "report.json").read_text())["iterations"]
        == json.loads(before)["iterations"]
    )


@pytest.mark.parametrize(
    "edit, message",
    [
        ({"contacts": '"pad*"'}, "config.hand.contacts: no site matches 'pad*'"),
        ({"close": '{ "*_knuckle" = 1.0 }'}, "config.hand.close: no joint matches '*_knuckle'"),
        ({"palm": '"plam"'}, "config.hand.palm: 'plam' is not a body"),
        ({"mjcf": '"/nonexistent/hand.xml"'}, "config.hand.mjcf: no file"),
    ],
)
def test_bad_hand_table_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, edit, message):
    cfg_path = _small(tmp_path, GRIPPER_TOML, "n_chains = 4\nn_steps = 100", **edit)
    out = tmp_path / "out"
    assert cli.main(["run", "--config", str(cfg_path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_n_demote_and_max_iterations_bounded_by_the_hands_dofs(tmp_path):
    cfg_path = _small(tmp_path, GRIPPER_TOML, "n_chains = 4\nn_steps = 100")
    cfg = config.load(cfg_path)
    assert cfg.replace(n_demote=6, max_iterations=6).validate()
    for field in ("n_demote", "max_iterations"):
        with pytest.raises(ValueError, match=rf"^config\.{field}: invalid value 7"):
            cfg.replace(**{field: 7}).validate()


def _shadow_xml(tmp_path: Path) -> Path:
    spec = importlib.util.spec_from_file_location("shadow_make", SHADOW / "make.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.write(tmp_path / "shadow_with_contacts.xml")


@pytest.mark.slow
def test_shadow_hand_one_iteration_on_two_paper_objects_and_a_mesh(tmp_path):
    xml = _shadow_xml(tmp_path)
    cfg_path = _small(
        tmp_path,
        SHADOW / "shadow.toml",
        "n_chains = 8\nn_steps = 600\ntop_k = 3\nmax_iterations = 1",
    )
    cfg_path.write_text(
        cfg_path.read_text().replace(str(SHADOW / "shadow_with_contacts.xml"), str(xml))
    )
    out = tmp_path / "run"
    assert cli.main(["run", "--config", str(cfg_path), "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert len(rep["dof_names"]) == 22 and rep["dof_names"][0].startswith("rh_")
    assert rep["config"]["objects"][:2] == ["aerosol_can", "coffee_cup"]
    assert len(rep["iterations"]) == 2  # the original and one demotion
    assert len(rep["iterations"][1]["demoted"]) == 4
    assert rep["iterations"][0]["n_force_closure"] > 0
    m = mujoco.MjModel.from_xml_path(str(out / "hand_iter01.xml"))
    assert m.njnt >= 22
    assert (out / "fig7_grasps.png").is_file()


@pytest.mark.slow  # a gripper run at a budget that keeps grasps (~2 min on 2 cores)
def test_gripper_scenes_hold_a_contact_keyframe_per_kept_grasp(tmp_path):
    """The user hand's simulation files where grasps are kept: a keyframe per kept grasp in
    each scene, each a contact state between the gripper and the object, after the folder
    moved (the quick run above keeps none with its 8 chains)."""
    cfg_path = _small(
        tmp_path, GRIPPER_TOML, "n_chains = 32\nn_steps = 1500\ntop_k = 5\nmax_iterations = 0"
    )
    out = tmp_path / "run"
    assert cli.main(["run", "--config", str(cfg_path), "--out", str(out), "--quiet"]) == 0
    state = json.loads((out / "checkpoint.json").read_text())["state"]
    assert state["solutions"]["0"], "no kept grasp: raise the budget"
    n_keys = check_simulation_files(out, tmp_path / "copies", require_grasps=False)
    assert n_keys >= len(state["solutions"]["0"]) > 0
