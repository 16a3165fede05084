"""A run's outputs for a hand that is not the paper's: the three-finger gripper
(examples/gripper/gripper.xml, 6 DOFs f0_prox, f0_dist, ..., fingers f0_base..f2_base).

The report and checkpoint state are synthetic (the schema atr.py writes: ``dof_names``,
``hand``, ``config["hand"]``, 6-long rows): report validation, Table III (csv, md, terminal,
heat-map), report.md, the analysis, the sweep's DOF table, ``hand_iterNN.xml`` (the user's MJCF
with the design's ranges, loaded by MuJoCo from another folder and read back by
``mjcf_hand.from_mjcf``), the pictures and :func:`atr_jax.reports.outputs.write` end to end.
"""

import copy
import csv
import dataclasses
import io
import json
import re
import shutil
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest

from atr_jax.atr import config, loop
from atr_jax.atr.demotion import levels_from_range
from atr_jax.model import hand, hand_model, mjcf_hand
from atr_jax.reports import analysis, mjcf, outputs, render, report_md, sim, table3
from atr_jax.reports import report as rp
from atr_jax.runs import sweep

ROOT = Path(__file__).resolve().parents[1]
GRIPPER = ROOT / "examples" / "gripper" / "gripper.xml"
CLOSE = {"*_prox": 1.0, "*_dist": 0.5}
NAMES = ("f0_prox", "f0_dist", "f1_prox", "f1_dist", "f2_prox", "f2_dist")
# (iteration, DOF, new range in rad, new centre): the demotions of the synthetic run
DEMOTIONS = {1: [(1, 0.0, 1.2345678912345), (4, 0.5, 0.6)], 2: [(3, 0.3, 0.75)], 3: [(0, 0.0, 0.2)]}


def _spec(path=GRIPPER) -> mjcf_hand.HandSpec:
    return mjcf_hand.HandSpec(Path(path).absolute(), close=CLOSE, sag=0.004)


@pytest.fixture(scope="module")
def gripper() -> hand_model.HandModel:
    return hand_model.from_spec(_spec())


def synthetic_report(h: hand_model.HandModel) -> dict:
    """Four designs of the gripper (Original + 3 demotions), as atr.py writes them."""
    d = h.design
    lo, hi, q0 = (np.asarray(getattr(d, k), np.float64) for k in ("lower", "upper", "init"))
    iterations = []
    for i in range(4):
        demoted = []
        for k, r, mid in DEMOTIONS.get(i, []):
            lo[k], hi[k], q0[k] = mid - r / 2, mid + r / 2, mid
            demoted.append(k)
        rng = hi - lo
        iterations.append(
            {
                "index": i,
                "levels": np.asarray(levels_from_range(rng)).tolist(),
                "lower": lo.tolist(),
                "upper": hi.tolist(),
                "init": q0.tolist(),
                "aggregate_range_rad": float(rng.sum()),
                "active_dofs": int(np.sum(rng > 1e-4)),
                "mean_energy": 10.0 + i,
                "quality_fraction": 0.9 - 0.1 * i,
                "planning_seconds": 10.0 - i,
                "median_steps_to_threshold": 500.0,
                "n_planned": 40,
                "n_force_closure": 30 - i,
                "demoted": sorted(demoted),
            }
        )
    return {
        "config": {"hand": config.hand_dict(h.source.spec), "objects": ["coffee_cup"]},
        "dof_names": list(h.dof_names),
        "hand": h.describe(),
        "iterations": iterations,
        "minimum_complexity_iteration": 2,
        "stopped_because": "quality fraction 0.6 < 0.7",
        "device": "cpu (test)",
        "jax_version": "0.0-test",
        "seconds_total": 12.0,
    }


@pytest.fixture(scope="module")
def report(gripper):
    return synthetic_report(gripper)


@pytest.fixture(scope="module")
def written(report, gripper, tmp_path_factory):
    out = tmp_path_factory.mktemp("gripper_report")
    return out, rp.write_all(report, out)


def _solutions(seed: int, n: int = 12) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 6)) * 0.2
    x[:, 2] = 0.8 * x[:, 0] + 0.05 * rng.normal(size=n)  # f1_prox follows f0_prox
    return x


# ------------------------------------------------------------------------------ the fixture
def test_gripper_fixture(gripper):
    assert gripper.dof_names == NAMES
    assert [g for g, _ in gripper.groups] == ["f0_base", "f1_base", "f2_base"]


