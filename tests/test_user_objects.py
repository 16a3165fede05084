"""Your own objects: mesh objects in a config and on the command line, meshes with
holes, mesh obstacles, bad meshes rejected before the set-up, and the fast distance grid."""

import json
import math

import numpy as np
import pytest
import trimesh

from atr_jax import cli
from atr_jax.atr import checkpoint, config, loop
from atr_jax.model import hand, objects, sdf

# float64 numpy points go into JAX kernels here: they must not ask JAX for float64 (a warning)
pytestmark = pytest.mark.filterwarnings("error:Explicitly requested dtype float64:UserWarning")


@pytest.fixture(autouse=True)
def _grid_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path / "cache"))


def _mug() -> trimesh.Trimesh:
    """A mug: a cylinder union a torus handle (a hole: several loops per slice)."""
    body = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=32)
    body.apply_translation((0, 0, 0.05))
    handle = trimesh.creation.torus(0.03, 0.008, major_sections=24, minor_sections=10)
    handle.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, (1, 0, 0)))
    handle.apply_translation((0.05, 0, 0.05))
    return trimesh.boolean.union([body, handle], engine="manifold")


def _torus() -> trimesh.Trimesh:
    return trimesh.creation.torus(0.04, 0.015, major_sections=32, minor_sections=12)


@pytest.fixture
def files(tmp_path):
    d = tmp_path / "meshes"
    d.mkdir()
    _mug().export(d / "mug.stl")
    trimesh.creation.box((0.03, 0.03, 0.03)).export(d / "block.stl")
    plug = trimesh.creation.box((0.02, 0.02, 0.02))
    plug.apply_translation((0.1, 0, 0.01))
    plug.export(d / "plug.stl")
    table = trimesh.creation.box((0.6, 0.6, 0.03))
    table.apply_translation((0, 0, -0.015))
    table.export(d / "table.stl")
    open_box = trimesh.creation.box((0.03, 0.03, 0.03))
    open_box.update_faces(np.arange(len(open_box.faces)) != 0)  # a face missing: not closed
    open_box.export(d / "open.stl")
    return d


# ----------------------------------------------------------------------------------------------
# config


def test_mixed_list_relative_paths_and_round_trips(tmp_path, files):
    cfg_file = files / "run.toml"
    cfg_file.write_text(
        'preset = "smoke"\nobjects = ["coffee_cup", { name = "mug", mesh = "mug.stl", '
        'mass = 0.3, friction = 0.5, scale = 1.0, obstacles = ["table.stl", "plug.stl"] }, '
        '{ mesh = "block.stl" }]\n'
    )
    cfg = config.load(cfg_file)
    cup, mug, block = cfg.objects
    assert cup == "coffee_cup" and cfg.object_names == ("coffee_cup", "mug", "block")
    assert mug == objects.MeshObject(
        "mug",
        str(files / "mug.stl"),
        0.3,
        0.5,
        1.0,
        (str(files / "table.stl"), str(files / "plug.stl")),
    )
    assert block.mass == objects.DEFAULT_MASS and block.friction == objects.DEFAULT_FRICTION
    hash(cfg)  # frozen and hashable
    d = cfg.to_dict()
    assert d["objects"][1] == {
        "name": "mug",
        "mesh": str(files / "mug.stl"),
        "mass": 0.3,
        "friction": 0.5,
        "scale": 1.0,
        "obstacles": [str(files / "table.stl"), str(files / "plug.stl")],
    }
    # config.json / checkpoint.json: JSON, read back the same, no result differences
    back = json.loads(json.dumps(d))
    assert config.result_differences(back, cfg) == []
    assert checkpoint.saved_config(back) == cfg
    assert config.from_dict(back) == cfg
    config.save(cfg, tmp_path / "again.toml")  # TOML with inline tables
    assert config.load(tmp_path / "again.toml") == cfg
    changed = cfg.replace(objects=(cup, mug.__class__(**{**mug.to_dict(), "mass": 0.4, "obstacles": ()})))  # fmt: skip
    assert any(k.startswith("objects:") for k in config.result_differences(back, changed))


