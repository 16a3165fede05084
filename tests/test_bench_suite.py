"""`bench.run_suite`: one command writes results.json, results.md and PNG plots.

The fast tests check the writers on synthetic rows, one real stage and the error handling;
the whole `tiny` suite (~1.5 min on 2 cores, nearly all compilation) is marked slow.
"""

import json
import math

import matplotlib.image
import pytest

from atr_jax import bench

PNG = b"\x89PNG\r\n\x1a\n"
PLOTS = ("chain_scaling.png", "device_scaling.png", "energy_scaling.png")
RATES = {  # section -> rate fields every row must have, positive and finite
    "energy": ("evals_per_s", "compile_s"),
    "anneal": ("iterations_per_s",),
    "autograsp": ("grasps_per_s",),
    "quality": ("grasps_per_s",),
    "atr_iteration": ("grasps_per_s", "iterations_per_s", "seconds", "planning_s"),
    "chain_scaling": ("iterations_per_s", "seconds_per_turn"),
    "device_scaling": ("iterations_per_s", "efficiency"),
}
HEADINGS = {
    "energy": "## Contact energy",
    "anneal": "## Annealing (GraspIt schedule",
    "autograsp": "## Autograsp",
    "quality": "## Epsilon quality",
    "atr_iteration": "## One ATR iteration",
    "chain_scaling": "## Annealing against the chain count",
    "device_scaling": "## Annealing against the device count",
}


def _check_files(out, sections):
    for f in ("results.json", "results.md", *PLOTS):
        assert (out / f).is_file(), f
    for f in PLOTS:
        assert (out / f).read_bytes()[:8] == PNG, f
        img = matplotlib.image.imread(out / f)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    res = json.loads((out / "results.json").read_text())  # strict JSON: no NaN
    md = (out / "results.md").read_text()
    for name in sections:
        assert HEADINGS[name] in md, name
    assert "| ---" not in md and "|---" in md  # markdown tables
    m = res["machine"]
    for k in ("platform", "device_kind", "device_count", "cpu_model", "date", "versions"):
        assert m.get(k) is not None, k
    assert m["versions"]["jax"] and m["versions"]["mujoco"]
    return res, md


