"""Refactors keep results: the seeded smoke and cpu runs give the reports recorded before.

``tests/data/identity_smoke.json`` and ``identity_cpu.json`` hold a run's results (its report
without wall times and provenance, the kept grasps of every iteration, every planned energy
and the per-iteration solutions) recorded at a commit before a change of structure. A change that is meant to move code, not results, must reproduce them exactly on the
machine they were recorded on. float32 rounding differs between CPU models, vector
instruction sets and XLA versions, and the annealing amplifies it, so a preset may have one
record per machine (``identity_smoke.json`` was made on an Intel Xeon before that
change; ``identity_smoke-amd-epyc-*.json`` on an AMD EPYC VM at eed391d, with no change of results
intended since); where none matches, the test says so and is skipped.

Re-record after an intended change of results (writes this machine's record; keep the others
only where they were re-made too, or delete them):
``python tests/test_identity.py smoke`` (and ``cpu``; the cpu preset takes ~7 min).
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

import pytest
from conftest import fingerprint

DATA = Path(__file__).parent / "data"
# Report keys added after the records were made (any hand); for the paper hand they
# must say so, and the rest of the report must be the record's.
ADDED = ("dof_names", "hand", "energy_threshold")
ADDED_CONFIG = ("hand", "posture", "search", "refine_steps", "refine_learning_rate")
# Config settings that nest after the records were made: the records have their flat names
# (``hold_check``), a run writes a table (``"hold": {"check": ...}``); compared in the flat form.
NESTED_CONFIG = ("hold",)
# rows' and objects' survival statistics of planning time, chains without a legal state
ADDED_ROW = frozenset({"survival", "n_no_legal_state"})


def _split_added(report: dict) -> tuple[dict, dict]:
    from atr_jax.reports.report import without_keys

    report = dict(report)
    added = {k: [it.get(k) for it in report["iterations"]] for k in ADDED_ROW}
    report["iterations"] = without_keys(report["iterations"], ADDED_ROW)
    added.update({k: report.pop(k) for k in ADDED if k in report})
    config = dict(report["config"])
    added.update({f"config.{k}": config.pop(k) for k in ADDED_CONFIG if k in config})
    for group in NESTED_CONFIG:
        if isinstance(config.get(group), dict):
            config.update({f"{group}_{k}": v for k, v in config.pop(group).items()})
    report["config"] = config
    return report, added


def _vector_isa() -> list[str]:
    """The CPU's vector instruction-set flags (what XLA's CPU code generation picks from)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    flags = next(
        (ln.split(":", 1)[1].split() for ln in text.splitlines() if ln.startswith("flags")), []
    )
    return sorted(f for f in set(flags) if f.startswith(("avx", "fma", "f16c", "amx")))


def _machine() -> dict:
    from atr_jax.util import provenance

    return {
        "cpu_model": provenance.cpu_model(),
        "jax": provenance.versions()["jax"],
        "vector_isa": _vector_isa(),
        # the hold check runs on MuJoCo's C simulator: another version may move its verdicts
        "mujoco": provenance.versions()["mujoco"],
    }


def _same_machine(recorded_on: dict, machine: dict) -> bool:
    """A record made where every key it names equals this machine's (older records do not
    name the instruction set)."""
    return all(machine.get(k) == v for k, v in recorded_on.items())


def _records(preset: str) -> dict[Path, dict]:
    """Every record of ``preset`` (``identity_{preset}.json``, ``identity_{preset}-*.json``)."""
    files = sorted(DATA.glob(f"identity_{preset}.json")) + sorted(
        DATA.glob(f"identity_{preset}-*.json")
    )
    return {f: json.loads(f.read_text()) for f in files}


def _own_record(records: dict[Path, dict], machine: dict) -> Path | None:
    """The record among ``records`` made on ``machine``, if any."""
    return next((f for f, r in records.items() if _same_machine(r["recorded_on"], machine)), None)


def _record_path(preset: str) -> Path:
    """This machine's record of ``preset``: the one made here, else a new file named for it."""
    m = _machine()
    slug = re.sub(r"[^a-z0-9]+", "-", f"{m['cpu_model']} jax {m['jax']}".lower()).strip("-")
    return _own_record(_records(preset), m) or DATA / f"identity_{preset}-{slug}.json"


def _run(preset: str, out: Path) -> dict:
    from atr_jax import cli

    # the records are the XLA planner's (the reference; the fused planner has its own tests)
    argv = ["run", "--preset", preset, "--out", str(out), "--quiet", "--planner", "xla"]
    assert cli.main(argv) == 0
    return fingerprint(out)


def _check(preset: str, tmp_path: Path) -> None:
    records, machine = _records(preset), _machine()
    assert records, f"no identity record of {preset}"
    own = _own_record(records, machine)
    if own is None:
        made = [r["recorded_on"] for r in records.values()]
        pytest.skip(f"records made on {made}, this machine is {machine}")
    want = records[own]
    got = _run(preset, tmp_path / "run")
    from atr_jax.model import hand

    report, added = _split_added(got["report"])
    assert added["dof_names"] == list(hand.DOF_NAMES)
    assert added["hand"]["mjcf"] is None and added["hand"]["name"] == "paper"
    assert added["config.hand"] is None
    assert added["config.posture"] == "dof"  # the records' posture space
    assert added["config.search"] == "anneal"  # and their search (refine_* unused by it)
    energies = got["energies"]
    for it, n_none in zip(got["report"]["iterations"], added["n_no_legal_state"], strict=True):
        assert n_none == sum(not math.isfinite(e) for e in energies[str(it["index"])])
    threshold = got["report"]["config"]["energy_threshold"]
    assert added["energy_threshold"] == {"setting": threshold, "value": threshold}
    for it, surv in zip(got["report"]["iterations"], added["survival"], strict=True):
        assert surv["reached_share"] == it["reached_threshold_fraction"]
        assert surv["median_steps_reached"] == it["median_steps_to_threshold"]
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
    path = _record_path(preset)
    path.write_text(json.dumps(rec) + "\n")
    print(f"recorded {path}")
