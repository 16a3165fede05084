"""A fresh install has what the package needs: every public module imports, every third-party
package the code and the tests import is declared in pyproject.toml (runtime needs in
``dependencies``, test-only needs in ``dev``), nothing declared is unused, and the trimesh
features that pull in optional packages (slicing a mesh with holes, proximity queries) work.

CI runs in a fresh virtual environment (``.ci/run``), so a missing declaration fails here
rather than on a user's machine."""

import ast
import importlib
import importlib.metadata
import pathlib
import pkgutil
import re
import subprocess
import sys
import tomllib

import numpy as np
import pytest
import trimesh

import atr_jax
from atr_jax.model import objects

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Declared packages the code never imports by name, each with the feature that needs it. The
# tests below exercise each feature, so a stale entry here fails too.
INDIRECT = {
    "manifold3d": "trimesh.boolean.union(engine='manifold'), objects.mesh_union",
    "mkdocs-material": "the documentation site's theme (mkdocs.yml), built in tests/test_docs.py",
    "mkdocstrings": "the site's API reference from the docstrings, built in tests/test_docs.py",
    "networkx": "trimesh's section loops, objects.load_mesh of a mesh with holes",
    "pytest-xdist": "pytest -n 2, the README's quick suite on two worker processes",
    "rtree": "trimesh.proximity.closest_point, the tests' distance references",
    "ruff": "the lint check in this file",
}


def _name(req: str) -> str:
    return re.split(r"[<>=!~;\[ ]", req, maxsplit=1)[0].strip().lower().replace("_", "-")


def _pyproject():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    runtime = {_name(r) for r in data["dependencies"]}
    dev = {_name(r) for r in data["optional-dependencies"]["dev"]}
    return runtime, dev


def _imports(folder: str) -> set[str]:
    """Top-level module names imported anywhere under ``folder`` (lazy imports included)."""
    names = set()
    for path in (ROOT / folder).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module)
    return names


def _distributions(modules: set[str]) -> set[str]:
    """Distribution names providing ``modules`` (standard library and atr_jax left out)."""
    dists = importlib.metadata.packages_distributions()
    out = set()
    for mod in modules:
        top = mod.split(".")[0]
        if top in sys.stdlib_module_names or top in ("atr_jax", "__future__"):
            continue
        # mujoco.mjx ships as its own distribution (mujoco-mjx)
        if mod.startswith("mujoco.mjx"):
            out.add("mujoco-mjx")
            continue
        assert top in dists, f"{mod} is imported but no installed distribution provides it"
        out |= {d.lower().replace("_", "-") for d in dists[top]}
    return out


def test_every_public_module_imports():
    names = [m.name for m in pkgutil.walk_packages(atr_jax.__path__, "atr_jax.")]
    assert "atr_jax.model.objects" in names and "atr_jax.cli" in names
    for name in names:
        importlib.import_module(name)


def test_runtime_imports_are_declared():
    runtime, _ = _pyproject()
    used = _distributions(_imports("atr_jax"))
    # one import name may be provided by several distributions (mujoco by mujoco and
    # mujoco-core); one of them declared is enough
    dists = importlib.metadata.packages_distributions()
    for mod in _imports("atr_jax"):
        top = mod.split(".")[0]
        if top in sys.stdlib_module_names or top in ("atr_jax", "__future__"):
            continue
        provided = {d.lower().replace("_", "-") for d in dists[top]}
        if mod.startswith("mujoco.mjx"):
            provided = {"mujoco-mjx"}
        assert provided & runtime, f"atr_jax imports {mod} but none of {provided} is a dependency"
    assert used  # the scan found the package's imports


def test_test_and_benchmark_imports_are_declared():
    runtime, dev = _pyproject()
    dists = importlib.metadata.packages_distributions()
    for folder in ("tests", "benchmarks"):
        for mod in _imports(folder):
            top = mod.split(".")[0]
            if top in sys.stdlib_module_names or top in ("atr_jax", "__future__", "conftest"):
                continue
            if top == "mpl_toolkits":  # part of matplotlib
                continue
            provided = {d.lower().replace("_", "-") for d in dists.get(top, ())}
            assert provided & (runtime | dev), f"{folder}/ imports {mod}: not declared"


def test_nothing_declared_is_unused():
    runtime, dev = _pyproject()
    used = set()
    for folder in ("atr_jax", "tests", "benchmarks"):
        used |= _distributions(
            {m for m in _imports(folder) if m.split(".")[0] not in ("conftest", "mpl_toolkits")}
        )
    unused = (runtime | dev) - used - set(INDIRECT) - {"pytest"}
    assert not unused, f"declared in pyproject.toml but never imported: {sorted(unused)}"
    stale = set(INDIRECT) - runtime - dev
    assert not stale, f"INDIRECT names packages that are not declared: {sorted(stale)}"


def test_load_mesh_of_a_torus(tmp_path):
    """A mesh whose slices have two loops each (needs networkx through trimesh)."""
    torus = trimesh.creation.torus(
        major_radius=0.05, minor_radius=0.015, major_sections=24, minor_sections=12
    )
    path = tmp_path / "torus.stl"
    torus.export(path)
    obj = objects.load_mesh(
        path, mass=0.2, friction=0.5, options=objects.MeshOptions(resolution=24, max_pieces=8)
    )
    assert obj.name == "torus"
    assert len(obj.pieces) >= 2  # a torus is not convex: bisection must split it
    # the distance field is negative inside the tube, positive in the hole
    from atr_jax.model import sdf

    inside = float(sdf.signed_distance(obj.field, np.array([0.05, 0.0, 0.0], np.float32)))
    hole = float(sdf.signed_distance(obj.field, np.array([0.0, 0.0, 0.0], np.float32)))
    assert inside < -0.005 and hole > 0.02


def test_trimesh_proximity_works():
    """rtree is present: trimesh's closest-point query (the tests' reference) runs."""
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    _, dist, _ = trimesh.proximity.closest_point(box, np.array([[2.0, 0.0, 0.0]]))
    np.testing.assert_allclose(dist, [1.5])


def test_xdist_runs_the_suite(request):
    """pytest-xdist is present and loaded: the README's `pytest -n 2` has its workers."""
    assert request.config.pluginmanager.hasplugin("xdist")
    opts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert "--dist loadfile" in opts["addopts"]  # a test file's module fixtures on one worker


def test_mesh_union_engine():
    """manifold3d is present: the boolean union the built-in objects use."""
    a = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    b = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    b.apply_translation((0.5, 0.0, 0.0))
    u = objects.mesh_union([a, b])
    assert u.is_watertight
    np.testing.assert_allclose(u.volume, 1.5, rtol=1e-6)


@pytest.mark.parametrize("folder", ["atr_jax", "tests", "benchmarks"])
def test_ruff_clean(folder):
    r = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--no-cache", str(ROOT / folder)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