@pytest.mark.parametrize(
    "entry, message",
    [
        ({"mesh": "mug.stl", "colour": "red"}, "config.objects[1].colour: unknown key"),
        ({"name": "x"}, "config.objects[1].mesh: missing"),
        ({"mesh": "nope.stl"}, "config.objects[1].mesh: no such file"),
        ({"mesh": 3}, "config.objects[1].mesh: expected a mesh file path, got 3"),
        ({"mesh": "mug.stl", "mass": -1}, "config.objects[1].mass: must be > 0, got -1"),
        ({"mesh": "mug.stl", "mass": 0}, "config.objects[1].mass: must be > 0, got 0"),
        ({"mesh": "mug.stl", "mass": "heavy"}, "config.objects[1].mass: expected a finite"),
        ({"mesh": "mug.stl", "friction": -0.1}, "config.objects[1].friction: must be >= 0"),
        ({"mesh": "mug.stl", "friction": math.inf}, "config.objects[1].friction: expected a"),
        ({"mesh": "mug.stl", "scale": 0}, "config.objects[1].scale: must be > 0, got 0"),
        ({"mesh": "mug.stl", "scale": True}, "config.objects[1].scale: expected a finite"),
        ({"mesh": "mug.stl", "name": "bowl"}, "config.objects[1].name: 'bowl' is a built-in"),
        ({"mesh": "mug.stl", "name": ""}, "config.objects[1].name: expected a non-empty"),
        ({"mesh": "mug.stl", "obstacles": "t.stl"}, "config.objects[1].obstacles: expected a"),
        ({"mesh": "mug.stl", "obstacles": ["t.stl"]}, "config.objects[1].obstacles[0]: no such"),
        ({"mesh": "mug.stl", "name": "coffee"}, None),
        (7, "config.objects[1]: expected an object name or a table, got 7"),
        ("teapot", "config.objects[1]: unknown object 'teapot'"),
    ],
)
def test_every_bad_field_is_named(files, entry, message):
    d = {"objects": ["coffee_cup", entry]}
    if message is None:
        assert config.from_dict(d, base_dir=files).object_names == ("coffee_cup", "coffee")
        return
    with pytest.raises(ValueError) as e:
        config.from_dict(d, base_dir=files)
    assert str(e.value).startswith(message), str(e.value)
    assert "\n" not in str(e.value)


def test_duplicate_names(files):
    with pytest.raises(ValueError, match=r"config.objects: duplicate name 'mug'"):
        config.from_dict({"objects": [{"mesh": "mug.stl"}, {"mesh": "block.stl", "name": "mug"}]}, base_dir=files)  # fmt: skip
    with pytest.raises(ValueError, match=r"config.objects: duplicate name 'bowl'"):
        config.from_dict({"objects": ["bowl", "bowl"]})


def test_builtin_streams_unchanged_and_mesh_objects_get_their_own():
    assert [objects.stream_index(n) for n in objects.NAMES] == list(range(8))
    a = objects.stream_index(objects.MeshObject("mug", "/x/mug.stl"))
    b = objects.stream_index(objects.MeshObject("jar", "/x/mug.stl"))
    assert a != b and min(a, b) >= len(objects.NAMES) and max(a, b) < 2**32
    assert a == objects.stream_index(objects.MeshObject("mug", "/y/other.stl", mass=2.0))


# ----------------------------------------------------------------------------------------------
# loading


