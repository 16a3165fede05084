"""variants.py: the first demotion under modelling variants, on the committed H100 runs."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import extracted_runs

from atr_jax import cli
from atr_jax.atr import checkpoint, variants

ROOT = Path(__file__).resolve().parents[1]
ARCHIVE = ROOT / "docs" / "variants" / "h100_original_5seeds.tgz"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return extracted_runs(tmp_path_factory, ARCHIVE, "orig/*seed=*", 5)


def test_statistics_against_numpy(runs):
    saved = checkpoint.load(runs[0] / "checkpoint.json")
    kept = np.asarray(saved["state"]["solutions"]["0"], np.float64)
    row = saved["state"]["rows"][0]
    lo, hi = np.asarray(row["lower"]), np.asarray(row["upper"])
    one = variants.original_design(runs[0])
    g = one["variants"]["grasp/range"]
    np.testing.assert_allclose(g["sigma_deg"], np.degrees(kept.std(axis=0)), atol=1e-9)
    tol = np.radians(variants.LIMIT_DEG)
    want = np.mean((kept - lo <= tol) | (hi - kept <= tol), axis=0)
    np.testing.assert_allclose(g["at_limit"], want)
    rng = hi - lo
    movable = rng > 1e-6
    util = np.asarray(g["utility"])
    np.testing.assert_allclose(util[movable], kept.std(axis=0)[movable] / rng[movable], rtol=1e-5)
    # the demoted DOFs are the n_demote lowest utilities (the step's own choice)
    assert sorted(g["demoted"]) == sorted(np.argsort(util)[:4].tolist())
    assert [g["rank"][i] for i in np.argsort(util)] == list(range(len(util)))
    assert one["locked"] == [6]  # the middle finger's abduction (Table I)


def test_no_variant_puts_base_rotations_first(runs, tmp_path, capsys):
    s = variants.study(runs)
    assert set(s["pooled"]) == {"grasp/range", "grasp/spread", "preshape/range", "preshape/spread"}
    for p in s["pooled"].values():
        t = p["types"]
        assert t["base_rotation"]["first_demoted"] == 0
        assert t["distal_twist"]["first_demoted"] + t["distal_flexion"]["first_demoted"] == 4
        assert t["base_rotation"]["rank"] > 17
    assert cli.main(["variants", *map(str, runs), "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "variants.json").read_text())
    assert doc["pooled"]["grasp/range"]["n_runs"] == 5
    assert "### solution = preshape, utility = spread" in (tmp_path / "variants.md").read_text()


def test_cli_refuses_a_folder_without_checkpoint(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["variants", str(tmp_path), "--out", str(out)]) == 2
    assert "no checkpoint.json" in capsys.readouterr().err
    assert not out.exists()


def test_base_rotation_variants_change_only_those_axes(tmp_path):
    import importlib.util

    import mujoco

    from atr_jax.atr import config
    from atr_jax.model import hand
    from atr_jax.reports import mjcf

    spec = importlib.util.spec_from_file_location(
        "make_base_rotation", ROOT / "examples" / "base_rotation" / "make.py"
    )
    make = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make)
    make.write(tmp_path)
    ref_path = tmp_path / "builtin.xml"
    ref_path.write_text(mjcf.hand_xml(hand.paper_hand()))
    ref = mujoco.MjModel.from_xml_path(str(ref_path))
    base = [ref.joint(n).id for n in hand.DOF_NAMES if n.endswith("/base_rotation")]
    for axis, vec in (("normal", (0, 0, 1)), ("radial", (1, 0, 0)), ("tangential", (0, 1, 0))):
        m = mujoco.MjModel.from_xml_path(str(tmp_path / f"paper_{axis}.xml"))
        assert m.njnt == ref.njnt and m.nsite == ref.nsite
        others = [j for j in range(m.njnt) if j not in base]
        np.testing.assert_array_equal(m.jnt_axis[others], ref.jnt_axis[others])
        np.testing.assert_array_equal(m.jnt_axis[base], np.tile(vec, (4, 1)))
        np.testing.assert_array_equal(m.body_pos, ref.body_pos)
        np.testing.assert_array_equal(m.jnt_range, ref.jnt_range)
        cfg = config.load(tmp_path / f"base_{axis}.toml")  # the config reads the hand back
        assert cfg.preset == "paper" and cfg.max_iterations == 0
        assert cfg.hand_design().names == hand.DOF_NAMES
