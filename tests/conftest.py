"""Test configuration: 4 forced CPU devices (for sharding tests), strict numerics."""

import os
import pathlib
import re
import shlex

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "disable")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_num_cpu_devices", 4)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(autouse=True)
def _bounded_memory_maps():
    """Drop JAX's compiled programs once the session's process holds over half of Linux's memory
    maps (:func:`atr_jax.util.parallel.memory_maps`): the slow suite in one process once crossed
    the limit, a segmentation fault inside the next compilation."""
    from atr_jax.util import parallel

    yield
    n, limit = parallel.memory_maps()
    if limit and n > limit // 2:
        jax.clear_caches()


def _strip_timings(obj):
    from atr_jax.reports import report

    return report.without_keys(obj, report.TIMING_KEYS)


ROOT = pathlib.Path(__file__).resolve().parents[1]


def readme_quick_start() -> tuple[list[list[str]], list[str]]:
    """The README's quick start: its commands as ``atr_jax.cli.main`` argv lists, on the smoke
    preset (``--preset smoke`` added to an ``atr-jax run`` that names no preset), and the file
    names its text says the run writes. Read from the README, so a test fails when it drifts."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Quick start\n", 1)[1].split("\n## ", 1)[0]
    _, block, prose = section.split("```", 2)
    commands = []
    for line in block.removeprefix("bash").splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        argv = shlex.split(line)
        assert argv[0] == "atr-jax", f"the README's quick start runs {line!r}"
        if argv[1] == "run" and "--preset" not in argv:
            argv += ["--preset", "smoke"]
        commands.append(argv[1:])
    files = re.findall(r"`([\w.]+\.(?:md|json|csv|png|xml))`", prose)
    return commands, files


PROBE = 1e-4  # m: radius of the probe sphere of probe_model


def probe_model(path):
    """``(model, probe geom id)``: the MJCF at ``path`` plus a mocap probe sphere of radius
    :data:`PROBE` that collides with nothing (for ``mujoco.mj_geomDistance`` queries)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(path))
    body = spec.worldbody.add_body(name="probe", mocap=True)
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[PROBE, 0, 0], contype=0, conaffinity=0)
    model = spec.compile()
    return model, model.ngeom - 1


def paper_hand_xml(path):
    """The paper hand's MJCF (``mjcf.write_hand``) at ``path``, its collision geoms made to
    collide with each other too (written with conaffinity 0: the world only, for the physics
    check), so that the hand read back has self-collision pairs. Returns ``path``."""
    from atr_jax.model import hand
    from atr_jax.reports import mjcf

    mjcf.write_hand(hand.paper_hand(), path)
    lines = path.read_text().splitlines()
    path.write_text(
        "\n".join(
            ln.replace('conaffinity="0"', 'conaffinity="1"') if 'contype="0"' not in ln else ln
            for ln in lines
        )
    )
    return path


def fingerprint(run_dir) -> dict:
    """Everything a run concluded (:func:`atr_jax.reports.report.run_results`)."""
    from atr_jax.reports import report

    return report.run_results(run_dir)


@pytest.fixture
def strip_timings():
    """``strip_timings(obj)``: ``obj`` without its wall-time and device fields (two runs that
    give the same report differ only in these)."""
    return _strip_timings


def extracted_runs(tmp_path_factory, archive, pattern: str, n: int) -> list:
    """The run folders matching ``pattern`` in the committed ``archive`` (a .tgz of run
    folders), extracted into a fresh temporary folder; there must be ``n`` of them."""
    import tarfile

    out = tmp_path_factory.mktemp(pathlib.Path(archive).stem.split(".")[0])
    with tarfile.open(archive) as tar:
        tar.extractall(out, filter="data")
    dirs = sorted(out.glob(pattern))
    assert len(dirs) == n, f"{archive}: {len(dirs)} folders match {pattern!r}, expected {n}"
    return dirs