# ------------------------------------------------------------------------------ validation
def test_validate_accepts_the_gripper_report(report):
    rp.validate_report(report)
    rp.validate_report(json.loads(json.dumps(report)))
    no_top = copy.deepcopy(report)  # the hand's names stand in for a missing dof_names
    del no_top["dof_names"]
    rp.validate_report(no_top)
    assert table3.dof_names(no_top) == NAMES


def _set(path, value):
    def mutate(r):
        obj = r
        for key in path[:-1]:
            obj = obj[key]
        obj[path[-1]] = value(obj[path[-1]]) if callable(value) else value

    return mutate


BROKEN = [
    (_set(("iterations", 1, "lower"), lambda v: v[:5]), "report.iterations[1].lower: expected 6 entries, got 5"),
    (_set(("iterations", 2, "levels"), lambda v: v + [4]), "report.iterations[2].levels: expected 6 entries, got 7"),
    (_set(("iterations", 1, "demoted"), [6]), "report.iterations[1].demoted[0]: expected an int in 0..5"),
    (_set(("iterations", 3, "active_dofs"), 7), "report.iterations[3].active_dofs"),
    (_set(("iterations", 2, "init", 3), 5.0), "report.iterations[2].init[3] (f1_dist)"),
    (_set(("dof_names",), lambda v: v[:5]), "report.hand.dof_names"),
    (_set(("dof_names", 1), 3), "report.dof_names[1]"),
    (_set(("dof_names",), ["a", "a", "b", "c", "d", "e"]), "report.dof_names: repeated"),
    (_set(("hand", "groups"), [["f0_base", [0, 1]]]), "report.hand.groups: expected every DOF"),
    (_set(("hand", "groups", 0), "f0_base"), "report.hand.groups[0]"),
    (_set(("hand",), "gripper"), "report.hand: expected a dict"),
]  # fmt: skip


@pytest.mark.parametrize(("mutate", "field"), BROKEN, ids=[b[1] for b in BROKEN])
def test_validate_rejects_naming_the_field(report, mutate, field):
    bad = copy.deepcopy(report)
    mutate(bad)
    with pytest.raises(ValueError, match="^" + re.escape(field)):
        rp.validate_report(bad)


def test_a_report_without_names_is_the_paper_hands(report):
    """Older reports have no dof_names/hand: 24 DOFs, hand.DOF_NAMES."""
    old = copy.deepcopy(report)
    del old["dof_names"], old["hand"]
    with pytest.raises(ValueError, match=re.escape("report.iterations[0].levels: expected 24")):
        rp.validate_report(old)
    assert table3.dof_names(old) == hand.DOF_NAMES
    assert table3.layout(old) is table3.PAPER_LAYOUT


