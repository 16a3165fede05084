"""The on-disk cache verifies what it reads: poisoned, stale, garbage, foreign or shared files are rebuilt."""

import json
import os
import pathlib
import shutil
import stat
import threading

import mujoco
import numpy as np
import pytest

from atr_jax.model import distance
from atr_jax.planning import native
from atr_jax.reports import mjcf
from atr_jax.util import cache, provenance

SHAPE = (5, 6, 7)


def _sphere(p):
    p = np.asarray(p, np.float64)
    return (np.linalg.norm(p, axis=-1) - 0.02)[:, None]


def _grid(**kw):
    lo, hi = np.full(3, -0.03), np.full(3, 0.03)
    return distance.build_grid(_sphere, lo, hi, key="test-sphere", shape=SHAPE, **kw)


def _only_file(tmp_path):
    (path,) = tmp_path.glob("grid-*.npz")
    return path


def test_cache_dir_expands_tilde_once(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("ATR_JAX_CACHE", "~/x")
    assert cache.cache_dir() == tmp_path / "x"
    assert distance.cache_dir() == tmp_path / "x"
    monkeypatch.setenv("ATR_JAX_CACHE", "")
    assert cache.cache_dir() == tmp_path / ".cache" / "atr_jax"


def test_grid_cache_is_private_and_records_its_digest(tmp_path, monkeypatch):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path / "c"))
    g = _grid()
    path = _only_file(tmp_path / "c")
    assert stat.S_IMODE(os.stat(tmp_path / "c").st_mode) == 0o700
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    digest = cache.values_digest(np.asarray(g.values))
    rows = [r for r in provenance.provenance()["caches"] if r["file"] == path.name]
    assert rows == [{"kind": "grid", "file": path.name, "sha256": digest}]
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]


def test_poisoned_grid_is_rebuilt_with_a_warning(tmp_path, monkeypatch, capfd):
    """Same shape, other values, the meta data copied: the digest does not match."""
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    true = np.asarray(_grid().values)
    path = _only_file(tmp_path)
    with np.load(path) as z:
        meta = z["meta"]
    np.savez(path, values=np.zeros_like(true) + 1.0, meta=meta)
    capfd.readouterr()
    again = np.asarray(_grid().values)
    np.testing.assert_array_equal(again, true)
    err = capfd.readouterr().err
    assert str(path) in err and "do not match their digest" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("content", [b"", b"garbage", b"PK\x03\x04 not a zip"])
def test_garbage_grid_is_rebuilt_naming_the_file(tmp_path, monkeypatch, capfd, content):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    true = np.asarray(_grid().values)
    path = _only_file(tmp_path)
    path.write_bytes(content)
    capfd.readouterr()
    np.testing.assert_array_equal(np.asarray(_grid().values), true)
    err = capfd.readouterr().err
    assert str(path) in err and "allow_pickle" not in err
    assert cache.load_grid(path, _key_of(path)) is not None  # rewritten whole


def _key_of(path):
    with np.load(path) as z:
        return json.loads(str(z["meta"]))["key"]


def test_pickled_grid_is_not_unpickled(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    _grid()
    path = _only_file(tmp_path)
    key = _key_of(path)
    np.savez(path, values=np.array([object()], dtype=object), meta=np.asarray("{}"))
    assert cache.load_grid(path, key) is None
    assert "unreadable" in capfd.readouterr().err


def test_grid_of_other_code_is_rebuilt(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    _grid()
    path = _only_file(tmp_path)
    monkeypatch.setattr(cache, "code_version", lambda: "another version")
    capfd.readouterr()
    assert cache.load_grid(path, _key_of(path)) is None
    assert capfd.readouterr().err == ""  # an upgrade: rebuilt quietly
    np.savez(path, values=np.zeros((210, 1), np.float32))  # the format before the meta data
    assert cache.load_grid(path, "test-sphere") is None


def test_shared_cache_folder_of_ours_is_made_private(tmp_path, monkeypatch):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path / "c"))
    (tmp_path / "c").mkdir()
    os.chmod(tmp_path / "c", 0o777)
    _grid()
    assert stat.S_IMODE(os.stat(tmp_path / "c").st_mode) == 0o700
    assert cache.trusted(_only_file(tmp_path / "c"))


