"""Rendering (matplotlib back end here: conftest sets MUJOCO_GL=disable)."""

import matplotlib.image
import numpy as np
import pytest

from atr_jax.model import hand
from atr_jax.reports import render


def _check_png(path, min_size=(100, 100)):
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] >= min_size[0] and img.shape[1] >= min_size[1]
    rgb = img[..., :3]
    assert float(rgb.std()) > 0.01  # not blank
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 50  # not a few flat colours
    return img


def _wrist_beside_bottle():
    # Palm normal towards -x (onto the bottle's side), middle finger pointing up (+z).
    rot = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    return np.concatenate([rot, [[0.085], [0.0], [0.12]]], axis=1)


def test_render_hand_matplotlib(tmp_path):
    out = render.render_hand(path=tmp_path / "hand.png", backend="matplotlib", dpi=50)
    assert out == tmp_path / "hand.png"
    img = _check_png(out)
    assert img.shape[1] > 2 * img.shape[0]  # three panels side by side
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temporary file


def test_render_object_matplotlib(tmp_path):
    _check_png(
        render.render_object("coffee_cup", tmp_path / "cup.png", backend="matplotlib", dpi=50)
    )


def test_render_grasp_initial_posture(tmp_path):
    design = hand.paper_hand()
    grasp = render.Grasp("two_liter_bottle", _wrist_beside_bottle(), design.init)
    out = render.render_grasp(grasp, design, tmp_path / "grasp.png", backend="matplotlib", dpi=50)
    _check_png(out)


def test_render_grasps_grid(tmp_path):
    design = hand.paper_hand()
    q = np.asarray(design.init).tolist()
    grasps = {
        n: {"q": q, "wrist": _wrist_beside_bottle().tolist()} for n in ("aerosol_can", "bowl")
    }
    img = _check_png(
        render.render_grasps(grasps, design, tmp_path / "g.png", backend="matplotlib", dpi=40)
    )
    assert img.shape[1] > img.shape[0]
    # an object with no kept grasp is a panel of its own (the object alone), not dropped
    grasps["doorknob"] = {}
    three = _check_png(
        render.render_grasps(grasps, design, tmp_path / "g3.png", backend="matplotlib", dpi=40)
    )
    assert three.shape[1] > 1.3 * img.shape[1]
    with pytest.raises(ValueError, match=r"grasps\['doorknob'\]: needs keys 'q' and 'wrist'"):
        render.render_grasps({"doorknob": {"q": q}}, design, tmp_path / "x.png")


def test_wrist_qpos_and_poses():
    design = hand.paper_hand()
    qpos = render.wrist_qpos(_wrist_beside_bottle(), design.init)
    assert qpos.shape == (31,)
    np.testing.assert_allclose(qpos[:3], [0.085, 0.0, 0.12])
    np.testing.assert_allclose(np.linalg.norm(qpos[3:7]), 1.0, atol=1e-12)
    model = render.render_model(design)
    data = render.posed_data(model, qpos)
    rot = data.xmat[model.body("palm").id].reshape(3, 3)
    np.testing.assert_allclose(rot, _wrist_beside_bottle()[:, :3], atol=1e-9)
    flex = list(hand.FLEXION)
    closed = render.pose_joints(design, "closed")
    np.testing.assert_allclose(closed[flex], np.asarray(design.upper)[flex])
    others = [i for i in range(hand.N_DOF) if i not in flex]
    np.testing.assert_allclose(closed[others], np.asarray(design.init)[others])
    with pytest.raises(ValueError, match="wrist"):
        render.wrist_qpos(np.zeros((3, 4)), design.init)
    with pytest.raises(ValueError, match="backend"):
        render.render_hand(path="unused.png", backend="vulkan")


def test_scene_triangles_cover_visible_geoms():
    model = render.render_model()
    data = render.posed_data(model, None)
    tris, rgba = render.scene_triangles(model, data, show_sites=False)
    assert tris.shape[1:] == (3, 3) and rgba.shape == (len(tris), 4)
    # Hand at the origin: palm radius 45 mm plus two links of 50 + 40 mm and a 10 mm tip.
    assert 0.1 < float(np.abs(tris[..., :2]).max()) < 0.16


def test_cluster_decimate_limits_faces():
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=4)
    v, f = render.cluster_decimate(mesh.vertices, mesh.faces, max_faces=1000)
    assert 0 < len(f) <= 1000 and f.max() < len(v)


def test_mujoco_backend_without_gl_raises(tmp_path):
    if render.gl_available():
        pytest.skip("an OpenGL back end is available here (MUJOCO_GL)")
    with pytest.raises(RuntimeError, match="MUJOCO_GL"):
        render.render_hand(path=tmp_path / "h.png", backend="mujoco")
    assert not (tmp_path / "h.png").exists()


def test_mujoco_backend_renders(tmp_path):
    if not render.gl_available():
        pytest.skip("no OpenGL back end (set MUJOCO_GL=egl on a GPU machine)")
    _check_png(render.render_object("bowl", tmp_path / "bowl.png", backend="mujoco", dpi=50))
