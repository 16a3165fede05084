"""Tests for a run's report files: schema validation (atr_jax.reports.report), Table III (table3), the
paper comparison (paper), report.md (report_md), figures and MJCF (mjcf).

The synthetic report is the paper's own Table III (rows Original..7) turned into designs:
Original = Table I; a demoted DOF gets its level's Table II range (4 -> 90 deg, 3 -> 60,
2 -> 30, 1 -> locked) centred on the middle of its Table I bounds. The 4th demotions of
iterations 3 and 4 (not visible as level changes) are taken to be the left and right
abductions (180 -> 90 deg, level 4 -> 4): with them the minimum-complexity design's aggregate
range is 1110 deg = 19.37 rad, close to the paper's 19.39 rad.
"""

import copy
import csv
import io
import json
import re

import mujoco
import numpy as np
import pytest

from atr_jax.atr import checkpoint
from atr_jax.atr.demotion import levels_from_range
from atr_jax.model.hand import DOF_NAMES, paper_hand
from atr_jax.reports import figures, mjcf, paper, report_md, table3
from atr_jax.reports import report as rp

D = np.deg2rad
LEVEL_RANGE = {1: 0.0, 2: D(30.0), 3: D(60.0), 4: D(90.0)}
HIDDEN_DEMOTIONS = {3: [0], 4: [12]}  # left / right abduction, level 4 -> 4
PAPER_ROWS = [levels for label, levels in paper.PAPER["table3"] if label != "Final"]


def synthetic_report(metrics=None):
    """Paper Table III rows as a report; ``metrics`` overrides per-iteration metric values."""
    base = paper_hand()
    bl, bu = np.asarray(base.bound_lower, np.float64), np.asarray(base.bound_upper, np.float64)
    lo, hi, q0 = (np.asarray(getattr(base, k), np.float64) for k in ("lower", "upper", "init"))
    iterations = []
    for i, levels in enumerate(PAPER_ROWS):
        if i == 0:
            demoted = []
        else:
            changed = [k for k in range(24) if levels[k] != PAPER_ROWS[i - 1][k]]
            demoted = sorted(changed + HIDDEN_DEMOTIONS.get(i, []))
            for k in demoted:
                r = min(LEVEL_RANGE[levels[k]], bu[k] - bl[k])
                mid = 0.5 * (bl[k] + bu[k])
                lo[k], hi[k], q0[k] = mid - r / 2, mid + r / 2, mid
        rng = hi - lo
        iterations.append(
            {
                "index": i,
                "levels": [int(v) for v in levels],
                "lower": lo.tolist(),
                "upper": hi.tolist(),
                "init": q0.tolist(),
                "aggregate_range_rad": float(rng.sum()),
                "active_dofs": int(np.sum(rng > 1e-4)),
                "mean_energy": 10.0 + 0.2 * i,
                "quality_fraction": 0.9 - 0.03 * i,
                "planning_seconds": 100.0 - 10.0 * i,
                "median_steps_to_threshold": None if i == 7 else 5000.0 - 100 * i,
                "n_planned": 800,
                "n_force_closure": 700 - i,
                "demoted": demoted,
            }
        )
        iterations[-1].update((metrics or {}).get(i, {}))
    return {
        "config": {"energy_threshold": 15.0, "min_fraction": 0.6, "n_demote": 4},
        "iterations": iterations,
        "minimum_complexity_iteration": 6,
        "stopped_because": "quality fraction 0.57 < 0.6",
        "device": "cpu (test)",
        "jax_version": "0.0-test",
        "seconds_total": 123.4,
    }


@pytest.fixture(scope="module")
def report():
    return synthetic_report()