def test_grid_writable_by_others_is_refused(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    true = np.asarray(_grid().values)
    path = _only_file(tmp_path)
    os.chmod(path, 0o666)
    capfd.readouterr()
    np.testing.assert_array_equal(np.asarray(_grid().values), true)
    assert "writable by group or others" in capfd.readouterr().err
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600  # the rebuilt file


def test_concurrent_writers_of_one_grid(tmp_path, monkeypatch):
    """Temp files are per writer: writers of the same grid never collide."""
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    values = np.arange(24, dtype=np.float32).reshape(6, 4)
    path = tmp_path / "grid-same.npz"
    errors = []

    def write():
        try:
            for _ in range(5):
                cache.save_grid(path, values, "k")
        except Exception as e:  # pragma: no cover - the failure this test looks for
            errors.append(e)

    threads = [threading.Thread(target=write) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    np.testing.assert_array_equal(cache.load_grid(path, "k"), values)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid-same.npz"]


def test_mujoco_writes_no_log_file_into_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    mjcf.no_log_file()
    xml = '<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody></mujoco>'
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[:] = np.nan
    mujoco.mj_step(m, d)  # MuJoCo warns: bad qpos
    assert d.warning[mujoco.mjtWarning.mjWARN_BADQPOS].number >= 1
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- native library

needs_native = pytest.mark.skipif(not native.available(), reason=str(native.why_unavailable()))


@pytest.fixture
def native_cache(tmp_path, monkeypatch):
    """A private cache whose builds copy this machine's good library (no compiler run): returns
    ``(build_count, good_library_path)``."""
    good = native.library_path("cpu")  # the session's library, built (or verified) once
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    builds = []

    def fake_compile(cmd, platform):
        builds.append(cmd)
        shutil.copyfile(good, cmd[-1])

    monkeypatch.setattr(native, "_compile", fake_compile)
    return builds, good


@needs_native
def test_library_key_holds_the_machine_type(native_cache, monkeypatch):
    builds, _ = native_cache
    here = native.library_path("cpu")
    meta = json.loads(native.record_path(here).read_text())
    assert native.verify_library(here, meta["machine"]) is None
    assert meta["machine"].startswith("cpu: ") and len(meta["machine"]) > 10
    # another machine type (e.g. AVX-512) has another key: its library is never this one
    monkeypatch.setattr(native, "machine_type", lambda p, c: "cpu: -march= skylake-avx512")
    there = native.library_path("cpu")
    assert there != here and len(builds) == 2


@needs_native
def test_library_of_another_machine_type_is_rebuilt(native_cache, capfd):
    """A library whose record says another machine type (a shared cache) is not loaded."""
    builds, _ = native_cache
    lib = native.library_path("cpu")
    rec = native.record_path(lib)
    meta = json.loads(rec.read_text())
    rec.write_text(json.dumps({**meta, "machine": "cpu: -march= skylake-avx512"}))
    capfd.readouterr()
    assert native.library_path("cpu") == lib and len(builds) == 2
    assert "built for another machine type" in capfd.readouterr().err


@needs_native
@pytest.mark.parametrize("damage", ["truncated", "empty", "replaced", "shared", "no record"])
def test_damaged_library_is_rebuilt_before_loading(native_cache, capfd, damage):
    builds, good = native_cache
    lib = native.library_path("cpu")
    if damage == "truncated":
        lib.write_bytes(good.read_bytes()[: lib.stat().st_size // 2])
    elif damage == "empty":
        lib.write_bytes(b"")
    elif damage == "replaced":  # another valid ELF file: its own constructors would run
        import _ctypes

        lib.write_bytes(pathlib.Path(_ctypes.__file__).read_bytes())
    elif damage == "shared":
        os.chmod(lib, 0o777)
    else:
        native.record_path(lib).unlink()
    capfd.readouterr()
    assert native.library_path("cpu") == lib and len(builds) == 2
    assert str(lib) in capfd.readouterr().err
    assert lib.read_bytes() == good.read_bytes()
    assert (
        native.verify_library(lib, json.loads(native.record_path(lib).read_text())["machine"])
        is None
    )


def test_library_that_does_not_load_rebuilds_once_then_falls_back(tmp_path, monkeypatch, capfd):
    """A build that cannot be loaded: rebuilt once, then the XLA planner, with one warning."""
    monkeypatch.setenv("ATR_JAX_CACHE", str(tmp_path))
    builds = []

    def bad_compile(cmd, platform):
        builds.append(cmd)
        with open(cmd[-1], "wb") as f:
            f.write(b"\x7fELF not really")

    monkeypatch.setattr(native, "_compile", bad_compile)
    capfd.readouterr()
    why = native.register_handlers.__wrapped__("cpu")
    assert len(builds) == 2 and "cannot load" in why
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "XLA planner" in err[0]