# ------------------------------------------------------------------------------ Table III
def test_table3_files_use_the_hands_names(written, report):
    out, paths = written
    with open(out / "table3.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["iteration", *NAMES]
    assert [r[0] for r in rows[1:]] == ["Original", "1", "2*", "3"]
    assert rows[2][1 + 1] == "1*" and rows[2][1 + 4].endswith("*")  # f0_dist locked, f2_prox
    md = (out / "table3.md").read_text()
    header = next(ln for ln in md.splitlines() if ln.startswith("| Iteration"))
    cells = [c.strip() for c in header.strip("|").split("|")]
    assert cells == [
        "Iteration",
        "f0_base f0_prox",
        "f0_dist",
        "f1_base f1_prox",
        "f1_dist",
        "f2_base f2_prox",
        "f2_dist",
    ]
    assert "θ" not in md and "LEFT" not in md
    assert "f0_base: 2" in md  # the legend names the fingers
    row1 = next(ln for ln in md.splitlines() if ln.startswith("| 1 |"))
    assert [c.strip() for c in row1.strip("|").split("|")][1:] == [
        str(v) if k not in (1, 4) else f"**{v}**"
        for k, v in enumerate(report["iterations"][1]["levels"])
    ]
    assert paths["table3_heatmap.png"].stat().st_size > 1000


def test_print_table3_groups_by_finger(report):
    buf = io.StringIO()
    table3.print_table(report, file=buf)
    lines = buf.getvalue().splitlines()
    assert lines[0].split() == ["f0_base", "f1_base", "f2_base"]
    assert lines[1].split() == ["iteration", "1", "2", "1", "2", "1", "2"]
    row1 = next(ln for ln in lines if ln.startswith("1 "))
    lv = report["iterations"][1]["levels"]
    assert row1.split()[1:] == [f"{v}*" if k in (1, 4) else str(v) for k, v in enumerate(lv)]
    assert any("f0_base: 1 = f0_prox, 2 = f0_dist" in ln for ln in lines)


def test_table3_groups_need_not_follow_dof_order(report):
    r = copy.deepcopy(report)
    r["hand"]["groups"] = [["b", [3, 2, 5]], ["a", [0, 1, 4]]]
    lay = table3.layout(r)
    assert lay.order == (3, 2, 5, 0, 1, 4)
    md = table3.markdown(r)
    header = next(ln for ln in md.splitlines() if ln.startswith("| Iteration"))
    assert [c.strip() for c in header.strip("|").split("|")][1:4] == [
        "b f1_dist",
        "f1_prox",
        "f2_dist",
    ]
    assert table3.to_csv(r).splitlines()[0] == ",".join(["iteration", *NAMES])  # DOF order


def test_report_md_names_the_hand(written):
    out, _ = written
    text = (out / "report.md").read_text()
    assert "- hand: three_finger_gripper (6 DOFs, `" in text
    assert "## Table III - paper" not in text  # the paper's table is for its own hand
    assert "hand_iter03.xml" in text
    assert report_md.hand_markdown({"iterations": []}) == ""  # the paper hand: no line


# ------------------------------------------------------------------------------ MJCF
def _joint_ranges(m: mujoco.MjModel) -> np.ndarray:
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in NAMES]
    assert min(ids) >= 0
    return m.jnt_range[ids]


def test_hand_mjcf_is_the_users_mjcf_with_the_design_ranges(written, report, tmp_path, monkeypatch):
    out, paths = written
    monkeypatch.chdir(tmp_path)  # loads from any folder
    original = mujoco.MjModel.from_xml_path(str(GRIPPER))
    for it in report["iterations"]:
        path = out / f"hand_iter{it['index']:02d}.xml"
        assert paths[path.name] == path
        m = mujoco.MjModel.from_xml_path(str(path))
        assert (m.nq, m.njnt, m.nbody, m.ngeom, m.nsite) == (
            original.nq,
            original.njnt,
            original.nbody,
            original.ngeom,
            original.nsite,
        )
        lo, hi = np.asarray(it["lower"], np.float64), np.asarray(it["upper"], np.float64)
        rng = _joint_ranges(m)
        locked = hi - lo < 2 * hand.LOCK_EPS
        np.testing.assert_array_equal(rng[~locked, 0], lo[~locked])  # float64, exactly
        np.testing.assert_array_equal(rng[~locked, 1], hi[~locked])
        mid = 0.5 * (lo + hi)[locked]
        np.testing.assert_allclose(rng[locked, 0], mid - hand.LOCK_EPS, rtol=0, atol=1e-15)
        np.testing.assert_allclose(rng[locked, 1], mid + hand.LOCK_EPS, rtol=0, atol=1e-15)
        assert np.all(rng[:, 0] < rng[:, 1])
        assert np.all(m.jnt_limited[1:])
        names = [m.key(k).name for k in range(m.nkey)]
        assert names == ["preshape", mjcf.INIT_KEY]  # the user's keyframe is kept
        key = m.key(mjcf.INIT_KEY).qpos
        adr = [m.jnt_qposadr[m.joint(n).id] for n in NAMES]
        np.testing.assert_array_equal(key[adr], it["init"])
        np.testing.assert_array_equal(key[:7], original.qpos0[:7])
    assert np.any(_joint_ranges(m)[:, 1] - _joint_ranges(m)[:, 0] < 1e-5)  # a locked DOF


