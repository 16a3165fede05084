"""The ATR loop's checkpoint (``checkpoint.json``): save, load and verify.

A checkpoint holds the run's config and its state after every completed iteration (the report
rows, the kept solutions, the energies, the next design). :func:`save` writes it atomically
with a format version and a SHA-256 of its content. :func:`load` reads it back only if it is
whole and consistent, else raises :class:`CheckpointError` (a ``ValueError``: the CLI prints
one line and exits 2) naming the file and the first inconsistency found:

* the file: readable, valid JSON (a truncated file is not), an object with ``config`` and
  ``state``;
* the content hash (a hand-edited metric or limit changes it);
* the schema: the config is a valid :class:`~atr_jax.config.RunConfig`, every state field and
  report row has its type and shape;
* the history: row 0 is the original hand (Table I), and every later design is re-derived
  from its predecessor's kept solutions by the pure step :func:`atr_jax.atr_step.demote`
  (limits, initial posture and demoted DOFs); each row's quality fraction, mean energy,
  levels and counts are recomputed from its energies and design; the stopping rule holds
  (only the last row may miss ``min_fraction``).

Checkpoints written before the hash existed (no ``version``) are read by ``atr-jax analyse``
(``require_hash=False``: every other check still applies) but not resumed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np

from atr_jax import config as config_lib
from atr_jax.fileio import atomic_write, json_default

FORMAT = "atr-jax checkpoint"
VERSION = 2
# Re-derived limits may differ from a checkpoint's by float32 rounding when the run was made
# on another device (GPU vs CPU reductions); a changed design differs by far more.
LIMIT_TOL = 1e-5
_DESIGN_KEYS = ("lower", "upper", "init", "bound_lower", "bound_upper")


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not hold together (exit code 2)."""


def _canonical(payload: dict) -> bytes:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), default=json_default).encode()


def content_hash(config: dict, state: dict) -> str:
    """SHA-256 (hex) of the canonical JSON of ``{"config": config, "state": state}``."""
    return hashlib.sha256(_canonical({"config": config, "state": state})).hexdigest()


def save(path, config: config_lib.RunConfig | dict, state: dict) -> None:
    """Write the checkpoint of ``config`` and ``state`` atomically, with its content hash."""
    cfg = config.to_dict() if isinstance(config, config_lib.RunConfig) else config
    # the hash is of the JSON values (numpy scalars become numbers), which load() reads back
    plain = json.loads(json.dumps({"config": cfg, "state": state}, default=json_default))
    cfg, state = plain["config"], plain["state"]
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "sha256": content_hash(cfg, state),
        "config": cfg,
        "state": state,
    }
    atomic_write(path, json.dumps(doc, indent=1, default=json_default))