@pytest.fixture(scope="module")
def written(report, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return out, rp.write_all(report, out)


# ------------------------------------------------------------------------------ synthetic data
def test_synthetic_report_matches_paper(report):
    """The builder reproduces the paper's levels, eliminations and min-complexity range."""
    for it, levels in zip(report["iterations"], PAPER_ROWS, strict=True):
        rng = np.asarray(it["upper"]) - np.asarray(it["lower"])
        assert np.asarray(levels_from_range(rng)).tolist() == list(levels)
    assert table3.elimination_iterations(report) == paper.PAPER["elimination_iterations"]
    s = paper.summary(report)
    assert s["dofs_removed"] == paper.PAPER["dofs_removed"]
    assert s["active_dofs_original"] == paper.PAPER["active_dofs_original"]
    assert abs(s["aggregate_range_min_complexity_rad"] - D(1110.0)) < 1e-5  # float32 Table I
    assert abs(s["aggregate_range_min_complexity_rad"] - 19.39) < 0.05


def test_paper_constant():
    p = paper.PAPER
    assert p["iterations_run"] == 7 and p["min_complexity_iteration"] == 6
    assert p["dofs_removed"] == 5
    assert (p["aggregate_range_original_rad"], p["aggregate_range_min_complexity_rad"]) == (
        44.87,
        19.39,
    )
    assert p["energy_change_rel"] == 0.11 and p["planning_time_change_rel"] == -0.82
    assert p["quality_change_pct"] == -12.0
    labels = [label for label, _ in p["table3"]]
    assert labels == ["Original", "1", "2", "3", "4", "5", "6*", "7", "Final"]
    assert all(len(v) == 24 and set(v) <= {1, 2, 3, 4} for _, v in p["table3"])
    assert p["table3"][0][1] == (4,) * 6 + (1,) + (4,) * 17
    assert p["table3"][-1][1] == p["table3"][-2][1]  # Final == 7
    # Table III row 6*: 6 locked DOFs (middle abduction, 4 distal twists, left prox. flexion).
    assert sum(v == 1 for v in p["table3"][6][1]) == 6


# ------------------------------------------------------------------------------ validation
def test_validate_accepts(report):
    rp.validate_report(report)
    rp.validate_report(json.loads(json.dumps(report)))
    arrays = copy.deepcopy(report)  # numpy fields and scalars are accepted too
    arrays["iterations"][1]["lower"] = np.asarray(arrays["iterations"][1]["lower"])
    arrays["iterations"][1]["active_dofs"] = np.int64(arrays["iterations"][1]["active_dofs"])
    arrays["iterations"][1]["mean_energy"] = np.float32(11.0)
    rp.validate_report(arrays)


def _set(path, value):
    def mutate(r):
        obj = r
        for key in path[:-1]:
            obj = obj[key]
        if value is KeyError:
            del obj[path[-1]]
        else:
            obj[path[-1]] = value(obj[path[-1]]) if callable(value) else value

    return mutate


LEVELS_23 = "report.iterations[2].levels: expected 24 entries, got 23"
BROKEN = [
    (_set(("iterations", 2, "levels"), lambda v: v[:23]), LEVELS_23),
    (_set(("iterations", 1, "levels", 3), 5), "report.iterations[1].levels[3]"),
    (_set(("iterations", 1, "levels", 3), 2.0), "report.iterations[1].levels[3]"),
    (_set(("iterations", 4, "upper"), "abc"), "report.iterations[4].upper"),
    (_set(("iterations", 3, "lower", 7), float("nan")), "report.iterations[3].lower[7]"),
    (_set(("iterations", 3, "init", 2), 9.0), "report.iterations[3].init[2]"),
    (_set(("iterations", 5, "lower", 20), 9.0), "report.iterations[5].lower[20]"),
    (_set(("iterations", 2, "index"), 3), "report.iterations[2].index"),
    (_set(("iterations", 2, "quality_fraction"), 1.5), "report.iterations[2].quality_fraction"),
    (_set(("iterations", 2, "active_dofs"), True), "report.iterations[2].active_dofs"),
    (_set(("iterations", 2, "planning_seconds"), None), "report.iterations[2].planning_seconds"),
    (_set(("iterations", 6, "n_force_closure"), 801), "report.iterations[6].n_force_closure"),
    (_set(("iterations", 1, "demoted"), lambda v: v + [24]), "report.iterations[1].demoted[4]"),
    (_set(("iterations", 1, "demoted"), [1, 1]), "report.iterations[1].demoted"),
    (_set(("iterations", 0, "demoted"), [3]), "report.iterations[0].demoted"),
    (_set(("iterations", 2, "median_steps_to_threshold"), "x"), "report.iterations[2].median_"),
    (_set(("iterations", 3, "mean_energy"), KeyError), "report.iterations[3].mean_energy: missing"),
    (_set(("iterations",), []), "report.iterations"),
    (_set(("minimum_complexity_iteration",), 8), "report.minimum_complexity_iteration"),
    (_set(("device",), KeyError), "report.device: missing"),
    (_set(("jax_version",), 0.4), "report.jax_version"),
    (_set(("config",), None), "report.config"),
    (_set(("seconds_total",), -1.0), "report.seconds_total"),
]  # fmt: skip


@pytest.mark.parametrize(("mutate", "field"), BROKEN, ids=[b[1] for b in BROKEN])
def test_validate_rejects(report, mutate, field):
    bad = copy.deepcopy(report)
    mutate(bad)
    with pytest.raises(ValueError, match="^" + re.escape(field)):
        rp.validate_report(bad)


def test_validate_allows_nonfinite_energy_and_extra_keys(report):
    r = copy.deepcopy(report)
    r["iterations"][7]["mean_energy"] = float("nan")
    r["iterations"][7]["extra"] = 1
    r["extra"] = "ok"
    rp.validate_report(r)


# ------------------------------------------------------------------------------ Table III
def _md_rows(text):
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[1:]]  # skip header


