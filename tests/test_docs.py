"""The documentation site: ``mkdocs build --strict`` (broken links and anchors, an undocumented
``RunConfig`` field fail it) and the generated configuration reference."""

import dataclasses
import importlib.util
import os
import pathlib
import subprocess
import sys

from atr_jax.atr import config

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _hooks():
    spec = importlib.util.spec_from_file_location(
        "docs_hooks", ROOT / "docs" / "hooks" / "pages.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_mkdocs_build_strict(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    page = (tmp_path / "site" / "configuration" / "index.html").read_text()
    assert "runconfig-reference" not in page  # the marker was replaced by the table
    for f in config.FIELDS:  # nested settings by their dotted names (hold.check)
        assert f"<code>{f.name}</code>" in page, f.name


def test_configuration_reference_documents_every_field():
    hooks = _hooks()
    docs = hooks.field_docs(config.RunConfig.__doc__)
    missing = [f.name for f in dataclasses.fields(config.RunConfig) if not docs.get(f.name)]
    assert not missing, f"RunConfig fields without text in its docstring: {missing}"
    hold = hooks.field_docs(config.HoldSettings.__doc__)
    missing = [f.name for f in dataclasses.fields(config.HoldSettings) if not hold.get(f.name)]
    assert not missing, f"HoldSettings fields without text in its docstring: {missing}"
    table = hooks.config_reference().splitlines()
    assert len(table) == 2 + len(config.FIELDS)  # one row per setting, nested ones dotted
    for row in (
        "| `n_chains` | `int` | `12` | `24` | `100` |",  # smoke, cpu, paper
        '| `hold.backend` | `str` | `"auto"` | `"auto"` | `"auto"` | "mjx", "c"',
    ):
        assert any(line.startswith(row) for line in table), table


def test_readme_install_and_test_commands_are_ci_s():
    """The README's install and test commands are exactly what ``.ci/run`` runs."""
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()]
    readme = (ROOT / "README.md").read_text()
    for command in ('pip install -e ".[dev]"', 'python -m pytest -m "not slow" -n 2'):
        assert command in ci, command
        assert f"\n{command} " in readme or f"\n{command}\n" in readme, command


def test_api_page_lists_every_public_name():
    """The generated public-API table (docs/hooks/pages.py) has a row per ``atr_jax.__all__``
    name, each with its docstring's first line."""
    import atr_jax

    table = _hooks().public_api()
    for name in atr_jax.__all__:
        if not name.startswith("__"):
            assert f"| `atr_jax.{name}` |" in table, name
    assert "<!-- public-api -->" in (ROOT / "docs" / "api.md").read_text()
