"""The example notebooks: committed without outputs, and they run top to bottom at smoke scale.

Execution uses nbclient with the ``python3`` kernel (ipykernel) in a temporary working folder.
Both notebooks share one temporary JAX persistent compilation cache, so the second reuses the
planner compiled by the first (about 2 minutes for both on a 2-core CPU).
"""

import json
import time
from pathlib import Path

import pytest

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = ("01_quickstart.ipynb", "02_threshold_sweep.ipynb")
CELL_TIMEOUT_S = 600


def _load(name):
    return json.loads((NB_DIR / name).read_text())


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_is_stripped(name):
    nb = _load(name)
    assert nb["nbformat"] == 4
    assert nb["metadata"]["kernelspec"]["name"] == "python3"
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    for i, cell in enumerate(code):
        assert cell.get("outputs") == [], f"{name}: code cell {i} has committed outputs"
        assert cell.get("execution_count") is None, f"{name}: code cell {i} has an execution count"
    first = code[0]
    assert "parameters" in first["metadata"].get("tags", []), f"{name}: no parameters cell first"
    assert 'SCALE = "smoke"' in "".join(first["source"]), f"{name}: the default must be smoke"


@pytest.fixture(scope="module")
def compile_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("jax_compilation_cache")


# the sweep notebook takes ~1.5 min more (it runs whole sweeps): slow; the quickstart stays quick
RUNS = (
    "01_quickstart.ipynb",
    pytest.param("02_threshold_sweep.ipynb", marks=pytest.mark.slow),
)


@pytest.mark.parametrize("name", RUNS)
def test_notebook_runs(name, tmp_path, compile_cache, monkeypatch):
    # declared in the dev extra: a missing one is a failure, not a skip
    import ipykernel  # noqa: F401  (the kernel nbclient starts)
    import nbclient
    import nbformat

    # The kernel is a subprocess: it inherits these (conftest already sets JAX_PLATFORMS=cpu
    # and MUJOCO_GL=disable unless the environment chose otherwise).
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(compile_cache))
    nb = nbformat.read(NB_DIR / name, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError (with the traceback) on the first failing cell
    seconds = time.perf_counter() - t0
    for i, cell in enumerate(nb.cells):
        for out in cell.get("outputs", []):
            assert out["output_type"] != "error", f"{name}: cell {i} raised {out.get('ename')}"
            if out["output_type"] == "stream" and out["name"] == "stderr":
                assert "Traceback" not in out["text"], f"{name}: cell {i}: {out['text']}"
    print(f"{name}: {seconds:.1f} s")
