"""Committed assets (assets/): fresh, loadable, and reproducible into a temporary directory."""

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from atr_jax.model import assets, hand, objects

REPO_ASSETS = Path(__file__).resolve().parents[1] / "assets"


def test_committed_assets_are_not_stale():
    assert assets.check_assets(REPO_ASSETS) == []


def test_hand_xml_loads_with_paper_joint_ranges():
    m = mujoco.MjModel.from_xml_path(str(REPO_ASSETS / assets.HAND_XML))
    assert m.nq == 31
    assert m.nsite == 28
    ref = hand.hand_model(hand.paper_hand())
    np.testing.assert_allclose(m.jnt_range, ref.jnt_range, atol=assets.JOINT_RANGE_TOL)
    assert [m.joint(i).name for i in range(1, m.njnt)] == list(hand.DOF_NAMES)


@pytest.mark.parametrize("name", objects.NAMES)
def test_object_stls_load_watertight(name):
    mesh = trimesh.load(REPO_ASSETS / "objects" / f"{name}.stl")
    assert mesh.is_watertight
    obj = objects.load(name)
    np.testing.assert_allclose(mesh.bounds, obj.mesh.bounds, atol=1e-6)  # metres, float32 STL
    for k in range(len(obj.obstacles)):
        obstacle = trimesh.load(REPO_ASSETS / "objects" / f"{name}_obstacle{k}.stl")
        assert obstacle.is_watertight


def test_regenerate_matches_committed_manifest(tmp_path):
    manifest = assets.write_assets(tmp_path)
    committed = json.loads((REPO_ASSETS / assets.MANIFEST).read_text())
    assert set(manifest["files"]) == set(committed["files"])
    for rel, entry in committed["files"].items():
        assert assets.same_entry(manifest["files"][rel], entry), rel
    written = json.loads((tmp_path / assets.MANIFEST).read_text())["files"]
    assert all(assets.same_entry(written[rel], e) for rel, e in committed["files"].items())
    assert assets.check_assets(tmp_path) == []


def test_geometry_ignores_triangulation_and_sees_shape():
    """Another triangulation of the same solid is the same asset; a 0.1 mm shift is not."""
    box = trimesh.creation.box(extents=(0.1, 0.05, 0.02))
    finer = box.subdivide()  # 4x the faces, the same solid
    assert len(finer.faces) == 4 * len(box.faces)
    g = assets.mesh_geometry(box)
    assert assets.same_geometry(assets.mesh_geometry(finer), g)
    moved = box.copy()
    moved.apply_translation([1e-4, 0.0, 0.0])
    assert not assets.same_geometry(assets.mesh_geometry(moved), g)
    bigger = box.copy()
    bigger.apply_scale(1.001)
    assert not assets.same_geometry(assets.mesh_geometry(bigger), g)
    assert not assets.same_geometry({"volume": 1.0}, g)  # a malformed record is not the same


def test_check_reports_stale_missing_and_extra(tmp_path):
    assets.write_assets(tmp_path)
    (tmp_path / "objects" / "wrench.stl").unlink()
    (tmp_path / "objects" / "stray.stl").write_bytes(b"solid x\nendsolid x\n")
    bowl = trimesh.load(tmp_path / "objects" / "bowl.stl")
    bowl.apply_translation([1e-4, 0.0, 0.0])
    bowl.export(tmp_path / "objects" / "bowl.stl")
    stale = assets.check_assets(tmp_path)
    assert stale == ["objects/bowl.stl", "objects/stray.stl", "objects/wrench.stl"]
    assert assets.main(["--out", str(tmp_path), "--check"]) == 1
    assert assets.main(["--out", str(tmp_path)]) == 0
    assert assets.main(["--out", str(tmp_path), "--check"]) == 0


def test_mesh_digest_ignores_file_bytes(tmp_path):
    mesh = objects.load("stapler").mesh
    mesh.export(tmp_path / "a.stl", file_type="stl")
    mesh.export(tmp_path / "b.stl", file_type="stl_ascii")
    assert (tmp_path / "a.stl").read_bytes() != (tmp_path / "b.stl").read_bytes()
    assert assets.file_digest(tmp_path / "a.stl") == assets.mesh_digest(mesh)
    assert assets.file_digest(tmp_path / "b.stl") == assets.mesh_digest(mesh)
