"""Refactors keep results: the seeded smoke and cpu runs give the reports recorded before.

``tests/data/identity_smoke.json`` and ``identity_cpu.json`` hold a run's results (its report
without wall times and provenance, the kept grasps of every iteration, every planned energy
and the per-iteration solutions) recorded at a commit before a change of structure (issue
17). A change that is meant to move code, not results, must reproduce them exactly on the
machine they were recorded on. float32 rounding differs between CPU models and XLA versions
and the annealing amplifies it, so elsewhere the test says so and is skipped.

Re-record after an intended change of results:
``python tests/test_identity.py smoke`` (and ``cpu``; the cpu preset takes ~7 min).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from conftest import fingerprint

DATA = Path(__file__).parent / "data"
# Report keys added after the records were made (issue 18: any hand); for the paper hand they
# must say so, and the rest of the report must be the record's.
ADDED = ("dof_names", "hand")
ADDED_CONFIG = ("hand",)


def _split_added(report: dict) -> tuple[dict, dict]:
    report = dict(report)
    added = {k: report.pop(k) for k in ADDED if k in report}
    config = dict(report["config"])
    added.update({f"config.{k}": config.pop(k) for k in ADDED_CONFIG if k in config})
    report["config"] = config
    return report, added


def _machine() -> dict:
    from atr_jax import provenance

    return {"cpu_model": provenance.cpu_model(), "jax": provenance.versions()["jax"]}


def _run(preset: str, out: Path) -> dict:
    from atr_jax import cli

    # the records are the XLA planner's (the reference; the fused planner has its own tests)
    argv = ["run", "--preset", preset, "--out", str(out), "--quiet", "--planner", "xla"]
    assert cli.main(argv) == 0
    return fingerprint(out)


def _check(preset: str, tmp_path: Path) -> None:
    want = json.loads((DATA / f"identity_{preset}.json").read_text())
    if want["recorded_on"] != _machine():
        pytest.skip(f"record made on {want['recorded_on']}, this machine is {_machine()}")
    got = _run(preset, tmp_path / "run")
    from atr_jax import hand

    report, added = _split_added(got["report"])
    assert added["dof_names"] == list(hand.DOF_NAMES)
    assert added["hand"]["mjcf"] is None and added["hand"]["name"] == "paper"
    assert added["config.hand"] is None
    assert report == _split_added(want["results"]["report"])[0], f"{preset}: report changed"
    for part in ("grasps", "energies", "solutions"):
        assert got[part] == want["results"][part], f"{preset}: {part} changed"


def test_smoke_identical_to_record(tmp_path):
    _check("smoke", tmp_path)


@pytest.mark.slow
def test_cpu_identical_to_record(tmp_path):
    _check("cpu", tmp_path)


if __name__ == "__main__":  # re-record: python tests/test_identity.py smoke|cpu [RUN_DIR]
    import os
    import tempfile

    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    os.environ.setdefault("MUJOCO_GL", "disable")
    preset = sys.argv[1]
    if len(sys.argv) > 2:  # an existing run folder of that preset
        results = fingerprint(Path(sys.argv[2]))
    else:
        results = _run(preset, Path(tempfile.mkdtemp()) / "run")
    rec = {"recorded_on": _machine(), "preset": preset, "results": results}
    (DATA / f"identity_{preset}.json").write_text(json.dumps(rec) + "\n")
    print(f"recorded {DATA / f'identity_{preset}.json'}")