def load(path, require_hash: bool = True) -> dict:
    """Read and :func:`verify` a checkpoint; returns ``{"config": dict, "state": dict}``.

    Raises :class:`CheckpointError` naming ``path`` and the first problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint {str(path)!r}: cannot read it ({e})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise CheckpointError(
            f"checkpoint {str(path)!r}: not valid JSON (truncated or edited?): {e}"
        ) from None
    try:
        verify(doc, require_hash=require_hash)
    except ValueError as e:  # CheckpointError, or e.g. HandDesign's own checks
        raise CheckpointError(f"checkpoint {str(path)!r}: {e}") from None
    except (TypeError, KeyError, AttributeError, IndexError) as e:  # a field of the wrong shape
        raise CheckpointError(
            f"checkpoint {str(path)!r}: malformed content ({type(e).__name__}: {e})"
        ) from None
    return {"config": doc["config"], "state": doc["state"]}


def _need(ok, msg: str) -> None:
    if not ok:
        raise CheckpointError(msg)


def _is_num(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _vec(x, where: str, n: int = 24) -> np.ndarray:
    _need(
        isinstance(x, list) and len(x) == n and all(_is_num(v) and math.isfinite(v) for v in x),
        f"{where}: expected {n} finite numbers",
    )
    return np.asarray(x, np.float32)


def _matrix(x, where: str) -> np.ndarray:
    _need(isinstance(x, list), f"{where}: expected a list of joint vectors")
    for j, r in enumerate(x):
        _vec(r, f"{where}[{j}]")
    return np.asarray(x, np.float32).reshape(-1, 24)


def _close(a, b) -> bool:
    return np.allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), rtol=0, atol=LIMIT_TOL)


def _same_number(a, b, rtol: float = 1e-6) -> bool:
    if a is None or b is None:
        return a is None and b is None
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=rtol, abs_tol=1e-9)


def saved_config(d) -> config_lib.RunConfig:
    """The :class:`RunConfig` of a checkpoint's ``config`` dict (fields it lacks, written before
    they existed, take their defaults, as in :func:`atr_jax.config.result_differences`)."""
    _need(isinstance(d, dict), f"config: expected an object, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(config_lib.RunConfig)}
    unknown = sorted(set(d) - names)
    _need(not unknown, f"config: unknown key {unknown[0]!r}" if unknown else "")
    d = dict(d)
    if "objects" in d:
        _need(
            isinstance(d["objects"], list), f"config.objects: expected a list, got {d['objects']!r}"
        )
        d["objects"] = tuple(d["objects"])
    try:
        return dataclasses.replace(config_lib.RunConfig(), **d).validate()
    except ValueError as e:
        raise CheckpointError(str(e)) from None


def verify(doc, require_hash: bool = True) -> None:
    """Check a parsed checkpoint (see the module docstring); raises :class:`CheckpointError`
    with the first inconsistency (without the file name: :func:`load` adds it)."""
    _need(isinstance(doc, dict), f"expected a JSON object, got {type(doc).__name__}")
    for k in ("config", "state"):
        _need(k in doc, f"missing key {k!r}")
    _need(
        "version" in doc or not require_hash,
        "no format version or content hash (written by an atr-jax before checkpoints were "
        "verified): it can be analysed, not resumed; start the run again",
    )
    if "version" in doc:
        _need(
            doc.get("format") == FORMAT, f"format: expected {FORMAT!r}, got {doc.get('format')!r}"
        )
        _need(
            doc.get("version") == VERSION,
            f"version: expected {VERSION}, got {doc.get('version')!r}",
        )
        _need(isinstance(doc.get("sha256"), str), "sha256: missing content hash")
        try:
            digest = content_hash(doc["config"], doc["state"])
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"content cannot be hashed ({e})") from None
        _need(
            digest == doc["sha256"],
            "content hash mismatch: the file was changed after it was written "
            f"(sha256 {digest[:12]}... != recorded {doc['sha256'][:12]}...)",
        )
    cfg = saved_config(doc["config"])
    verify_state(doc["state"], cfg, require_energies="version" in doc)


def design_at(row: dict):
    """The design of a report row (its limits and initial posture; Table I's bounds)."""
    from atr_jax import hand as hand_lib

    return hand_lib.design_from_arrays(row["lower"], row["upper"], row["init"])


def finite_mean(x: np.ndarray) -> float:
    """Mean of the finite values (a row's mean energy; NaN when none is finite)."""
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


def verify_state(state, cfg: config_lib.RunConfig, require_energies: bool = True) -> None:
    """Schema and history checks of a checkpoint's ``state`` against its config ``cfg``."""
    import jax.numpy as jnp

    from atr_jax import atr_step
    from atr_jax import hand as hand_lib

    _need(isinstance(state, dict), f"state: expected an object, got {type(state).__name__}")
    for k, types in (
        ("rows", list),
        ("solutions", dict),
        ("grasps", dict),
        ("design", dict),
        ("pending_demoted", list),
        ("min_complexity", int | type(None)),
        ("stopped_because", str | type(None)),
        ("seconds", int | float),
    ):
        _need(k in state, f"state: missing key {k!r}")
        _need(
            isinstance(state[k], types) and not isinstance(state[k], bool),
            f"state.{k}: unexpected type {type(state[k]).__name__}",
        )
    rows = state["rows"]
    energies = state.get("energies")
    if require_energies or energies is not None:
        _need(isinstance(energies, dict), "state: missing key 'energies'")
    for k in _DESIGN_KEYS:
        _vec(state["design"].get(k), f"state.design.{k}")
    _need(
        all(isinstance(i, int) and 0 <= i < 24 for i in state["pending_demoted"]),
        "state.pending_demoted: expected DOF indices 0..23",
    )
    base = hand_lib.paper_hand()
    for k in ("bound_lower", "bound_upper"):
        _need(
            _close(state["design"][k], getattr(base, k)),
            f"state.design.{k}: not the hand's joint bounds (Table I)",
        )
    _need(
        len(rows) <= cfg.max_iterations + 1,
        f"state.rows: {len(rows)} rows, more than max_iterations + 1 = {cfg.max_iterations + 1}",
    )
    _need(rows or state["stopped_because"] is None, "state.stopped_because: set with no rows")
    params = atr_step.DemotionParams().replace(
        energy_threshold=jnp.float32(cfg.energy_threshold),
        min_fraction=jnp.float32(cfg.min_fraction),
    )
    n_pool = len(cfg.objects) * cfg.top_k
    expected = base  # the design row i must have
    expected_demoted: list[int] = []
    min_complexity = None
    for i, row in enumerate(rows):
        where = f"state.rows[{i}]"
        _need(isinstance(row, dict), f"{where}: expected an object")
        for k in (
            "index",
            "lower",
            "upper",
            "init",
            "demoted",
            "levels",
            "quality_fraction",
            "mean_energy",
            "n_planned",
            "n_force_closure",
            "active_dofs",
            "aggregate_range_rad",
            "objects",
        ):
            _need(k in row, f"{where}: missing key {k!r}")
        _need(row["index"] == i, f"{where}.index: expected {i}, got {row['index']!r}")
        for k in ("lower", "upper", "init"):
            got = _vec(row[k], f"{where}.{k}")
            _need(
                _close(got, getattr(expected, k)),
                f"{where}.{k}: not the design "
                + ("of Table I" if i == 0 else f"that demoting design {i - 1} gives")
                + f" (DOF {int(np.argmax(np.abs(got - np.asarray(getattr(expected, k)))))})",
            )
        _need(
            row["demoted"] == expected_demoted,
            f"{where}.demoted: {row['demoted']!r}, but demoting design {i - 1} demotes "
            f"{expected_demoted!r}"
            if i
            else f"{where}.demoted: expected [], got {row['demoted']!r}",
        )
        design = design_at(row)
        rng = np.asarray(design.motion_range, np.float64)
        _need(
            row["levels"] == np.asarray(atr_step.levels(design, params)).astype(int).tolist(),
            f"{where}.levels: do not match the design's ranges",
        )
        _need(
            row["active_dofs"] == int((rng > atr_step.RANGE_TOL).sum()),
            f"{where}.active_dofs: does not match the design",
        )
        _need(
            _is_num(row["aggregate_range_rad"])
            and _same_number(row["aggregate_range_rad"], float(rng.sum())),
            f"{where}.aggregate_range_rad: does not match the design",
        )
        if energies is not None:
            e = energies.get(str(i))
            n = len(cfg.objects) * cfg.n_chains
            _need(
                isinstance(e, list) and len(e) == n and all(_is_num(v) for v in e),
                f"state.energies[{i}]: expected {n} numbers",
            )
            e = np.asarray(e, np.float32)
            _need(row["n_planned"] == n, f"{where}.n_planned: expected {n}")
            _need(
                _is_num(row["quality_fraction"])
                and _same_number(row["quality_fraction"], float(np.mean(e < cfg.energy_threshold))),
                f"{where}.quality_fraction: {row['quality_fraction']!r} is not the fraction of "
                f"its energies below {cfg.energy_threshold}",
            )
            _need(
                _is_num(row["mean_energy"]) and _same_number(row["mean_energy"], finite_mean(e)),
                f"{where}.mean_energy: {row['mean_energy']!r} is not the mean of its energies",
            )
            per = row["objects"]
            _need(
                isinstance(per, dict) and list(per) == list(cfg.objects),
                f"{where}.objects: expected the config's objects",
            )
            for j, name in enumerate(cfg.objects):
                eo = e[j * cfg.n_chains : (j + 1) * cfg.n_chains]
                m = per[name]
                _need(
                    isinstance(m, dict)
                    and _is_num(m.get("quality_fraction"))
                    and _same_number(
                        m["quality_fraction"], float(np.mean(eo < cfg.energy_threshold))
                    )
                    and _is_num(m.get("mean_energy"))
                    and _same_number(m["mean_energy"], finite_mean(eo)),
                    f"{where}.objects.{name}: metrics do not match its energies",
                )
        sol = _matrix(state["solutions"].get(str(i)), f"state.solutions[{i}]")
        _need(len(sol) <= n_pool, f"state.solutions[{i}]: {len(sol)} rows, more than {n_pool}")
        n_kept = sum(m.get("n_kept", -1) for m in row["objects"].values() if isinstance(m, dict))
        _need(
            n_kept == len(sol),
            f"{where}.objects: n_kept sums to {n_kept}, "
            f"but state.solutions[{i}] has {len(sol)} rows",
        )
        _need(_is_num(row["quality_fraction"]), f"{where}.quality_fraction: not a number")
        met = row["quality_fraction"] >= cfg.min_fraction
        last = i == len(rows) - 1
        if met:
            min_complexity = i
        going_on = (
            met
            and i < cfg.max_iterations
            and len(sol) > 0
            and bool(np.any(rng > atr_step.RANGE_TOL))
        )
        if not last:
            _need(going_on, f"{where}: the run should have stopped here (stopping rule)")
        if going_on:
            pool = jnp.zeros((n_pool, 24), jnp.float32).at[: len(sol)].set(jnp.asarray(sol))
            expected, demoted = atr_step.demote(
                design,
                pool,
                n_demote=cfg.n_demote,
                mask=jnp.arange(n_pool) < len(sol),
                variant=cfg.utility_variant,
                params=params,
            )
            expected_demoted = list(atr_step.demoted_indices(demoted))
        else:
            expected = design
        if last:
            stopped = state["stopped_because"] is not None
            _need(
                stopped != going_on,
                "state.stopped_because: "
                + (
                    "set, but the stopping rule had not fired"
                    if stopped
                    else "not set, but the stopping rule fired"
                ),
            )
    if rows:
        _need(
            state["min_complexity"] == min_complexity,
            f"state.min_complexity: {state['min_complexity']!r}, expected {min_complexity!r}",
        )
    for k in ("lower", "upper", "init"):
        _need(
            _close(state["design"][k], getattr(expected, k)),
            f"state.design.{k}: not the design that demoting the last row gives",
        )
    _need(
        state["pending_demoted"] == expected_demoted,
        f"state.pending_demoted: {state['pending_demoted']!r}, expected {expected_demoted!r}",
    )
    n_rows = len(rows)
    _need(
        set(state["solutions"]) <= {str(i) for i in range(n_rows)},
        "state.solutions: an iteration with no row",
    )