def _synthetic():
    chains = [
        {"name": "chain_scaling", "chains": n, "steps": 50, "n_chunks": max(1, n // 1000)}
        | {"iterations_per_s": 1e4 * n**0.5, "seconds_per_turn": 1e-3 * n**0.2, "seconds": 1.0}
        for n in (100, 1000, 10_000)
    ] + [{"name": "chain_scaling", "chains": 1_000_000, "error": "XlaRuntimeError: OOM"}]
    devices = bench.add_efficiency(
        [
            {"name": "device_scaling", "devices": d, "chains": 64, "steps": 50}
            | {"iterations_per_s": 1e4 * d**0.8, "note": "forced host devices"}
            for d in (1, 2, 4)
        ]
    )
    return {
        "suite": "synthetic",
        "size": {"chain_chunk": 1000},
        "object": "two_liter_bottle",
        "machine": bench.machine_info(),
        "sections": {
            "energy": [
                {"name": "energy", "batch": b, "evals_per_s": 3e4, "compile_s": 4.0}
                for b in (256, 4096)
            ],
            "anneal": [
                {
                    "name": "anneal",
                    "batch": 64,
                    "steps": 200,
                    "iterations_per_s": 9e3,
                    "seconds": 1.4,
                    "compile_s": 12.0,
                    "legal_rate": 0.99,
                }
            ],
            "autograsp": [{"name": "autograsp", "batch": 64, "grasps_per_s": 400.0}],
            "quality": [
                {
                    "name": "epsilon",
                    "batch": 1024,
                    "k": 64,
                    "grasps_per_s": 1e3,
                    "max_rel_err_inside": 4e-5,
                },
                {"name": "qhull", "batch": 100, "k": 64, "grasps_per_s": 200.0},
            ],
            "atr_iteration": [
                {
                    "name": "atr_iteration",
                    "objects": 2,
                    "chains": 12,
                    "steps": 200,
                    "seconds": 3.0,
                    "plan_s": 2.0,
                    "grasps_per_s": 8.0,
                    "iterations_per_s": 2e3,
                    "planning_s": 2.0,
                }
            ],
            "chain_scaling": chains,
            "device_scaling": devices,
        },
        "stage_seconds": {"energy": 1.0, "anneal": 2.0},
        "wall_s": 3.0,
        "graspit_reference": bench.GRASPIT_REFERENCE,
    }


def test_writers_on_synthetic_rows(tmp_path):
    results = bench.json_safe(_synthetic())
    files = bench.write_suite(results, tmp_path)
    assert set(files) == {"results.json", "results.md", *PLOTS}
    res, md = _check_files(tmp_path, HEADINGS)
    assert "XlaRuntimeError: OOM" in md  # a failed point is a row with its error
    assert "5.5-7.6e3" in md and "45-82" in md and "1,000 (one chain)" in md  # GraspIt's numbers
    eff = [r["efficiency"] for r in res["sections"]["device_scaling"]]
    assert eff[0] == pytest.approx(1.0) and eff[2] == pytest.approx(4**0.8 / 4)
    assert bench.device_counts(6) == [1, 2, 4, 6] and bench.device_counts(1) == [1]


def test_one_real_stage_and_a_failing_stage(tmp_path, monkeypatch):
    def boom(**kw):
        raise MemoryError("pretend out of memory")

    monkeypatch.setattr(bench.kernels, "bench_autograsp", boom)
    tiny = bench.SUITE_SIZES["tiny"].replace(energy_batches=(32,), energy_min_seconds=0.05)
    res = bench.run_suite(
        tiny,
        tmp_path,
        bench.SuiteOptions(stages=("energy", "autograsp")),
        progress=None,
        print_table=False,
    )
    rows = {r["kernel"]: r for r in res["sections"]["energy"]}
    assert set(rows) == {"xla", "native-full", "native"}  # side by side, same states
    for row in rows.values():
        assert row.get("error") or (
            row["evals_per_s"] > 0 and math.isfinite(row["evals_per_s"]) and row["compile_s"] > 0
        )
    assert rows["native"].get("error") or rows["native"]["legal_mismatches"] == 0
    (err,) = res["sections"]["autograsp"]
    assert "MemoryError: pretend out of memory" in err["error"]
    _, md = _check_files(tmp_path, ("energy", "autograsp"))
    assert "pretend out of memory" in md
    with pytest.raises(ValueError, match="unknown size"):
        bench.run_suite("huge", None)


@pytest.mark.slow
def test_tiny_suite(tmp_path):
    res = bench.run_suite("tiny", tmp_path, progress=None, print_table=False)
    assert set(res["sections"]) == set(bench.SUITE_STAGES)
    saved, _ = _check_files(tmp_path, bench.SUITE_STAGES)
    for name, keys in RATES.items():
        rows = saved["sections"][name]
        assert rows, name
        for r in rows:
            assert "error" not in r, (name, r)
            for k in keys:
                assert r[k] > 0 and math.isfinite(r[k]), (name, k, r)
    assert {r["name"] for r in saved["sections"]["quality"]} == {"epsilon", "qhull"}
    assert [r["devices"] for r in saved["sections"]["device_scaling"]] == [1, 2]
    assert [r["chains"] for r in saved["sections"]["chain_scaling"]] == [16, 64]


@pytest.mark.slow
def test_device_sweep_in_a_subprocess():
    rows = bench.bench_device_scaling_subprocess(2, chains=16, steps=10, min_seconds=0.05)
    assert [r["devices"] for r in rows] == [1, 2]
    assert all(r["subprocess"] and "error" not in r and r["efficiency"] > 0 for r in rows)
    assert "share" in rows[0]["note"]


def test_cli_bench_suite_arguments(tmp_path, monkeypatch):
    from atr_jax import cli

    seen = {}

    def fake(size, out, options):
        seen.update(size=size, out=out, options=options)
        return {"files": ["results.json"], "wall_s": 0.0}

    monkeypatch.setattr(bench, "run_suite", fake)
    argv = ["bench", "suite", "--size", "tiny", "--out", str(tmp_path), "--max-chains", "1000"]
    assert cli.main([*argv, "--devices", "2"]) == 0
    assert seen == {
        "size": "tiny",
        "out": str(tmp_path),
        "options": bench.SuiteOptions(max_chains=1000, devices=2),
    }
