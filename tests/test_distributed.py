"""Multi-process runs (``jax.distributed``): two local CPU processes of 2 devices each.

Each process is this file run as a script (``python tests/test_distributed.py ...``): it joins
a 2-process cluster on localhost (CPU collectives: gloo, JAX's default), plans on the 4-device
global mesh and saves what :func:`atr_jax.planning.planner.plan` returned. Both processes must hold
every chain's results, equal to each other and to an unsharded single-process plan.
"""

import functools
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atr_jax.model.hand import paper_hand
from atr_jax.planning import anneal, planner
from atr_jax.util import parallel

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("best_energy", "best_x", "k_final", "steps_to_threshold")


@functools.cache
def _space():  # not at import: a worker must configure JAX before its first array
    return anneal.search_space(paper_hand())


def _toy(centre, x):
    """A quadratic bowl around ``centre`` with an illegal slab (|Tx| < 0.02)."""
    e = 1e3 * jnp.sum((x[:6] - centre[:6]) ** 2) + jnp.sum((x[6:] - centre[6:]) ** 2)
    return e, jnp.abs(x[0]) >= 0.02


def _centres(n):
    c = np.asarray(_space().default, np.float32)[None, :].repeat(n, 0)
    c[:, 0] = np.linspace(-0.1, 0.1, n)
    return jnp.asarray(c)


def _plans(mesh) -> dict:
    """One-object plan in 3 chunks (the last padded) and a 3-object batch, as numpy."""
    space = _space()
    fn = jax.tree_util.Partial(_toy, _centres(1)[0])
    chain = anneal.ChainSettings(n_steps=120, init="random")
    single = planner.plan(
        jax.random.key(0), fn, space, planner.PlanSettings(10, chain, chunk_size=4), mesh
    )
    keys = jax.random.split(jax.random.key(1), 3)
    batched = jax.tree_util.Partial(_toy, _centres(3))
    multi = planner.plan(keys, batched, space, planner.PlanSettings(6, chain), mesh)
    out = {}
    for name, res in (("single", single), ("objects", multi)):
        for f in FIELDS:
            out[f"{name}.{f}"] = np.asarray(getattr(res, f))
    return out


def _worker(process_id: int, port: int, out: str) -> None:
    jax.config.update("jax_num_cpu_devices", 2)
    parallel.initialize_distributed(f"localhost:{port}", 2, process_id)
    mesh = parallel.chain_mesh()
    assert jax.process_count() == 2 and jax.local_device_count() == 2
    assert mesh.devices.size == 4
    assert {d.process_index for d in mesh.devices.flat} == {0, 1}
    np.savez(out, **_plans(mesh))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _env() -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", MUJOCO_GL="disable", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("XLA_FLAGS", None)
    return env


def _run_both(argv_for, cwd, timeout=600) -> list[subprocess.CompletedProcess]:
    """Start processes 0 and 1 (``argv_for(i)``), wait for both; kill both on a timeout."""
    procs = [
        subprocess.Popen(
            argv_for(i), cwd=cwd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        for i in (0, 1)
    ]
    try:
        outs = [p.communicate(timeout=timeout)[0].decode() for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    done = [
        subprocess.CompletedProcess(p.args, p.returncode, o)
        for p, o in zip(procs, outs, strict=True)
    ]
    for i, r in enumerate(done):
        assert r.returncode == 0, f"process {i} failed:\n{r.stdout[-4000:]}"
    return done


@pytest.mark.slow
def test_two_processes_plan_like_one(tmp_path):
    port = _free_port()
    files = [tmp_path / f"p{i}.npz" for i in (0, 1)]
    _run_both(lambda i: [sys.executable, __file__, str(i), str(port), str(files[i])], tmp_path)
    a, b = (np.load(f) for f in files)
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:  # both processes hold every chain's results, bit for bit
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    ref = _plans(None)  # unsharded, one process
    assert ref["single.best_energy"].shape == (10,)
    assert ref["objects.best_energy"].shape == (3, 6)
    for k, v in ref.items():
        assert a[k].shape == v.shape, k
        if k.endswith(("k_final", "steps_to_threshold")):
            np.testing.assert_array_equal(a[k], v, err_msg=k)
        else:
            np.testing.assert_allclose(a[k], v, rtol=1e-4, atol=1e-5, err_msg=k)


TINY = """preset = "smoke"
objects = ["two_liter_bottle"]
n_chains = 8
n_steps = 100
top_k = 2
max_iterations = 1
min_fraction = 0.0
"""


def _assert_close(a, b, path="report"):
    if isinstance(a, dict):
        assert sorted(a) == sorted(b), path
        for k in a:
            _assert_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5, err_msg=path)
    else:
        assert a == b, path


@pytest.mark.slow
def test_cli_two_processes_only_process_0_writes(tmp_path, strip_timings):
    """``atr-jax run --distributed``: process 1 gets its own --out and must not create it."""
    from atr_jax import cli

    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    port = _free_port()
    runs = _run_both(
        lambda i: [
            sys.executable,
            "-m",
            "atr_jax.cli",
            "--cpu-devices",
            "2",
            "run",
            "--config",
            str(cfg),
            "--distributed",
            "--coordinator",
            f"localhost:{port}",
            "--num-processes",
            "2",
            "--process-id",
            str(i),
            "--out",
            f"out{i}",
            "--quiet",
        ],
        tmp_path,
    )
    assert "process 1 of 2 done" in runs[1].stdout
    assert not (tmp_path / "out1").exists()
    out = tmp_path / "out0"
    for f in ("config.json", "checkpoint.json", "report.json", "table3.md", "hand_iter01.xml"):
        assert (out / f).is_file(), f
    ref = tmp_path / "ref"
    assert cli.main(["run", "--config", str(cfg), "--out", str(ref), "--quiet"]) == 0
    a = json.loads((out / "report.json").read_text())
    b = json.loads((ref / "report.json").read_text())
    assert len(a["iterations"]) == 2  # the original design and one demotion
    _assert_close(strip_timings(a["iterations"]), strip_timings(b["iterations"]))
    assert a["minimum_complexity_iteration"] == b["minimum_complexity_iteration"]
    assert a["stopped_because"] == b["stopped_because"]


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--distributed", "--coordinator", "localhost:1234"], "--num-processes"),
        (["--distributed", "--num-processes", "2", "--process-id", "0"], "--coordinator"),
        (["--coordinator", "h:1", "--num-processes", "2", "--process-id", "0"], "--coordinator"),
        (
            ["--distributed", "--coordinator", "h:1", "--num-processes", "2", "--process-id", "2"],
            "--process-id",
        ),
        (
            [
                "--distributed",
                "--coordinator",
                "nohost",
                "--num-processes",
                "2",
                "--process-id",
                "0",
            ],
            "--coordinator",
        ),
    ],
)
def test_distributed_flags_validated(tmp_path, capsys, argv, flag):
    from atr_jax import cli

    out = tmp_path / "o"
    assert cli.main(["run", "--preset", "smoke", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"atr-jax: error: {flag}"), err
    assert not out.exists()


if __name__ == "__main__":  # one process of test_two_processes_plan_like_one
    _worker(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3])