def test_torus_and_mug_with_a_handle_load(files, tmp_path):
    torus = objects.load_mesh(_torus(), name="torus", options=objects.MeshOptions(resolution=32))
    centre_tube = np.array([[0.04, 0.0, 0.0]])  # inside the tube
    hole = np.array([[0.0, 0.0, 0.0]])  # the hole: outside, 25 mm from the tube (a cone tip
    # of the field, which the 4 mm trilinear grid rounds off)
    d = [float(sdf.signed_distance(torus.field, p)) for p in np.r_[centre_tube, hole]]
    assert d[0] < -0.01 and 0.018 < d[1] < 0.026
    entry = config.parse_objects([{"mesh": "mug.stl", "obstacles": ["table.stl", "plug.stl"]}], files)[0]  # fmt: skip
    objects.check_entry(entry)
    mug = objects.load_entry(entry)
    assert mug.name == "mug" and mug.mass == 0.3 and len(mug.obstacles) == 2
    assert isinstance(mug.field, sdf.GridField) and isinstance(mug.obstacle_field, sdf.GridField)
    inside_handle = np.array([0.08, 0.0, 0.05], np.float32)  # in the handle's tube
    in_the_handle_hole = np.array([0.05, 0.0, 0.05], np.float32)
    assert float(sdf.signed_distance(mug.field, inside_handle)) < 0
    assert float(sdf.signed_distance(mug.field, in_the_handle_hole)) > 0.01
    # the plug is the grid obstacle; the table is left to the scene's half-space
    plug = np.array([0.1, 0.0, 0.01], np.float32)
    assert float(sdf.signed_distance(mug.obstacle_field, plug)) < 0
    from atr_jax.model import scene

    planes, bounded = scene.split_obstacles(mug)
    assert len(planes) == 1 and len(bounded) == 1
    assert objects.load_entry(entry) is mug  # cached
    assert objects.load_entry(entry, friction=0.2).friction == 0.2


def test_bad_meshes_are_named(files):
    bad = config.parse_objects([{"mesh": "open.stl"}], files)[0]
    with pytest.raises(ValueError, match=r"config.objects\[0\].mesh: mesh .*open.stl' is not watertight"):  # fmt: skip
        objects.check_entry(bad, "config.objects[0]")
    two_tables = config.parse_objects([{"mesh": "mug.stl", "obstacles": ["table.stl", "table.stl"]}], files)[0]  # fmt: skip
    with pytest.raises(ValueError, match=r"config.objects\[2\].obstacles: at most one"):
        objects.check_entry(two_tables, "config.objects[2]")
    mm = config.parse_objects([{"mesh": "mug.stl", "scale": 1000.0}], files)[0]
    with pytest.raises(ValueError, match=r"config.objects\[0\].mesh: .* more than the 2 m"):
        objects.check_entry(mm, "config.objects[0]")


# ----------------------------------------------------------------------------------------------
# CLI


