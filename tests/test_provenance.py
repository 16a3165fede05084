"""Provenance: the commit, machine and versions recorded with every run."""

import json
import subprocess
from importlib import metadata

from atr_jax.util import provenance


def test_commit_from_the_checkout_or_the_environment(tmp_path, monkeypatch):
    root = provenance.package_root()
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
    )
    if head.returncode == 0:  # run from a checkout (CI clones one)
        assert provenance.git_commit() == head.stdout.strip()
        assert provenance.git_dirty() in (True, False)
    # a copy without .git (e.g. a device machine): the environment names the commit
    monkeypatch.setattr(provenance, "package_root", lambda: tmp_path)
    monkeypatch.setenv(provenance.COMMIT_ENV, "abc1234")
    assert provenance.git_commit() == "abc1234"
    assert provenance.git_dirty() is None
    monkeypatch.delenv(provenance.COMMIT_ENV)
    assert provenance.git_commit() is None


def test_a_repository_around_an_installed_package_is_not_its_commit(tmp_path, monkeypatch):
    """An installed package inside some other repository must not report that repo's commit."""
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    inner = tmp_path / "site-packages"
    inner.mkdir()
    monkeypatch.setattr(provenance, "package_root", lambda: inner)
    monkeypatch.delenv(provenance.COMMIT_ENV, raising=False)
    assert provenance.git_commit() is None


def test_versions_machine_and_json():
    p = provenance.provenance()
    json.dumps(p)  # JSON-ready
    for pkg in ("jax", "jaxlib", "mujoco", "numpy"):
        assert p["versions"][pkg] == metadata.version(pkg)
    assert p["atr_jax_version"] == metadata.version("atr-jax")
    assert p["cpu_model"]
    assert p["gpu"] is None  # the tests run on CPU devices
    assert p["device"].startswith("cpu:")
    text = provenance.markdown(p)
    assert p["cpu_model"] in text and "GPU: none" in text