def grasp_contact_misses(model, g, k, quat=None, tol=1.5e-3) -> int:
    """Replay grasp ``k`` of ``g`` (:class:`atr_jax.Grasps`) from the file's values in a
    scene ``model`` with a probe (:func:`probe_model` of a ``scene_iterNN_<object>.xml``: palm
    at ``wrist_pos`` / ``quat``, default the file's ``wrist_quat``; joints at ``q``;
    ``mj_forward``) and count the file's valid contacts that MuJoCo does not confirm: the
    slot's body has no contact with the object, or none of its geoms passes within ``tol``
    metres of the file's contact point (autograsp's point: on the object, nearest the closest
    legality sphere, which touches within 0.2 mm)."""
    import mujoco
    import numpy as np

    model, probe = model
    d = mujoco.MjData(model)
    d.mocap_pos[0] = g.wrist_pos[k]
    d.mocap_quat[0] = g.wrist_quat[k] if quat is None else quat
    for name, value in zip(g.joint_names, g.q[k], strict=True):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j >= 0:
            d.qpos[model.jnt_qposadr[j]] = value
    mujoco.mj_forward(model, d)
    obj = model.body("object").id
    touching = set()
    for c in d.contact[: d.ncon]:
        b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
        if obj in (b1, b2):
            touching.add(int(b2 if b1 == obj else b1))
    misses = 0
    for s in np.flatnonzero(g.contact_valid[k]):
        body = model.body(g.contact_body[s]).id
        assert body == g.contact_body_id[s], (g.contact_body[s], body)
        d.mocap_pos[1] = g.contact_pos[k, s]
        mujoco.mj_kinematics(model, d)
        geoms = [i for i in np.flatnonzero(model.geom_bodyid == body) if model.geom_contype[i]]
        gap = min(mujoco.mj_geomDistance(model, d, probe, i, 0.05, None) for i in geoms)
        if body not in touching or gap > tol:
            misses += 1
    return misses


def check_simulation_files(run_dir, tmp_path, require_grasps: bool = True) -> int:
    """A run folder's exports, after the folder is copied and the copy's source deleted: every
    ``scene_iterNN_*.xml``, ``sim_hand_iterNN.xml`` and ``hand_iterNN.xml`` compiles; every
    scene keyframe is a contact state between hand and object; each kept grasp replayed from
    ``grasps_iterNN.npz`` touches the object where the file says, and not with the quaternion
    read in the wrong order; a coupling include compiles inside its scene. Returns the number
    of keyframes checked (``require_grasps``: at least one, and one replayed grasp)."""
    import shutil

    import mujoco
    import numpy as np

    import atr_jax

    first, moved = tmp_path / "first", tmp_path / "moved"
    shutil.copytree(run_dir, first)
    shutil.copytree(first, moved)
    shutil.rmtree(first)  # the run folder moved: nothing may point at the old place
    scenes = sorted(moved.glob("scene_iter*_*.xml"))
    assert scenes and sorted(moved.glob("sim_hand_iter*.xml"))
    for path in sorted(moved.glob("*hand_iter*.xml")):
        mujoco.MjModel.from_xml_path(str(path))
    assert 'meshdir="/' not in "".join(p.read_text() for p in moved.glob("*.xml"))
    n_keys = n_checked = 0
    for it in sorted({int(p.name[10:12]) for p in scenes}):
        g = atr_jax.load_grasps(moved, it)
        for o, name in enumerate(g.object_names):
            path = moved / f"scene_iter{it:02d}_{name}.xml"
            m = mujoco.MjModel.from_xml_path(str(path))
            kept = np.flatnonzero(g.kept & (g.object_index == o))
            assert m.nkey == len(kept), (path.name, m.nkey, len(kept))
            obj = m.body("object").id
            for key in range(m.nkey):  # each keyframe touches the object
                d = mujoco.MjData(m)
                mujoco.mj_resetDataKeyframe(m, d, key)
                mujoco.mj_forward(m, d)
                bodies = {(m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]) for c in d.contact}
                assert any(obj in pair and 0 not in pair for pair in bodies), (path.name, key)
                n_keys += 1
            for k in kept:
                if g.contact_valid[k].sum() < 2:
                    continue
                pm = probe_model(path)
                assert grasp_contact_misses(pm, g, k) == 0, (path.name, k)
                xyzw = np.roll(g.wrist_quat[k], -1)  # x y z w read as w x y z
                assert grasp_contact_misses(pm, g, k, quat=xyzw) > 0, (path.name, k)
                n_checked += 1
        coupling = moved / f"coupling_iter{it:02d}.xml"
        if coupling.is_file():
            scene = moved / f"scene_iter{it:02d}_{g.object_names[0]}.xml"
            include = f'<include file="{coupling.name}"/></mujoco>'
            (moved / "with_coupling.xml").write_text(
                scene.read_text().replace("</mujoco>", include)
            )
            assert mujoco.MjModel.from_xml_path(str(moved / "with_coupling.xml")).neq > 0
    assert (n_keys > 0 and n_checked > 0) or not require_grasps
    return n_keys


def stop_invariant(report: dict) -> None:
    """``stopped_because`` names the quality criterion exactly when the last row's quality
    fraction is below ``min_fraction``; every earlier row met it."""
    rows, minimum = report["iterations"], report["config"]["min_fraction"]
    assert all(r["quality_fraction"] >= minimum for r in rows[:-1])
    says_quality = report["stopped_because"].startswith("quality fraction")
    assert says_quality == (rows[-1]["quality_fraction"] < minimum), report["stopped_because"]
    met = [r["index"] for r in rows if r["quality_fraction"] >= minimum]
    assert report["minimum_complexity_iteration"] == (met[-1] if met else 0)
