"""The shape of the public API: what every module exports exists, functions take few
parameters, and tests, benchmarks and notebooks use public names only."""

from __future__ import annotations

import ast
import importlib
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "atr_jax"
MAX_PARAMS = 8
NAMEDTUPLE_API = {"_fields", "_replace", "_asdict", "_make", "_field_defaults"}  # public API


def _modules() -> list[str]:
    names = []
    for p in sorted(PACKAGE.rglob("*.py")):
        rel = p.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names.append(".".join(parts))
    return names


@pytest.mark.parametrize("name", _modules())
def test_module_exports_exist(name):
    """Every module imports, and every name in its ``__all__`` is defined there."""
    mod = importlib.import_module(name)
    for n in getattr(mod, "__all__", []):
        assert hasattr(mod, n), f"{name}.__all__ names {n!r}, which it does not define"


def _n_params(fn: ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda) -> int:
    a = fn.args
    names = [x.arg for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
    n = len(names) + (a.vararg is not None) + (a.kwarg is not None)
    return n - (names[:1] in (["self"], ["cls"]))


def too_many_params(source: str, limit: int = MAX_PARAMS) -> list[str]:
    """``name (count)`` of every function (and lambda) in ``source`` that takes more than
    ``limit`` parameters (positional, keyword-only, ``*args``, ``**kwargs``; not
    ``self``/``cls``)."""
    kinds = ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda
    return [
        f"{getattr(n, 'name', '<lambda>')} ({_n_params(n)}, line {n.lineno})"
        for n in ast.walk(ast.parse(source))
        if isinstance(n, kinds) and _n_params(n) > limit
    ]


def test_param_counter_finds_a_wide_function():
    src = "def f(a, b, c, d, e, f, g, h, *, i): pass\nclass C:\n    def m(self, a, b): pass\n"
    assert too_many_params(src) == ["f (9, line 1)"]
    assert too_many_params("def g(*args, **kw): pass") == []


def findings(check) -> dict[str, list[str]]:
    """``{file: check(its source)}`` of every library file where ``check`` finds something."""
    return {
        str(p.relative_to(ROOT)): bad
        for p in sorted(PACKAGE.rglob("*.py"))
        if (bad := check(p.read_text()))
    }


def test_no_function_takes_more_than_eight_parameters():
    wide = findings(too_many_params)
    assert not wide, f"functions with more than {MAX_PARAMS} parameters: {wide}"


def private_uses(source: str) -> list[str]:
    """Private (``_``-prefixed, not dunder) names of atr_jax that ``source`` imports or reads
    as attributes of an imported atr_jax module."""
    tree = ast.parse(source)
    modules: set[str] = set()  # local names bound to atr_jax modules
    found = []

    def private(name: str) -> bool:
        return name.startswith("_") and not name.startswith("__") and name not in NAMEDTUPLE_API

    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("atr_jax"):
            for a in node.names:
                if private(a.name):
                    found.append((node.lineno, f"{node.module}.{a.name} (line {node.lineno})"))
                elif node.module == "atr_jax" or a.name[:1].islower():
                    modules.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("atr_jax"):
                    modules.add(a.asname or a.name.split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and private(node.attr):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in modules:
                found.append((node.lineno, f"{ast.unparse(node)} (line {node.lineno})"))
    return [text for _, text in sorted(found)]


def test_private_use_finder():
    src = (
        "from atr_jax.grasp import hold as h; from atr_jax.planning import anneal\n"
        "from atr_jax.grasp.quality import _mm, epsilon\n"
        "import atr_jax.reports.report\n"
        "x = anneal._prepare(1)\n"
        "y = h.simulate\n"
        "z = atr_jax.reports.report._fmt\n"
        "w = obj._private\n"
    )
    assert private_uses(src) == [
        "atr_jax.grasp.quality._mm (line 2)",
        "anneal._prepare (line 4)",
        "atr_jax.reports.report._fmt (line 6)",
    ]


def _sources():
    for folder in ("tests", "benchmarks"):
        for p in sorted((ROOT / folder).rglob("*.py")):
            yield str(p.relative_to(ROOT)), p.read_text()
    for p in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(p.read_text())["cells"]
        code = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        yield (
            str(p.relative_to(ROOT)),
            "\n".join(
                line for line in code.splitlines() if not line.lstrip().startswith(("%", "!"))
            ),
        )


def test_no_module_uses_another_modules_private_names():
    """Inside the library too: a name one module reads from another is that module's API."""
    bad = findings(private_uses)
    assert not bad, f"private names of other atr_jax modules used: {bad}"


def test_tests_benchmarks_and_notebooks_use_public_names_only():
    bad = {name: uses for name, src in _sources() if (uses := private_uses(src))}
    assert not bad, f"private atr_jax names used outside the package: {bad}"


def test_public_names_resolve_and_are_documented():
    """``atr_jax.__all__``: every name resolves (loaded on first use) and has a docstring;
    ``atr_jax.sweep`` is the sweep function (not a module)."""
    import inspect

    import atr_jax

    public = [n for n in atr_jax.__all__ if not n.startswith("__")]
    for name in public:
        obj = getattr(atr_jax, name)
        assert (inspect.getdoc(obj) or "").strip(), f"atr_jax.{name} has no docstring"
        assert name in dir(atr_jax)
    assert inspect.isfunction(atr_jax.sweep) and atr_jax.sweep.__name__ == "run"
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        atr_jax.nonexistent  # noqa: B018


def test_importing_the_package_and_cli_loads_neither_numpy_nor_jax():
    """``import atr_jax`` and ``import atr_jax.cli`` are cheap: the public names load their
    modules on first use (the CLI sets device flags before JAX starts)."""
    import subprocess
    import sys

    code = (
        "import sys, atr_jax, atr_jax.cli\n"
        "print(sorted(m for m in ('numpy', 'jax', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
