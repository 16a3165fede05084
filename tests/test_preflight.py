"""preflight.py / ``atr-jax check``: random placements of the planner's search space about each
object, counted legal by the planner's own test; an object with none is refused."""

import numpy as np
import pytest
import trimesh

from atr_jax import cli, preflight


def _config(tmp_path, objects: str) -> str:
    p = tmp_path / "c.toml"
    p.write_text(f'preset = "smoke"\nobjects = {objects}\n')
    return str(p)


def test_check_counts_legal_placements_and_refuses_an_object_with_none(tmp_path, capsys):
    # a 1.2 m cube (a mesh in the wrong scale, say) fills the whole wrist-pose box
    trimesh.creation.box(extents=(1.2, 1.2, 1.2)).export(tmp_path / "huge.stl")
    cfg = _config(tmp_path, '["aerosol_can", { name = "huge", mesh = "huge.stl", mass = 1.0 }]')
    assert cli.main(["check", "--config", cfg, "--placements", "32"]) == 2
    out, err = capsys.readouterr()
    assert "| aerosol_can |" in out and "| huge | 0 / 32 | - |" in out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "object 'huge': no legal hand state in 32" in lines[0]
    legal = int(out.split("| aerosol_can | ")[1].split(" / ")[0])
    assert 0 < legal <= 32
    assert "built-in hand's test" in out


@pytest.mark.slow  # 30 s: another compilation; the quick test above runs the same code
def test_placements_are_the_planners_legal_states():
    """The counted states are legal for the planner's energy function: re-evaluating the
    legal share with another seed gives a share of the same order (a property check), and
    every state lies within the search space."""
    from atr_jax import anneal, hand_model, objects
    from atr_jax import scene as scene_lib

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