def _demoted_sets(report):
    return [set(it["demoted"]) for it in report["iterations"]]


def test_table3_rows(report):
    rows = table3.rows(report)
    assert [r.label for r in rows] == ["Original", "1", "2", "3", "4", "5", "6*", "7"]
    assert [r.min_complexity for r in rows] == [i == 6 for i in range(8)]
    for r, demoted in zip(rows, _demoted_sets(report), strict=True):
        assert {k for k in range(24) if r.demoted[k]} == demoted


def test_table3_md_and_csv(written, report):
    out, _ = written
    md_rows = _md_rows((out / "table3.md").read_text())
    with open(out / "table3.csv", newline="") as f:
        csv_rows = list(csv.reader(f))
    assert csv_rows[0] == ["iteration", *DOF_NAMES]
    csv_rows = csv_rows[1:]
    assert len(md_rows) == len(csv_rows) == 8
    # First row = the paper's Original row: all 4, middle abduction 1, nothing marked.
    assert md_rows[0] == ["Original", *map(str, paper.PAPER["table3"][0][1])]
    assert csv_rows[0] == md_rows[0]
    assert md_rows[6][0] == csv_rows[6][0] == "6*"
    for i, demoted in enumerate(_demoted_sets(report)):
        bold = {k for k, c in enumerate(md_rows[i][1:]) if c.startswith("**")}
        star = {k for k, c in enumerate(csv_rows[i][1:]) if c.endswith("*")}
        assert bold == star == demoted, i
        plain = [int(c.strip("*")) for c in csv_rows[i][1:]]
        assert plain == [int(c.strip("*")) for c in md_rows[i][1:]] == list(PAPER_ROWS[i])
    # The left abduction's hidden 4 -> 4 demotion of iteration 3 is marked though unchanged.
    assert csv_rows[3][1] == "4*" and md_rows[3][1] == "**4**"