def test_hand_mjcf_reads_back_as_the_design(written, report):
    """from_mjcf of hand_iterNN.xml (init from its keyframe) gives the design back; a locked
    DOF far from zero (1.2345678912345) stays locked at its value."""
    out, _ = written
    it = report["iterations"][3]
    # (the made-up design's initial posture has fingers overlapping: self-collision is left
    # out, drop_pairs = every pair, as this reads the ranges and posture only)
    spec = mjcf_hand.HandSpec(
        out / "hand_iter03.xml", close=CLOSE, keyframe=mjcf.INIT_KEY, drop_pairs=[["*", "*"]]
    )
    back = mjcf_hand.check(spec)
    np.testing.assert_allclose(np.asarray(back.lower), it["lower"], atol=1e-6)
    np.testing.assert_allclose(np.asarray(back.upper), it["upper"], atol=1e-6)
    np.testing.assert_allclose(np.asarray(back.init), it["init"], atol=1e-6)
    assert bool(back.locked[1]) and abs(float(back.lower[1]) - 1.2345678912345) < 1e-6


def test_hand_mjcf_mesh_files_resolve_from_anywhere(gripper, tmp_path, monkeypatch):
    """A hand whose meshes are files under a relative meshdir: the written MJCF and the
    reduced hand load from another folder, and still once the hand's own folder has moved
    and the run folder was copied elsewhere (the meshes copied into its assets/, referenced
    relatively); :func:`mjcf.hand_xml` without a folder makes meshdir absolute."""
    src = tmp_path / "hand"
    (src / "meshes").mkdir(parents=True)
    verts = "v -0.02 -0.02 -0.024\nv 0.02 -0.02 -0.024\nv 0.02 0.02 -0.024\nv -0.02 0.02 -0.024\n"
    verts += "v -0.012 -0.012 -0.036\nv 0.012 -0.012 -0.036\nv 0.012 0.012 -0.036\n"
    faces = "f 1 2 3\nf 1 3 4\nf 5 7 6\nf 1 5 6\nf 1 6 2\nf 2 6 7\nf 2 7 3\nf 3 7 4\nf 4 7 5\n"
    faces += "f 4 5 1\n"
    (src / "meshes" / "plate.obj").write_text(verts + faces)
    text = GRIPPER.read_text()
    mesh = '<mesh name="back_plate" file="plate.obj"/>'
    text = re.sub(r'<mesh name="back_plate" vertex="[^"]*"/>', mesh, text)
    text = text.replace('autolimits="true"/>', 'autolimits="true" meshdir="meshes"/>')
    (src / "hand.xml").write_text(text)
    h = hand_model.from_spec(_spec(src / "hand.xml"))
    assert h.dof_names == NAMES
    lo = np.asarray(h.design.lower) + 0.1
    design = hand.design_from_arrays(lo, h.design.upper, lo, names=NAMES)
    out = tmp_path / "elsewhere"
    out.mkdir()
    path = mjcf.write_hand(design, out / "hand_iter01.xml", hand=h)
    sim_files = sim.write_iteration(out, 1, design, h, [], None)
    absolute = mjcf.hand_xml(design, hand=h)
    assert f'meshdir="{(src / "meshes").resolve()}' in absolute
    shutil.move(str(src), str(tmp_path / "moved_later"))  # the hand's folder moved away
    with pytest.raises(ValueError):
        mujoco.MjModel.from_xml_string(absolute)
    copy = tmp_path / "copied_run"
    shutil.copytree(out, copy)
    shutil.rmtree(out)
    monkeypatch.chdir(tmp_path)
    assert (copy / "assets" / "plate.obj").is_file()
    for name in (path.name, *sim_files):
        text = (copy / name).read_text()
        assert 'meshdir="assets' in text and str(tmp_path) not in text, name
        m = mujoco.MjModel.from_xml_path(str(copy / name))
        assert m.nmesh == 1 and m.mesh_vertnum[0] >= 7
    m = mujoco.MjModel.from_xml_path(str(copy / path.name))
    np.testing.assert_allclose(_joint_ranges(m)[:, 0], np.asarray(design.lower), atol=0)


