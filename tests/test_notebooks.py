"""The example notebooks: committed executed (on the committed run ``docs/paper_h100``), with a
``parameters`` cell first, no hard-coded hand or objects, and they run on any run folder: the
committed paper-hand run, a small run of a user's MJCF hand, and (slow) their own fresh runs.

Execution uses nbclient with the ``python3`` kernel (ipykernel) in a temporary working folder;
parameters are injected as papermill does (a cell after the ``parameters`` cell). The runs
share one temporary JAX persistent compilation cache.
"""

import json
import re
import time
from pathlib import Path

import pytest

from atr_jax import cli

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"
NOTEBOOKS = ("01_quickstart.ipynb", "02_threshold_sweep.ipynb")
CELL_TIMEOUT_S = 600
MAX_BYTES = 1_000_000  # a committed notebook with its outputs (figures shrunk)


def _load(name):
    return json.loads((NB_DIR / name).read_text())


def _code(nb):
    return [c for c in nb["cells"] if c["cell_type"] == "code"]


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_is_committed_executed_on_a_committed_run(name):
    nb = _load(name)
    assert nb["nbformat"] == 4
    assert nb["metadata"]["kernelspec"]["name"] == "python3"
    code = _code(nb)
    first = code[0]
    assert "parameters" in first["metadata"].get("tags", []), f"{name}: no parameters cell first"
    params = "".join(first["source"])
    run_dir = re.search(r'^RUN_DIR = "([^"]+)"', params, re.M)
    assert run_dir, f"{name}: RUN_DIR must default to a committed run"
    assert (NB_DIR / run_dir.group(1) / "report.json").is_file()
    assert 'SCALE = "smoke"' in params, f"{name}: a fresh run's default must be smoke"
    for i, cell in enumerate(code):
        assert cell.get("execution_count") is not None, f"{name}: code cell {i} not executed"
        for out in cell.get("outputs", []):
            assert out["output_type"] != "error", f"{name}: code cell {i} has an error output"
    assert (NB_DIR / name).stat().st_size < MAX_BYTES


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_hard_codes_no_hand_or_objects(name):
    """Names and layout come from the run: no 24-joint literal, no paper-hand or built-in
    object tables in the code."""
    for i, cell in enumerate(_code(_load(name))):
        text = "".join(cell["source"])
        for pattern in (r"\b24\b", r"DOF_NAMES", r"paper_hand", r"objects\.NAMES", r"N_DOF"):
            assert not re.search(pattern, text), f"{name}: code cell {i} has {pattern!r}"


@pytest.fixture(scope="module")
def compile_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("jax_compilation_cache")


@pytest.fixture(scope="module")
def gripper_run(tmp_path_factory):
    """A small run of a user's MJCF hand: the three-finger gripper example (6 DOFs) on a
    built-in object and a user mesh, one demotion step."""
    d = tmp_path_factory.mktemp("gripper")
    meshes = (ROOT / "examples" / "meshes").as_posix()
    (d / "g.toml").write_text(
        'preset = "smoke"\nn_chains = 8\nn_steps = 500\ntop_k = 3\nmax_iterations = 1\n'
        "n_demote = 2\nenergy_threshold = 45.0\n"
        f'objects = ["doorknob", {{ name = "ring", mesh = "{meshes}/ring.stl", mass = 0.05 }}]\n'
        f'[hand]\nmjcf = "{(ROOT / "examples" / "gripper" / "gripper.xml").as_posix()}"\n'
        'palm = "palm"\ncontacts = "contact*"\nclose = { "*_prox" = 1.0, "*_dist" = 0.5 }\n'
        'keyframe = "preshape"\nsag = 0.004\n'
    )
    out = d / "run"
    assert cli.main(["run", "--config", str(d / "g.toml"), "--out", str(out), "--quiet"]) == 0
    return out


def _execute(name, tmp_path, compile_cache, monkeypatch, params: str | None):
    # declared in the dev extra: a missing one is a failure, not a skip
    import ipykernel  # noqa: F401  (the kernel nbclient starts)
    import nbclient
    import nbformat

    # The kernel is a subprocess: it inherits these (conftest already sets JAX_PLATFORMS=cpu
    # and MUJOCO_GL=disable unless the environment chose otherwise).
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(compile_cache))
    nb = nbformat.read(NB_DIR / name, as_version=4)
    at = next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", []))
    if params is not None:  # papermill's way: a cell after the parameters cell
        cell = nbformat.v4.new_code_cell(params, metadata={"tags": ["injected-parameters"]})
        nb.cells.insert(at + 1, cell)
    else:  # the committed default reads ../docs/...: from the notebooks folder
        tmp_path = NB_DIR
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError (with the traceback) on the first failing cell
    seconds = time.perf_counter() - t0
    text = []
    for i, cell in enumerate(nb.cells):
        for out in cell.get("outputs", []):
            assert out["output_type"] != "error", f"{name}: cell {i} raised {out.get('ename')}"
            if out["output_type"] == "stream":
                assert "Traceback" not in out["text"], f"{name}: cell {i}: {out['text']}"
                text.append(out["text"])
    print(f"{name}: {seconds:.1f} s")
    return "".join(text)


# the quickstart is quick on both runs; the sweep notebook (~30 s a run folder) is slow
RUNS = ("01_quickstart.ipynb", pytest.param("02_threshold_sweep.ipynb", marks=pytest.mark.slow))


@pytest.mark.parametrize("name", RUNS)
def test_notebook_runs_on_the_committed_paper_hand_run(name, tmp_path, compile_cache, monkeypatch):
    text = _execute(name, tmp_path, compile_cache, monkeypatch, None)
    assert "paper (24 DOFs)" in text or "hand paper: 24 DOFs" in text


@pytest.mark.slow  # a gripper run first (~50 s on 2 cores); the paper-hand run's test is quick
@pytest.mark.parametrize("name", RUNS)
def test_notebook_runs_on_a_user_hand_run(name, gripper_run, tmp_path, compile_cache, monkeypatch):
    text = _execute(name, tmp_path, compile_cache, monkeypatch, f"RUN_DIR = {str(gripper_run)!r}")
    assert "three_finger_gripper" in text and "6 DOFs" in text, text
    assert "doorknob, ring" in text


# fresh runs inside the notebook, and the re-planning cells on the user hand: minutes
@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_its_own_smoke_run(name, tmp_path, compile_cache, monkeypatch):
    text = _execute(name, tmp_path, compile_cache, monkeypatch, "RUN_DIR = None")
    assert "24 DOFs" in text


@pytest.mark.slow
def test_sweep_notebook_replans_on_a_user_hand_run(
    gripper_run, tmp_path, compile_cache, monkeypatch
):
    # the whole-loop sweep is left out: a batched sweep cannot stack a built-in object's exact
    # field with a mesh object's grid (the gripper run has one of each)
    params = f"RUN_DIR = {str(gripper_run)!r}\nREPLAN = True\nSWEEP_SEEDS = None"
    text = _execute("02_threshold_sweep.ipynb", tmp_path, compile_cache, monkeypatch, params)
    assert "distinct designs planned" in text and " 0 distinct designs" not in text