def test_print_table3(report):
    buf = io.StringIO()
    table3.print_table(report, file=buf)
    lines = buf.getvalue().splitlines()
    assert any(ln.startswith("Original ") for ln in lines)
    row6 = next(ln for ln in lines if ln.startswith("6*"))
    expected = "4 2 1* 4 3 1  1 2 3 4 2 1  4 2 2* 4 3* 1  4 2 3 4 3* 1".split()
    assert row6.split()[1:] == expected


# ------------------------------------------------------------------------------ summary
def test_summary_hand_made_metrics():
    metrics = {
        0: {"mean_energy": 10.0, "quality_fraction": 0.8, "planning_seconds": 100.0},
        6: {"mean_energy": 11.1, "quality_fraction": 0.7, "planning_seconds": 18.0},
    }
    r = synthetic_report(metrics)
    s = paper.summary(r)
    assert s["iterations_run"] == 7
    assert s["min_complexity_iteration"] == 6
    assert (s["active_dofs_original"], s["active_dofs_min_complexity"]) == (23, 18)
    assert s["dofs_removed"] == 5
    assert s["aggregate_range_original_rad"] == r["iterations"][0]["aggregate_range_rad"]
    assert s["aggregate_range_min_complexity_rad"] == r["iterations"][6]["aggregate_range_rad"]
    assert s["energy_change_rel"] == pytest.approx(0.11)
    assert s["quality_change_pp"] == pytest.approx(-10.0)
    assert s["quality_change_rel"] == pytest.approx(-0.125)
    assert s["planning_time_change_rel"] == pytest.approx(-0.82)
    assert s["elimination_iterations"] == (2, 6)
    # Undefined relative changes are None, and the comparison table still renders.
    r0 = synthetic_report({0: {"planning_seconds": 0.0, "quality_fraction": 0.0}})
    s0 = paper.summary(r0)
    assert s0["planning_time_change_rel"] is None and s0["quality_change_rel"] is None
    assert "n/a" in paper.comparison_markdown(r0)


# ------------------------------------------------------------------------------ files
def test_write_all_files(written, report):
    out, paths = written
    expected = {
        "table3.csv",
        "table3.md",
        "fig8_planning.png",
        "fig9_energy_quality.png",
        "table3_heatmap.png",
        "report.md",
        "report.json",
        *(f"hand_iter{i:02d}.xml" for i in range(8)),
    }
    assert set(paths) == expected
    assert {p.name for p in out.iterdir()} == expected  # no temp files left behind
    assert json.loads((out / "report.json").read_text()) == report
    md = (out / "report.md").read_text()
    for needle in ("cpu (test)", "0.0-test", "123.4 s", "quality fraction 0.57 < 0.6",
                   "fig8_planning.png", "fig9_energy_quality.png", "table3_heatmap.png",
                   "44.87 -> 19.39", "| DOFs removed | 5 | 5 |"):  # fmt: skip
        assert needle in md, needle


FIGURES = ["fig8_planning.png", "fig9_energy_quality.png", "table3_heatmap.png"]


@pytest.mark.parametrize("name", FIGURES)
def test_figures_not_blank(written, name):
    import matplotlib.image

    img = matplotlib.image.imread(written[0] / name)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    rgb = img[..., :3].reshape(-1, 3)
    assert rgb.var(axis=0).sum() > 1e-3
    packed = np.round(rgb * 255).astype(np.int64) @ np.array([65536, 256, 1])
    assert len(np.unique(packed)) > 10  # not one or two colours


def test_hand_mjcf_loads_with_design_ranges(written, report):
    out, _ = written
    for it in report["iterations"]:
        m = mujoco.MjModel.from_xml_path(str(out / f"hand_iter{it['index']:02d}.xml"))
        assert m.nq == 31 and m.njnt == 25
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in DOF_NAMES]
        rng = m.jnt_range[ids]
        np.testing.assert_allclose(rng[:, 0], it["lower"], atol=1e-5)
        np.testing.assert_allclose(rng[:, 1], it["upper"], atol=1e-5)
        assert np.all(rng[:, 0] < rng[:, 1])
        np.testing.assert_allclose(m.key_qpos[0, 7:], it["init"], atol=1e-5)