def test_cli_bad_mesh_exit_2_one_line_nothing_written(files, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", "--objects", str(files / "open.stl"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "config.objects[0].mesh" in err[0] and "not watertight" in err[0]
    assert not out.exists()
    assert cli.main(["run", "--objects", str(files / "none.stl"), "--out", str(out)]) == 2
    assert "--objects: no such mesh file" in capsys.readouterr().err
    assert cli.main(["run", "--objects", "bowl", "teapot", "--out", str(out)]) == 2
    assert "'teapot'" in capsys.readouterr().err
    assert not out.exists()


def test_cli_mesh_path_prints_the_defaults(files, capsys):
    got = cli.object_args(["coffee_cup", str(files / "mug.stl")])
    assert got == ("coffee_cup", objects.MeshObject("mug", str(files / "mug.stl")))
    line = capsys.readouterr().out.strip()
    assert "mass = 0.3 kg" in line and "friction = 1.0" in line and "\n" not in line


@pytest.mark.slow
def test_cli_run_with_a_mesh_path_to_the_end(files, tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('preset = "smoke"\nn_chains = 4\nn_steps = 60\ntop_k = 2\nmax_iterations = 0\n')
    out = tmp_path / "run"
    argv = ["run", "--config", str(cfg), "--objects", "two_liter_bottle", str(files / "mug.stl")]
    assert cli.main([*argv, "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert [o if isinstance(o, str) else o["name"] for o in report["config"]["objects"]] == [
        "two_liter_bottle",
        "mug",
    ]
    assert list(report["iterations"][0]["objects"]) == ["two_liter_bottle", "mug"]
    assert (out / "fig7_grasps.png").exists() or not report["iterations"][0]["n_force_closure"]
    # the saved run verifies and resumes with no result differences
    saved = checkpoint.load(out / checkpoint.CHECKPOINT)
    assert (
        config.result_differences(saved["config"], checkpoint.saved_config(saved["config"])) == []
    )


# ----------------------------------------------------------------------------------------------
# the fast distance grid


def test_culled_distance_equals_brute_force():
    mesh = trimesh.creation.torus(0.04, 0.015, major_sections=64, minor_sections=24)  # 3,072
    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    rng = np.random.default_rng(0)
    lo = v.min(0) - 0.01 + rng.uniform(-1e-3, 1e-3, 3)
    spacing = 0.0071
    shape = (15, 14, 7)  # not multiples of the block size
    fast = sdf.culled_distance(v, f, lo, spacing, shape)
    axes = [lo[i] + spacing * np.arange(shape[i]) for i in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    brute = sdf.mesh_signed_distance(v, f, pts, signed=False).reshape(shape)
    np.testing.assert_array_equal(fast, brute)
    jitter = spacing * np.array([math.pi, math.e]) * 1e-4
    np.testing.assert_array_equal(
        sdf.inside_by_columns_culled(v, f, axes, jitter),
        sdf.inside_by_columns(v, f, axes, jitter),
    )
    # and against trimesh at random points of the grid box (trilinear grid of the fast path)
    grid = sdf.grid_from_mesh(mesh, resolution=48, cache=False)
    p = rng.uniform(v.min(0), v.max(0), (300, 3))
    ref = -trimesh.proximity.signed_distance(mesh, p)
    got = np.asarray([sdf.signed_distance(grid, q) for q in p.astype(np.float32)])
    assert np.abs(got - ref).max() < 2e-3


@pytest.mark.slow
def test_large_mesh_grid_is_fast_and_exact_on_random_points():
    import time

    mesh = trimesh.creation.torus(0.05, 0.015, major_sections=160, minor_sections=80)  # 25,600
    t = time.perf_counter()
    grid = sdf.grid_from_mesh(mesh, resolution=64, cache=False)
    assert time.perf_counter() - t < 30  # ~2 s on the 2-core CPU; the brute force ~15 s
    values = np.asarray(grid.values)
    rng = np.random.default_rng(1)
    idx = tuple(rng.integers(0, n, 400) for n in values.shape)
    pts = np.asarray(grid.origin, np.float64) + float(grid.spacing) * np.stack(idx, -1)
    ref = -trimesh.proximity.signed_distance(mesh, pts)
    np.testing.assert_allclose(values[idx], ref, atol=2e-5)


def test_resume_notices_a_changed_mesh_file(files):
    """A run records its mesh files' digests; a resume whose mesh differs is refused, naming
    the file (a same-named file with other content would plan another object)."""
    cfg = config.from_dict({"objects": ["two_liter_bottle", {"mesh": str(files / "block.stl")}]})
    digests = objects.file_digests(cfg.objects)
    path = str(files / "block.stl")
    assert list(digests) == [path] and len(digests[path]) == 64
    state = loop.new_state(hand.paper_hand(), digests)
    checkpoint.check_mesh_files(state, cfg)  # unchanged: accepted
    trimesh.creation.box((0.03, 0.03, 0.031)).export(files / "block.stl")
    with pytest.raises(ValueError, match=r"resume: mesh file .*block\.stl' changed"):
        checkpoint.check_mesh_files(state, cfg)
    checkpoint.check_mesh_files(loop.LoopState(), cfg)  # a state from before digests: not checked