def test_hand_mjcf_of_a_degree_file(tmp_path):
    """A file in degrees: the written MJCF (radians) holds the design's ranges in radians."""
    text = GRIPPER.read_text().replace('angle="radian"', 'angle="degree"')
    text = text.replace('range="-0.3 1.4"', 'range="-17.1887 80.2141"')
    text = text.replace('range="0 1.5"', 'range="0 85.9437"')
    text = text.replace('euler="0 0 2.0943951"', 'euler="0 0 120"')
    text = text.replace('euler="0 0 -2.0943951"', 'euler="0 0 -120"')
    (tmp_path / "deg.xml").write_text(text)
    h = hand_model.from_spec(_spec(tmp_path / "deg.xml"))
    row = {k: np.asarray(getattr(h.design, k), np.float64).tolist() for k in ("lower", "upper")}
    row["lower"][0], row["upper"][0] = 0.2, 0.9
    row["init"] = [0.5, 0.1, 0.1, 0.1, 0.1, 0.1]
    m = mujoco.MjModel.from_xml_string(mjcf.hand_xml(row, hand=h))
    rng = _joint_ranges(m)
    np.testing.assert_array_equal(rng[:, 0], row["lower"])
    np.testing.assert_array_equal(rng[:, 1], row["upper"])
    ref = mujoco.MjModel.from_xml_path(str(tmp_path / "deg.xml"))
    np.testing.assert_allclose(m.body_quat, ref.body_quat, atol=1e-6)  # the same kinematics


def test_hand_mjcf_rejects_a_wrong_length_design(gripper, report):
    row = dict(report["iterations"][0], lower=report["iterations"][0]["lower"][:5])
    with pytest.raises(ValueError, match="lower has shape"):
        mjcf.hand_xml(row, hand=gripper)


def test_moved_hand_file_skips_the_mjcf_with_a_warning(report, tmp_path):
    r = copy.deepcopy(report)
    r["config"]["hand"]["mjcf"] = str(tmp_path / "gone.xml")
    with pytest.warns(UserWarning, match="hand_iterNN.xml not written"):
        paths = rp.write_all(r, tmp_path / "out")
    assert "table3.csv" in paths and "report.md" in paths
    assert not any(n.startswith("hand_iter") for n in paths)


def test_hand_of(report, gripper):
    assert rp.hand_of(report).dof_names == NAMES
    assert rp.hand_of({"config": {}}) is hand_model.paper()
    r = copy.deepcopy(report)
    r["dof_names"] = ["a", "b", "c", "d", "e", "f"]
    with pytest.raises(ValueError, match="report.config.hand: .* has DOFs"):
        rp.hand_of(r)


# ------------------------------------------------------------------------------ analysis
def test_analysis_uses_the_hands_names(report, tmp_path):
    sols = {0: _solutions(0), 2: _solutions(1)}
    written = analysis.write_analysis(report, sols, tmp_path)
    doc = json.loads(Path(written["analysis.json"]).read_text())
    for label in ("original", "final"):
        d = doc["designs"][label]
        assert set(d["pca"]["dof_names"]) <= set(NAMES)
        assert [c["name"] for c in d["compliance"]] == list(NAMES)
    assert "f0_dist" not in doc["designs"]["final"]["pca"]["dof_names"]  # locked in design 2
    assert "f0_prox" in Path(written["compliance.md"]).read_text()
    assert "dof0" not in Path(written["coupling.md"]).read_text()
    with pytest.raises(ValueError, match=r"expected \(n, 6\)"):
        analysis.write_analysis(report, {0: np.zeros((5, 24)), 2: np.zeros((5, 24))}, tmp_path)


