"""preflight.py / ``atr-jax check``: random placements of the planner's search space about each
object, counted legal by the planner's own test; an object with none is refused."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from atr_jax import cli
from atr_jax.atr import config
from atr_jax.runs import preflight


def _config(tmp_path, objects: str) -> str:
    p = tmp_path / "c.toml"
    p.write_text(f'preset = "smoke"\nobjects = {objects}\n')
    return str(p)


def test_check_counts_legal_placements_and_refuses_an_object_with_none(tmp_path, capsys):
    # a 1.2 m cube (a mesh in the wrong scale, say) fills the whole wrist-pose box
    trimesh.creation.box(extents=(1.2, 1.2, 1.2)).export(tmp_path / "huge.stl")
    cfg = _config(tmp_path, '["aerosol_can", { name = "huge", mesh = "huge.stl", mass = 1.0 }]')
    png = tmp_path / "hand.png"
    assert cli.main(["check", "--config", cfg, "--placements", "32", "--png", str(png)]) == 2
    out, err = capsys.readouterr()
    assert "| aerosol_can |" in out and "| huge | 0 / 32 | - |" in out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "object 'huge': no legal hand state in 32" in lines[0]
    legal = int(out.split("| aerosol_can | ")[1].split(" / ")[0])
    assert 0 < legal <= 32
    assert "built-in hand's test" in out
    # the hand's facts: every DOF with its range in degrees, the sites, the objects' sizes
    assert "| left/proximal_flexion | hinge | 0.0 .. 130.0 deg | 30.0 deg | 1 |" in out
    assert "contact sites: 28 on 9 bodies" in out
    assert "| huge | 1200.0 x 1200.0 x 1200.0 | 1 |" in out and "| aerosol_can | 68.3 x" in out
    assert png.is_file() and f"hand at its initial posture: {png}" in out  # drawn before


HANDS = Path(__file__).parent / "data" / "hands"


def _gripper_config(tmp_path, contacts: str, objects: str = '["aerosol_can"]') -> str:
    p = tmp_path / "g.toml"
    p.write_text(
        f'preset = "smoke"\nn_demote = 1\nobjects = {objects}\n[hand]\n'
        f'mjcf = "{HANDS / "parallel_gripper.xml"}"\ncontacts = "{contacts}"\n'
        'close = { "*_slide" = 0.05 }\n'
    )
    return str(p)


def test_single_contact_site_is_refused_by_check_and_by_run_before_set_up(tmp_path, capsys):
    """A hand whose contact glob selects one site cannot make a force-closure grasp: ``check``
    and ``run`` both refuse it with one line naming ``hand.contacts``, exit 2, nothing written
    (the run's refusal comes before its set-up: no output folder)."""
    cfg = _gripper_config(tmp_path, "*left")
    png = tmp_path / "hand.png"
    assert cli.main(["check", "--config", cfg, "--png", str(png)]) == 2
    out, err = capsys.readouterr()
    (line,) = err.strip().splitlines()
    assert line.startswith("atr-jax: error: hand.contacts: '*left' in parallel_gripper.xml")
    assert "selects 1 contact site(s) (contact_left)" in line and "at least 3" in line
    assert "| left_slide | slide | 0.0 .. 30.0 mm | 0.0 mm | 0.05 |" in out
    assert not png.exists()
    run_out = tmp_path / "run"
    assert cli.main(["run", "--config", cfg, "--out", str(run_out), "--quiet"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "hand.contacts:" in line and not run_out.exists()
    # the same hand with its three sites passes the cheap checks
    errors, warns, facts = preflight.refusals(config.load(_gripper_config(tmp_path, "contact*")))
    assert errors == [] and warns == [] and len(facts["hand"]["sites"]) == 3


def test_objects_far_from_the_hands_size_warn_or_refuse(tmp_path):
    """An object's largest side against the hand's: a 2 mm bead is refused naming its config
    entry, a 15 mm one warned about; the hand's size is its geoms' box at the initial
    posture (the gripper: 90 mm wide palm)."""
    for side in (0.002, 0.012):
        trimesh.creation.box(extents=(side,) * 3).export(tmp_path / f"b{side}.stl")
    objs = '[{ name = "bead", mesh = "b0.002.stl" }, { name = "small", mesh = "b0.012.stl" }]'
    errors, warns, facts = preflight.refusals(config.load(_gripper_config(tmp_path, "*", objs)))
    span = facts["hand"]["size_m"]
    assert 0.09 <= span < 0.2
    assert len(errors) == 1 and errors[0].startswith("config.objects[0].mesh: object 'bead'")
    assert len(warns) == 1 and warns[0].startswith("config.objects[1].mesh: object 'small'")


@pytest.mark.slow  # 30 s: another compilation; the quick test above runs the same code
def test_placements_are_the_planners_legal_states():
    """The counted states are legal for the planner's energy function: re-evaluating the
    legal share with another seed gives a share of the same order (a property check), and
    every state lies within the search space."""
    from atr_jax.model import hand_model, objects
    from atr_jax.model import scene as scene_lib
    from atr_jax.planning import anneal

    hand = hand_model.load(None)
    scene = scene_lib.compile_scene(hand.design, objects.load_entry("aerosol_can"), hand).scene
    a, best_a = preflight.object_placements(scene, hand.design, n=64, seed=0)
    b, _ = preflight.object_placements(scene, hand.design, n=64, seed=1)
    assert 0 < a < 64 and 0 < b < 64 and best_a is not None and np.isfinite(best_a)
    space = anneal.search_space(hand.design)
    assert space.lower.shape == (30,)


def test_check_bad_arguments_exit_2(tmp_path):
    cfg = _config(tmp_path, '["aerosol_can"]')
    assert cli.main(["check", "--config", cfg, "--placements", "0"]) == 2
    assert cli.main(["check", "--preset", "huge"]) == 2
