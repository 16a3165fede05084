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
    maps (:func:`atr_jax.parallel.memory_maps`): the slow suite in one process once crossed
    the limit, a segmentation fault inside the next compilation."""
    from atr_jax import parallel

    yield
    n, limit = parallel.memory_maps()
    if limit and n > limit // 2:
        jax.clear_caches()


def _strip_timings(obj):
    from atr_jax import report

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
    from atr_jax import hand, mjcf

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
    """Everything a run concluded (:func:`atr_jax.report.run_results`)."""
    from atr_jax import report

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


def stop_invariant(report: dict) -> None:
    """``stopped_because`` names the quality criterion exactly when the last row's quality
    fraction is below ``min_fraction``; every earlier row met it."""
    rows, minimum = report["iterations"], report["config"]["min_fraction"]
    assert all(r["quality_fraction"] >= minimum for r in rows[:-1])
    says_quality = report["stopped_because"].startswith("quality fraction")
    assert says_quality == (rows[-1]["quality_fraction"] < minimum), report["stopped_because"]
    met = [r["index"] for r in rows if r["quality_fraction"] >= minimum]
    assert report["minimum_complexity_iteration"] == (met[-1] if met else 0)