# ------------------------------------------------------------------------------ sweep
def test_sweep_demotion_frequency_names_the_hands_dofs(report):
    f = sweep.demotion_frequency([report, report])
    assert f["dofs"] == list(NAMES) and f["n"] == 2
    assert f["iteration_1"] == [0.0, 1.0, 0.0, 0.0, 1.0, 0.0]
    assert f["iteration_2"] == [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    assert f["locked_at_min_complexity"] == [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
    stats = sweep.combination_statistics([report])
    assert stats["first_dofs_demoted"] == {"f0_dist, f2_prox": 1}
    other = copy.deepcopy(report)
    other["dof_names"] = ["a", "b", "c", "d", "e", "f"]
    del other["hand"]
    with pytest.raises(ValueError, match="sweep: report 1 has DOFs"):
        sweep.demotion_frequency([report, other])


# ------------------------------------------------------------------------------ pictures
def test_pose_joints_move_the_closing_joints(gripper):
    d = gripper.design
    lo, hi, q0 = (np.asarray(getattr(d, k), np.float64) for k in ("lower", "upper", "init"))
    np.testing.assert_array_equal(render.pose_joints(d, "closed", gripper), hi)
    np.testing.assert_array_equal(render.pose_joints(d, "open", gripper), lo)
    np.testing.assert_array_equal(render.pose_joints(d, "initial", gripper), q0)
    v = gripper.close_velocity.copy()
    v[1] = 0.0  # a joint that holds still stays at init
    still = dataclasses.replace(gripper, close_velocity=v)
    assert render.pose_joints(d, "closed", still)[1] == q0[1]
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        render.pose_joints(d, np.zeros(24), gripper)


def test_render_model_is_the_hand_with_a_free_wrist(gripper, tmp_path):
    model = render.render_model(gripper.design, gripper, width=64, height=64)
    assert model.nq == 7 + 6 and model.joint("wrist").qposadr[0] == 0
    ids = [model.joint(n).id for n in NAMES]
    np.testing.assert_array_equal(model.jnt_range[ids, 0], np.asarray(gripper.design.lower))
    wrist = np.concatenate([np.eye(3), [[0.01], [0.02], [0.03]]], axis=1)
    assert render.wrist_qpos(wrist, np.zeros(6)).shape == (13,)
    bad = render.Grasp("coffee_cup", wrist, np.zeros(24))
    with pytest.raises(ValueError, match=r"q: expected shape \(6,\)"):
        render.render_grasp(bad, None, tmp_path / "x.png", geometry=gripper)


def test_outputs_write_for_the_gripper(report, gripper, tmp_path):
    """outputs.write end to end: report files, MJCF, analysis and the pictures (matplotlib
    without OpenGL) for a 6-DOF hand."""
    wrist = np.concatenate([np.eye(3), [[0.0], [0.0], [-0.12]]], axis=1)
    state = loop.LoopState(
        solutions={"0": _solutions(0).tolist(), "2": _solutions(1).tolist()},
        grasps={"2": {"coffee_cup": {"q": [0.3] * 6, "wrist": wrist.tolist()}}},
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing skipped but the scenes' keyframes: this run
        warnings.filterwarnings("ignore", "scene_iter.* written without keyframes")  # has no
        outputs.write(report, state, tmp_path)  # grasps files (the loop writes them)
    for name in (
        "report.json",
        "report.md",
        "table3.csv",
        "table3_heatmap.png",
        "hand_iter00.xml",
        "hand_iter03.xml",
        "fig6_final_hand.png",
        "fig7_grasps.png",
        "analysis.json",
        "compliance.md",
        "grasps.json",
    ):
        assert (tmp_path / name).is_file(), name
    it = report["iterations"][2]
    rng = _joint_ranges(mujoco.MjModel.from_xml_path(str(tmp_path / "hand_iter02.xml")))
    np.testing.assert_array_equal(rng[[0, 2, 5]], np.c_[it["lower"], it["upper"]][[0, 2, 5]])


def test_paper_hand_mjcf_is_unchanged_through_its_hand_model():
    """The paper hand's HandModel writes the same hand_iterNN.xml as the paper path."""
    d = hand.paper_hand()
    row = {k: np.asarray(getattr(d, k), np.float64).tolist() for k in ("lower", "upper", "init")}
    row["lower"][2] = row["upper"][2] = row["init"][2] = 1.3
    assert mjcf.hand_xml(row, name="x", hand=hand_model.paper()) == mjcf.hand_xml(row, name="x")


def test_fig7_keeps_an_object_with_no_kept_grasp_as_an_empty_panel(
    report, gripper, tmp_path, monkeypatch
):
    """Fig. 7 gets every object of the minimum-complexity design, in the run's order: one with
    no kept grasp is passed without a grasp (an empty panel, not dropped)."""
    import copy

    rep = copy.deepcopy(report)
    final = rep["minimum_complexity_iteration"]
    rep["iterations"][final]["objects"] = {"bowl": {"n_kept": 0}, "coffee_cup": {"n_kept": 1}}
    wrist = np.concatenate([np.eye(3), [[0.0], [0.0], [-0.12]]], axis=1)
    state = loop.LoopState(
        grasps={str(final): {"coffee_cup": {"q": [0.3] * 6, "wrist": wrist.tolist()}}},
    )
    seen = {}
    monkeypatch.setattr(render, "render_grasps", lambda g, *a, **k: seen.update(g))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outputs.write(rep, state, tmp_path)
    assert list(seen) == ["bowl", "coffee_cup"]
    assert seen["bowl"] == {} and "q" in seen["coffee_cup"]