def test_hand_mjcf_locked_dof_far_from_zero(tmp_path):
    """MjSpec.to_xml prints 6 digits: a DOF locked at 2.123456 must still load (range[0] <
    range[1]); a report row and its HandDesign both work."""
    base = paper_hand()
    it = {k: np.asarray(getattr(base, k), np.float64).tolist() for k in ("lower", "upper", "init")}
    for k in (2, 4):
        it["lower"][k] = it["upper"][k] = it["init"][k] = 2.123456789
    for src, name in ((it, "a.xml"), (checkpoint.design_at(it), "b.xml")):
        m = mujoco.MjModel.from_xml_path(str(mjcf.write_hand(src, tmp_path / name)))
        assert m.jnt_range[3, 0] < 2.123456789 < m.jnt_range[3, 1]
        assert m.jnt_range[3, 1] - m.jnt_range[3, 0] < 1e-5


def test_write_all_validates_after_saving_json(report, tmp_path):
    bad = copy.deepcopy(report)
    bad["iterations"][2]["levels"] = bad["iterations"][2]["levels"][:23]
    with pytest.raises(ValueError, match=re.escape("report.iterations[2].levels")):
        rp.write_all(bad, tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_atomic_write_failure_leaves_nothing(tmp_path, monkeypatch):
    def boom(src, dst):
        raise OSError("disk full")

    from atr_jax.util import fileio

    monkeypatch.setattr(fileio.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        fileio.atomic_write(tmp_path / "x.txt", "data")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------ stage times
def _with_stage_times(report):
    """A copy of ``report`` whose rows hold per-object stage timings and iteration seconds."""
    r = json.loads(json.dumps(report))
    for i, it in enumerate(r["iterations"]):
        it["seconds"] = 10.0 + i
        it["objects"] = {
            "a": {"timings": {"plan": 2.0 + i, "grasp": 0.5, "rank": 0.125}},
            "b": {"timings": {"plan": 3.0, "grasp": 0.25, "rank": 0.125}},
        }
    r["setup_seconds"] = 47.5
    return r


def test_stage_seconds_sum_the_objects(report):
    r = _with_stage_times(report)
    st = report_md.stage_seconds(r["iterations"][3])
    assert st == {"plan": 8.0, "grasp": 0.75, "rank": 0.25, "total": 13.0}
    # Rows without timings (older reports) give None, and the table still renders.
    assert report_md.stage_seconds(report["iterations"][0]) == dict.fromkeys(
        ("plan", "grasp", "rank", "total")
    )
    assert "| Original | - | - | - | - |" in report_md.stage_seconds_markdown(report)


def test_report_md_has_stage_table(report, tmp_path):
    r = _with_stage_times(report)
    rp.validate_report(r)
    md = report_md.write(r, tmp_path).read_text()
    assert "## Wall time per stage (s)" in md
    assert "set-up: 47.5 s" in md
    n = len(r["iterations"])
    plan = sum(2.0 + i + 3.0 for i in range(n))
    total = sum(10.0 + i for i in range(n))
    assert f"| all | {plan:.2f} | {0.75 * n:.2f} | {0.25 * n:.2f} | {total:.2f} |" in md
    bad = dict(r, setup_seconds=-1.0)
    with pytest.raises(ValueError, match="report.setup_seconds"):
        rp.validate_report(bad)


def test_stage_table_names_each_rows_device(report, tmp_path):
    r = _with_stage_times(report)
    n = len(r["iterations"])
    for i, it in enumerate(r["iterations"]):
        it["device"] = "gpu:NVIDIA H100 80GB HBM3 x1" if i < n - 1 else "cpu:cpu x1"
    rp.validate_report(r)
    md = report_md.stage_seconds_markdown(r)
    assert md.splitlines()[0].endswith("| device |")
    body = md.splitlines()[2:-1]
    assert sum(line.endswith("| gpu:NVIDIA H100 80GB HBM3 x1 |") for line in body) == n - 1
    assert body[-1].endswith("| cpu:cpu x1 |")
    assert "device" not in report_md.stage_seconds_markdown(report).splitlines()[0]  # none recorded
    r["iterations"][1]["device"] = 3
    with pytest.raises(ValueError, match=r"report.iterations\[1\].device: expected a str"):
        rp.validate_report(r)


def test_stage_table_shows_draws_per_iteration_where_recorded(report):
    r = _with_stage_times(report)
    assert "draws" not in report_md.stage_seconds_markdown(r).splitlines()[0]  # none recorded
    r["iterations"][1]["draws_per_iteration"] = {"mean": 1.25, "max": 2.5}
    rp.validate_report(r)
    md = report_md.stage_seconds_markdown(r).splitlines()
    assert md[0].endswith("| whole iteration | draws / iteration (mean, max) |")
    assert md[3].endswith("| 1.25, 2.50 |") and md[2].endswith("| not recorded |")
    assert all(line.count("|") == md[0].count("|") for line in md)
    for bad, match in (
        ({"mean": 1.5}, r"draws_per_iteration.max: missing"),
        ({"mean": 0.5, "max": 2.0}, r"draws_per_iteration.mean: expected a number >= 1.0, got 0.5"),
        ({"mean": 3.0, "max": 2.0}, r"draws_per_iteration: mean 3.0 > max 2.0"),
        (7, r"draws_per_iteration: expected a dict"),
    ):
        r["iterations"][1]["draws_per_iteration"] = bad
        with pytest.raises(ValueError, match=r"report.iterations\[1\]." + match):
            rp.validate_report(r)


def test_report_devices_names_each_stretch_of_a_resumed_run():
    from atr_jax.runs.driver import report_devices

    rows = [{"index": i, "device": d} for i, d in enumerate(["gpu:H100 x1"] * 3 + ["cpu:cpu x1"])]
    assert report_devices(rows[:3], "gpu:H100 x1") == "gpu:H100 x1"
    assert report_devices([], "cpu:cpu x1") == "cpu:cpu x1"
    assert (
        report_devices(rows, "cpu:cpu x1")
        == "gpu:H100 x1 (iterations 0-2); cpu:cpu x1 (iteration 3)"
    )
    old = [{"index": 0}, {"index": 1, "device": "cpu:cpu x1"}]  # a row from before provenance
    assert (
        report_devices(old, "cpu:cpu x1") == "not recorded (iteration 0); cpu:cpu x1 (iteration 1)"
    )


# ------------------------------------------------------------------------------ planning time
def _with_planning_to_threshold(r, seconds):
    r = copy.deepcopy(r)
    for it, s in zip(r["iterations"], seconds, strict=True):
        it["planning_seconds_to_threshold"] = s
        it["mean_steps_to_threshold"] = 1000.0 * s
        it["reached_threshold_fraction"] = 0.5
        it["budget"] = {
            "legal_iterations": 2000,
            "mean_legal_iterations": 2000.0,
            "mean_iterations": 2400.0,
            "mean_draws": 6000.0,
            "n_capped": 0,
        }
    return r


def test_planning_time_as_survival_statistics_with_wall_time_beside(report, tmp_path):
    r = _with_planning_to_threshold(report, [10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 1.8, 1.0])
    for it, (med, share) in zip(
        r["iterations"], [(1000.0, 0.9)] * 6 + [(180.0, 0.8), (None, 0.4)], strict=True
    ):
        it["survival"] = {
            "n_chains": 10,
            "reached_share": share,
            "median_steps": med,
            "restricted_mean_steps": 1500.0,
            "horizon": 2000.0,
            "censored_mean_steps": 1600.0,
            "median_steps_reached": 500.0 if med is None else med / 2,
            "draws_per_legal_iteration": 3.0 if med != 180.0 else 2.4,
        }
        it["machine"] = "cpu:cpu x1 (CPU A)"
        it["reached_threshold_fraction"] = share
    rp.validate_report(r)
    s = paper.summary(r)
    assert s["median_steps_change_rel"] == pytest.approx(-0.82)  # 1000 -> 180 at iteration 6
    assert s["draws_per_legal_iteration_change_rel"] == pytest.approx(-0.2)
    assert s["planning_wall_time_change_rel"] == pytest.approx((40.0 - 100.0) / 100.0)
    assert s["same_machine"] is True
    table = paper.comparison_markdown(r)
    assert "all chains (Kaplan-Meier) | -82.0 % (planning time) | 1000 -> 180 (-82.0 %) |" in table
    assert "chains that reach it | - | 500 -> 90 (-82.0 %) |" in table
    assert "per legal iteration | - | 3.00 -> 2.40 (-20.0 %) |" in table
    assert "chains that reach the threshold | - | 90.0 % -> 80.0 % |" in table
    assert "(censored) | - | -82.0 % |" in table  # mean_steps_to_threshold 10000 -> 1800
    assert "planning wall time change (the fixed budget) | not reported | -60.0 % |" in table
    md = report_md.write(r, tmp_path).read_text()
    assert "| median steps, all (KM) |" in md and "| 180 | 90 | 1500 | 2.40 | 1800 |" in md
    assert "> budget (under half reach)" in md  # the last row: 40 % reach
    assert "2000 / 2400" in md  # legal / all iterations
    # rows planned on different machines: the seconds are flagged as not comparable
    r["iterations"][6]["machine"] = "cpu:cpu x1 (CPU B)"
    assert "NOT comparable" in paper.comparison_markdown(r)
    assert "planned on different machines" in report_md.write(r, tmp_path).read_text()
    # an older report (no survival entry): what it has, labelled
    old = paper.comparison_markdown(report)
    assert "machines not recorded per row" in old


BROKEN_BUDGET = [
    (("budget",), "x", "budget: expected a dict"),
    (("budget", "mean_draws"), KeyError, "budget.mean_draws: missing"),
    (("budget", "mean_iterations"), 1.0, "budget: mean_legal_iterations > mean_iterations"),
    (("budget", "legal_iterations"), 10, "budget: mean_legal_iterations > legal_iterations"),
    (("budget", "n_capped"), -1, "budget.n_capped"),
    (("planning_seconds_to_threshold",), -1.0, "planning_seconds_to_threshold"),
    (("reached_threshold_fraction",), 1.5, "reached_threshold_fraction"),
    (("mean_steps_to_threshold",), float("nan"), "mean_steps_to_threshold"),
]


@pytest.mark.parametrize(
    ("path", "value", "field"), BROKEN_BUDGET, ids=[b[2] for b in BROKEN_BUDGET]
)
def test_validate_rejects_bad_planning_fields(report, path, value, field):
    bad = _with_planning_to_threshold(report, [1.0] * 8)
    _set(("iterations", 3, *path), value)(bad)
    with pytest.raises(ValueError, match="^" + re.escape(f"report.iterations[3].{field}")):
        rp.validate_report(bad)


def test_report_md_names_the_provenance(report, tmp_path):
    from atr_jax.util import provenance

    r = copy.deepcopy(report)
    r["provenance"] = provenance.provenance()
    md = report_md.write(r, tmp_path).read_text()
    v = r["provenance"]["versions"]
    assert f"jax {v['jax']}" in md and f"mujoco {v['mujoco']}" in md and f"numpy {v['numpy']}" in md
    assert r["provenance"]["cpu_model"] in md
    assert "provenance: not recorded" in report_md.write(report, tmp_path).read_text()


def _with_hold(report):
    """The synthetic report with a hold-check entry on every row (atr_jax.grasp.hold.check_design)."""
    r = copy.deepcopy(report)
    r["config"]["objects"] = ["can", "cup"]
    for i, it in enumerate(r["iterations"]):
        it["hold"] = {
            "hold_fraction": (10 - i) / 20,
            "n_kept": 20,
            "n_hold": 10 - i,
            "objects": {
                "can": {"n_kept": 10, "n_hold": 10 - i, "hold_fraction": (10 - i) / 10,
                        "n_checked": 20, "holds": [k < 10 - i for k in range(10)]},
                "cup": {"n_kept": 10, "n_hold": 0, "hold_fraction": 0.0, "n_checked": 15,
                        "holds": [False] * 10},
            },
            "epsilon_vs_hold": {"fc_holds": 10 - i, "fc_fails": 10 + i, "no_fc_holds": 1,
                                "no_fc_fails": 14},
            "seconds": 3.0,
        }  # fmt: skip
    return r


def test_hold_section_and_fig9(report, tmp_path):
    r = _with_hold(report)
    rp.validate_report(r)
    md = report_md.write(r, tmp_path).read_text()
    assert "## Physics check: does the grasp hold?" in md and "simulator: MJX" in md
    assert "| Original | 20 | 50.0 | 10/10 | 0/10 | 3.0 |" in md
    n = len(r["iterations"])
    fc_holds = sum(10 - i for i in range(n))
    assert f"| epsilon > 0 | {fc_holds} | {sum(10 + i for i in range(n))} |" in md
    assert f"| epsilon <= 0 | {n} | {14 * n} |" in md
    assert "moves < 2 cm and turns\n< 30 deg" in md  # the defaults, for a config without them
    # the limits of the run's hold settings: nested, or the flat keys of older versions
    for cfg in ({"hold": {"max_displacement": 0.05, "max_rotation_deg": 15.0}},
                {"hold_max_displacement": 0.05, "hold_max_rotation_deg": 15.0}):  # fmt: skip
        r2 = copy.deepcopy(r)
        r2["config"].update(cfg)
        assert "moves < 5 cm and turns\n< 15 deg" in report_md.hold_markdown(r2), cfg
    figures.plot_fig9(r, tmp_path / "fig9.png")
    assert (tmp_path / "fig9.png").stat().st_size > 1000
    assert "Physics check" not in report_md.write(report, tmp_path).read_text()
    bad = copy.deepcopy(r)
    bad["iterations"][2]["hold"]["n_hold"] = 21
    with pytest.raises(ValueError, match=r"report.iterations\[2\].hold.n_hold"):
        rp.validate_report(bad)
    bad = copy.deepcopy(r)
    del bad["iterations"][0]["hold"]["epsilon_vs_hold"]["fc_fails"]
    with pytest.raises(ValueError, match=r"report.iterations\[0\].hold.epsilon_vs_hold.fc_fails"):
        rp.validate_report(bad)


def test_report_md_flags_an_object_with_no_kept_grasp_in_words(tmp_path):
    """An object with no kept grasp in the minimum-complexity design is named in report.md's
    own section (with whether any design kept one); a run where every object has one has no
    such section."""
    per = {"bowl": {"n_kept": 3, "n_force_closure": 5}, "ring": {"n_kept": 0, "n_force_closure": 0}}
    earlier = {"bowl": {"n_kept": 2}, "ring": {"n_kept": 1}}
    r = synthetic_report({i: {"objects": earlier if i == 2 else per} for i in range(8)})
    md = report_md.no_grasp_markdown(r)
    assert "## Objects with no kept grasp" in md and "**ring: no kept grasp**" in md
    assert "iteration 6: 0 force-closure grasps" in md and "design(s) 2 only" in md
    assert "bowl" not in md
    text = report_md.write(r, tmp_path).read_text()
    assert "**ring: no kept grasp**" in text
    every = synthetic_report({i: {"objects": {"bowl": per["bowl"]}} for i in range(8)})
    assert report_md.no_grasp_markdown(every) == ""
