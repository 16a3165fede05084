"""The ATR loop's checkpoint (``checkpoint.json``): save, load and verify.

A checkpoint holds the run's config and its state after every completed iteration (the report
rows, the kept solutions, the energies, the next design). :func:`save` writes it atomically
with a format version and a SHA-256 of its content. :func:`load` reads it back only if it is
whole and consistent, else raises :class:`CheckpointError` (a ``ValueError``: the CLI prints
one line and exits 2) naming the file and the first inconsistency found:

* the file: readable, valid JSON (a truncated file is not), an object with ``config`` and
  ``state``;
* the content hash (a hand-edited metric or limit changes it), and the keyed hash: an
  HMAC-SHA256 by the run's secret (``.atr-jax-key`` beside the checkpoint, 0600), so a
  checkpoint edited and re-hashed by someone without the key is refused (the force closures,
  epsilons and hold results of the kept grasps are not recomputed);
* the schema: the config is a valid :class:`~atr_jax.atr.config.RunConfig`, every state field and
  report row has its type and shape;
* the history, replayed with the loop's own transitions (:mod:`atr_jax.atr.loop`): row 0 is the
  original hand (Table I), every later design is what :func:`atr_jax.atr.loop.conclude` derives
  from its predecessor's kept solutions (limits, initial posture and demoted DOFs), each
  row's quality fraction, mean energy, levels and counts are recomputed from its energies and
  design, and the stopping rule, the stopping point and the minimum-complexity design are the
  replayed loop's.

Checkpoints written before the hash existed (no ``version``) are read by ``atr-jax analyse``
(``require_hash=False``: every other check still applies) but not resumed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import json
import math
import secrets
from pathlib import Path

import numpy as np

from atr_jax.atr import config as config_lib
from atr_jax.atr import loop
from atr_jax.util import fileio
from atr_jax.util.fileio import atomic_write, json_default

CHECKPOINT = "checkpoint.json"  # in the run's output folder
FORMAT = "atr-jax checkpoint"
VERSION = 2
# Re-derived limits may differ from a checkpoint's by float32 rounding when the run was made
# on another device (GPU vs CPU reductions); a changed design differs by far more.
LIMIT_TOL = 1e-5


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not hold together (exit code 2)."""


def _canonical(payload: dict) -> bytes:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), default=json_default).encode()


def content_hash(config: dict, state: dict) -> str:
    """SHA-256 (hex) of the canonical JSON of ``{"config": config, "state": state}``."""
    return hashlib.sha256(_canonical({"config": config, "state": state})).hexdigest()


KEY_NAME = ".atr-jax-key"  # the run's secret (0600) beside its checkpoint


def run_key(folder, create: bool = False) -> bytes | None:
    """The run's secret: 32 random bytes in ``folder/.atr-jax-key`` (readable by its owner
    only), made with ``create`` when missing; None when there is none."""
    path = Path(folder) / KEY_NAME
    try:
        return bytes.fromhex(path.read_text().strip())
    except FileNotFoundError:
        if not create:
            return None
    except (OSError, ValueError) as e:
        raise CheckpointError(f"run key {str(path)!r}: cannot read it ({e})") from None
    key = secrets.token_bytes(32)
    atomic_write(path, key.hex() + "\n", mode=0o600)
    return key


def keyed_hash(key: bytes, config: dict, state: dict) -> str:
    """HMAC-SHA256 (hex) with the run's secret of the canonical JSON of the checkpoint."""
    return hmac.new(key, _canonical({"config": config, "state": state}), hashlib.sha256).hexdigest()


def save(path, config: config_lib.RunConfig | dict, state: loop.LoopState | dict) -> None:
    """Write the checkpoint of ``config`` and ``state`` (a loop state or its JSON form)
    atomically, with its content hash and its :func:`keyed_hash` by the run's secret
    (:func:`run_key`, made at the first save)."""
    cfg = config.to_dict() if isinstance(config, config_lib.RunConfig) else config
    if isinstance(state, loop.LoopState):
        state = state_to_json(state)
    # the hash is of the JSON values (numpy scalars become numbers), which load() reads back
    plain = json.loads(json.dumps({"config": cfg, "state": state}, default=json_default))
    cfg, state = plain["config"], plain["state"]
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "sha256": content_hash(cfg, state),
        "hmac": keyed_hash(run_key(Path(path).parent, create=True), cfg, state),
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
    except RecursionError:
        raise CheckpointError(
            f"checkpoint {str(path)!r}: nested too deeply (not a checkpoint)"
        ) from None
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
    _check_keyed(path, doc)
    return {"config": doc["config"], "state": doc["state"]}


def _check_keyed(path: Path, doc: dict) -> None:
    """A checkpoint of a folder with a run key must carry that key's hash; one with a keyed
    hash needs the key. Neither: a checkpoint of a version before the keys (accepted)."""
    key = run_key(path.parent)
    mac = doc.get("hmac")
    if key is None and mac is None:
        return
    where = f"checkpoint {str(path)!r}"
    if key is None:
        raise CheckpointError(f"{where}: keyed, but its run key {KEY_NAME} is missing")
    if not isinstance(mac, str):
        raise CheckpointError(f"{where}: not signed with its run's key {KEY_NAME} (replaced?)")
    if not hmac.compare_digest(mac, keyed_hash(key, doc["config"], doc["state"])):
        raise CheckpointError(
            f"{where}: keyed hash mismatch: the file was changed after the run wrote it"
        )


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


def _matrix(x, where: str, n: int = 24) -> np.ndarray:
    _need(isinstance(x, list), f"{where}: expected a list of joint vectors")
    for j, r in enumerate(x):
        _vec(r, f"{where}[{j}]", n)
    return np.asarray(x, np.float32).reshape(-1, n)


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
    they existed, take their defaults, as in :func:`atr_jax.atr.config.result_differences`)."""
    _need(isinstance(d, dict), f"config: expected an object, got {type(d).__name__}")
    try:
        d = config_lib.nest_keys(d)  # legacy flat keys (hold_check) as the nested settings
    except ValueError as e:
        raise CheckpointError(str(e)) from None
    names = {f.name for f in dataclasses.fields(config_lib.RunConfig)}
    unknown = sorted(set(d) - names)
    _need(not unknown, f"config: unknown key {unknown[0]!r}" if unknown else "")
    if "objects" in d:
        _need(
            isinstance(d["objects"], list), f"config.objects: expected a list, got {d['objects']!r}"
        )
    try:
        # names and mesh tables (paths saved absolute), the [hand] table (mjcf saved absolute)
        # or None (the paper hand), nested settings' tables
        cfg = config_lib.with_fields(config_lib.RunConfig(), d)
        return cfg.validate(files=False)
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


# ----------------------------------------------------------------------------- the state's JSON
# The checkpoint's ``state`` is :class:`atr_jax.atr.loop.LoopState` as JSON values. Keys that
# states written by older versions lack (energies, preshapes, chain records, digests, calls)
# read as empty.

_STATE_TYPES = (
    ("rows", list),
    ("solutions", dict),
    ("grasps", dict),
    ("design", dict),
    ("pending_demoted", list),
    ("min_complexity", int | type(None)),
    ("stopped_because", str | type(None)),
    ("seconds", int | float),
)
_OPTIONAL_TYPES = (
    ("preshapes", dict),
    ("chains", dict),
    ("mesh_sha256", dict),
    ("setup_seconds", list),
    ("provenance", list),
    ("energy_threshold", int | float),
)


def state_to_json(state: loop.LoopState) -> dict:
    """The JSON form of a loop state (the checkpoint's ``state``)."""
    doc = {f.name: getattr(state, f.name) for f in dataclasses.fields(state)}
    for k in ("rows", "pending_demoted", "setup_seconds", "provenance"):
        doc[k] = list(doc[k])
    for k in ("energy_threshold", "energies"):
        if doc[k] is None:
            del doc[k]
    return doc


def state_from_json(doc, require_energies: bool = True) -> loop.LoopState:
    """The loop state of a checkpoint's ``state`` (its fields' types checked; raises
    :class:`CheckpointError` naming the first wrong one)."""
    _need(isinstance(doc, dict), f"state: expected an object, got {type(doc).__name__}")
    for k, types in (*_STATE_TYPES, *_OPTIONAL_TYPES):
        required = (k, types) in _STATE_TYPES
        _need(k in doc or not required, f"state: missing key {k!r}")
        v = doc.get(k)
        _need(
            (v is None and not required) or (isinstance(v, types) and not isinstance(v, bool)),
            f"state.{k}: unexpected type {type(v).__name__}",
        )
    energies = doc.get("energies")
    if require_energies or energies is not None:
        _need(isinstance(energies, dict), "state: missing key 'energies'")
    return loop.LoopState(
        rows=tuple(doc["rows"]),
        design=doc["design"],
        pending_demoted=tuple(doc["pending_demoted"]),
        min_complexity=doc["min_complexity"],
        stopped_because=doc["stopped_because"],
        seconds=float(doc["seconds"]),
        solutions=doc["solutions"],
        preshapes=doc.get("preshapes") or {},
        energies=energies,
        chains=doc.get("chains") or {},
        grasps=doc["grasps"],
        energy_threshold=doc.get("energy_threshold"),
        mesh_sha256=doc.get("mesh_sha256") or {},
        setup_seconds=tuple(doc.get("setup_seconds") or ()),
        provenance=tuple(doc.get("provenance") or ()),
    )


def read(path, require_hash: bool = True) -> tuple[dict, loop.LoopState]:
    """:func:`load` a checkpoint: its config (a dict, as saved) and its loop state."""
    saved = load(path, require_hash=require_hash)
    return saved["config"], state_from_json(saved["state"], require_energies=False)


# ----------------------------------------------------------------------------- verification


def verify_state(doc, cfg: config_lib.RunConfig, require_energies: bool = True) -> loop.LoopState:
    """Schema and history checks of a checkpoint's ``state`` against its config ``cfg``: the
    loop's own transitions (:func:`atr_jax.atr.loop.conclude`) are replayed over its rows from the
    hand's original design, and every row and the state must be what they give."""
    state = state_from_json(doc, require_energies)
    base = cfg.hand_design()  # the original design (the paper hand: Table I)
    _verify_fields(state, cfg, base)
    threshold = _verified_threshold(state, cfg)
    rule = loop.Rule(cfg, loop.demotion_params(cfg, threshold), threshold)
    replay, expected = loop.new_state(base), base
    for i, row in enumerate(state.rows):
        _need(replay.live, f"state.rows[{i - 1}]: the run should have stopped here (stopping rule)")
        design = _verify_row(row, i, expected, replay, base, rule)
        _verify_energies(state, row, i, cfg, threshold)
        kept = _verify_kept(state, row, i, cfg, len(base.names))
        replay, expected = loop.conclude(replay, row, kept, design, rule)
    _verify_end(state, replay, expected)
    return state


def _verify_fields(state: loop.LoopState, cfg: config_lib.RunConfig, base) -> None:
    """The state's next design and demoted DOFs have the hand's shape and bounds."""
    n_dof = len(base.names)
    for k in loop.DESIGN_KEYS:
        _vec(state.design.get(k), f"state.design.{k}", n_dof)
    _need(
        all(isinstance(i, int) and 0 <= i < n_dof for i in state.pending_demoted),
        f"state.pending_demoted: expected DOF indices 0..{n_dof - 1}",
    )
    for k in ("bound_lower", "bound_upper"):
        _need(
            _close(state.design[k], getattr(base, k)),
            f"state.design.{k}: not the hand's joint bounds (Table I)",
        )
    n_rows = len(state.rows)
    _need(
        n_rows <= cfg.max_iterations + 1,
        f"state.rows: {n_rows} rows, more than max_iterations + 1 = {cfg.max_iterations + 1}",
    )
    _need(n_rows or state.live, "state.stopped_because: set with no rows")


_ROW_KEYS = (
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
)


def _verify_row(row, i: int, expected, replay: loop.LoopState, base, rule: loop.Rule):
    """Row ``i`` is the design the replayed loop plans next (``expected``, demoting
    ``replay.pending_demoted``), with its levels and range sums. Returns the row's design."""
    from atr_jax.atr import demotion

    where = f"state.rows[{i}]"
    _need(isinstance(row, dict), f"{where}: expected an object")
    for k in _ROW_KEYS:
        _need(k in row, f"{where}: missing key {k!r}")
    _need(row["index"] == i, f"{where}.index: expected {i}, got {row['index']!r}")
    n_dof = len(base.names)
    for k in ("lower", "upper", "init"):
        got = _vec(row[k], f"{where}.{k}", n_dof)
        off = int(np.argmax(np.abs(got - np.asarray(getattr(expected, k)))))
        _need(
            _close(got, getattr(expected, k)),
            f"{where}.{k}: not the design "
            + ("of Table I" if i == 0 else f"that demoting design {i - 1} gives")
            + f" (DOF {off})",
        )
    want = list(replay.pending_demoted)
    _need(
        row["demoted"] == want,
        f"{where}.demoted: {row['demoted']!r}, but demoting design {i - 1} demotes {want!r}"
        if i
        else f"{where}.demoted: expected [], got {row['demoted']!r}",
    )
    design = design_at(row, base)
    rng = np.asarray(design.motion_range, np.float64)
    levels = np.asarray(demotion.levels(design, rule.params)).astype(int).tolist()
    _need(row["levels"] == levels, f"{where}.levels: do not match the design's ranges")
    _need(
        row["active_dofs"] == int((rng > demotion.RANGE_TOL).sum()),
        f"{where}.active_dofs: does not match the design",
    )
    _need(
        _is_num(row["aggregate_range_rad"])
        and _same_number(row["aggregate_range_rad"], float(rng.sum())),
        f"{where}.aggregate_range_rad: does not match the design",
    )
    _need(_is_num(row["quality_fraction"]), f"{where}.quality_fraction: not a number")
    return design


def _verify_energies(state: loop.LoopState, row: dict, i: int, cfg, threshold: float) -> None:
    """Row ``i``'s quality fraction and mean energy, overall and per object, recomputed from
    its planned energies (states written before energies were recorded are not checked)."""
    if state.energies is None:
        return
    where, n = f"state.rows[{i}]", len(cfg.objects) * cfg.n_chains
    e = state.energies.get(str(i))
    _need(
        isinstance(e, list) and len(e) == n and all(_is_num(v) for v in e),
        f"state.energies[{i}]: expected {n} numbers",
    )
    e = np.asarray(e, np.float32)
    _need(row["n_planned"] == n, f"{where}.n_planned: expected {n}")
    _need(
        _same_number(row["quality_fraction"], loop.quality_share(e, threshold)),
        f"{where}.quality_fraction: {row['quality_fraction']!r} is not the fraction of "
        f"its energies below {threshold}",
    )
    _need(
        _is_num(row["mean_energy"]) and _same_number(row["mean_energy"], loop.finite_mean(e)),
        f"{where}.mean_energy: {row['mean_energy']!r} is not the mean of its energies",
    )
    per = row["objects"]
    _need(
        isinstance(per, dict) and list(per) == list(cfg.object_names),
        f"{where}.objects: expected the config's objects",
    )
    for j, name in enumerate(cfg.object_names):
        eo, m = e[j * cfg.n_chains : (j + 1) * cfg.n_chains], per[name]
        _need(
            isinstance(m, dict)
            and _is_num(m.get("quality_fraction"))
            and _same_number(m["quality_fraction"], loop.quality_share(eo, threshold))
            and _is_num(m.get("mean_energy"))
            and _same_number(m["mean_energy"], loop.finite_mean(eo)),
            f"{where}.objects.{name}: metrics do not match its energies",
        )


def _verify_kept(state: loop.LoopState, row: dict, i: int, cfg, n_dof: int) -> np.ndarray:
    """Row ``i``'s kept solutions (at most the pool, as many as its objects' ``n_kept``) and
    chain records; returns the kept solutions."""
    sol = _matrix(state.solutions.get(str(i)), f"state.solutions[{i}]", n_dof)
    n_pool = len(cfg.objects) * cfg.top_k
    _need(len(sol) <= n_pool, f"state.solutions[{i}]: {len(sol)} rows, more than {n_pool}")
    _need(isinstance(row["objects"], dict), f"state.rows[{i}].objects: expected an object")
    n_kept = sum(m.get("n_kept", -1) for m in row["objects"].values() if isinstance(m, dict))
    _need(
        n_kept == len(sol),
        f"state.rows[{i}].objects: n_kept sums to {n_kept}, "
        f"but state.solutions[{i}] has {len(sol)} rows",
    )
    _verify_records(state, row, i, cfg, len(sol), n_dof)
    return sol


def _verify_end(state: loop.LoopState, replay: loop.LoopState, expected) -> None:
    """The state's stopping point, minimum-complexity design, next design and pending
    demotions are the replayed loop's."""
    if state.rows:
        _need(
            state.live == replay.live,
            "state.stopped_because: "
            + (
                "set, but the stopping rule had not fired"
                if replay.live
                else "not set, but the stopping rule fired"
            ),
        )
        _need(
            state.min_complexity == replay.min_complexity,
            f"state.min_complexity: {state.min_complexity!r}, expected {replay.min_complexity!r}",
        )
    for k in ("lower", "upper", "init"):
        _need(
            _close(state.design[k], getattr(expected, k)),
            f"state.design.{k}: not the design that demoting the last row gives",
        )
    want = list(replay.pending_demoted)
    _need(
        list(state.pending_demoted) == want,
        f"state.pending_demoted: {list(state.pending_demoted)!r}, expected {want!r}",
    )
    _need(
        set(state.solutions) <= {str(i) for i in range(state.n_done)},
        "state.solutions: an iteration with no row",
    )


def _verified_threshold(state: loop.LoopState, cfg: config_lib.RunConfig) -> float:
    """The threshold the rows were judged by: ``cfg``'s number, or its quantile of iteration 0's
    energies, which must be the recorded ``energy_threshold``."""
    recorded = state.energy_threshold
    if cfg.threshold_quantile is None:
        _need(
            recorded is None or _same_number(float(recorded), float(cfg.energy_threshold)),
            f"state.energy_threshold: {recorded!r}, but the config's is {cfg.energy_threshold}",
        )
        return float(cfg.energy_threshold)
    if not state.rows:
        _need(recorded is None, "state.energy_threshold: resolved with no iteration planned")
        return cfg.provisional_threshold
    first = (state.energies or {}).get("0")
    _need(
        isinstance(first, list),
        f"state.energies[0]: needed to resolve energy_threshold = {cfg.energy_threshold!r}",
    )
    want = cfg.resolve_threshold(np.asarray(first, np.float64))
    _need(
        _is_num(recorded) and _same_number(float(recorded), want),
        f"state.energy_threshold: {recorded!r} is not the {cfg.energy_threshold} of iteration "
        f"0's energies ({want!r})",
    )
    return want


def _verify_records(state: loop.LoopState, row: dict, i: int, cfg, n_kept: int, n_dof: int):
    """Row ``i``'s chain records and kept preshapes, where the state has them (states written
    before they were recorded have neither): their shapes, and the row's survival statistics
    recomputed from the records."""
    pre = state.preshapes.get(str(i))
    if pre is not None:
        got = _matrix(pre, f"state.preshapes[{i}]", n_dof)
        _need(len(got) == n_kept, f"state.preshapes[{i}]: {len(got)} rows, expected {n_kept}")
    rec = state.chains.get(str(i))
    if rec is None:
        return
    n = len(cfg.objects) * cfg.n_chains
    _need(isinstance(rec, dict), f"state.chains[{i}]: expected an object")
    for k in ("steps", "n_legal", "n_draws"):
        v = rec.get(k)
        _need(
            isinstance(v, list) and len(v) == n and all(isinstance(x, int) for x in v),
            f"state.chains[{i}].{k}: expected {n} integers",
        )
    steps, legal = np.asarray(rec["steps"]), np.asarray(rec["n_legal"])
    _need(
        bool(np.all((steps == -1) | ((steps >= 1) & (steps <= legal)))),
        f"state.chains[{i}].steps: a step outside 1..n_legal",
    )
    if "survival" in row:
        want = loop.survival_of(rec, max(cfg.n_iterations, 1))
        _need(
            isinstance(row["survival"], dict)
            and all(_same_number(row["survival"].get(k), v) for k, v in want.items()),
            f"state.rows[{i}].survival: does not match state.chains[{i}]",
        )


# ----------------------------------------------------------------------------- the run folder


MARKER = ".atr-jax-run"  # a run folder's own marker, written when the run starts
MARKER_FORMAT = "atr-jax run folder"


def write_marker(out_dir: Path) -> None:
    """Mark ``out_dir`` as an atr-jax run's folder (:data:`MARKER`, with the version)."""
    import atr_jax

    fileio.atomic_json(
        Path(out_dir) / MARKER, {"format": MARKER_FORMAT, "version": atr_jax.__version__}
    )


def has_marker(out_dir: Path) -> bool:
    """Whether ``out_dir`` holds a run's :data:`MARKER` (what :func:`write_marker` writes)."""
    try:
        d = json.loads((Path(out_dir) / MARKER).read_text())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(d, dict) and d.get("format") == MARKER_FORMAT


def check_out_dir(out_dir: Path, resume: bool) -> None:
    """Refuse an output directory that another run holds (its lock), or a non-empty one
    unless resuming (nothing is written on error). A run's folder is known by its own
    :data:`MARKER`, not by what its other files hold: a marked folder holding only the
    run's ``config.json`` (killed before its first checkpoint), or only the lock file or
    temp files of cut writes, holds no results, so a fresh run and ``resume`` both start the
    run there. An unmarked folder with any file (e.g. someone's ``config.json``) is refused,
    except for ``resume`` with a ``checkpoint.json`` (a run of a version before the marker;
    the checkpoint is verified)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"out: {str(out_dir)!r} exists and is not a directory")
    if not out_dir.is_dir():
        if resume:
            raise ValueError(f"resume: no {CHECKPOINT} in {str(out_dir)!r} (no such folder)")
        return
    holder = fileio.lock_holder(out_dir)
    if holder is not None:
        raise ValueError(
            f"out: {str(out_dir)!r} is in use by another atr-jax run ({holder}); wait for it "
            "to end or choose another --out"
        )
    names = sorted(p.name for p in out_dir.iterdir() if not fileio.is_scratch(p.name))
    marked = has_marker(out_dir)
    rest = [n for n in names if not (marked and n in (MARKER, KEY_NAME))]
    if not rest or (marked and rest == ["config.json"]):
        return
    if resume:
        if CHECKPOINT not in rest:
            raise ValueError(f"resume: no {CHECKPOINT} in {str(out_dir)!r}")
    elif marked:
        raise ValueError(f"out: {str(out_dir)!r} is not empty (use --resume to continue a run)")
    else:
        raise ValueError(
            f"out: {str(out_dir)!r} is not empty and not an atr-jax run's folder (no {MARKER}); "
            "choose another --out"
        )


def claim_out_dir(out_dir: Path, resume: bool) -> fileio.DirLock:
    """:func:`check_out_dir`, then lock ``out_dir`` for this process (creating it) and check
    again under the lock. ``release()`` the returned lock when the run ends; a folder the run
    wrote nothing into is removed again. Raises ``ValueError`` (another run holds it, it
    cannot be written, ...)."""
    check_out_dir(out_dir, resume)
    try:
        lock = fileio.lock_dir(out_dir)
    except OSError as e:
        raise ValueError(f"out: cannot write to {str(out_dir)!r} ({e.strerror or e})") from None
    try:
        check_out_dir(out_dir, resume)
        fileio.check_free_space(out_dir)  # a full disk: stop before the set-up, naming it
    except BaseException:
        lock.release()
        raise
    return lock


def check_mesh_files(state: loop.LoopState, cfg: config_lib.RunConfig) -> None:
    """Raise ``ValueError`` naming the file when a mesh file of ``cfg``'s objects or its hand's
    MJCF file differs from the one the run started with (its digest in ``state``; states
    written before digests were recorded are not checked)."""
    recorded = state.mesh_sha256
    hand_file = None if cfg.hand is None else str(cfg.hand.mjcf)
    for path, digest in run_digests(cfg).items():
        if recorded.get(path, digest) != digest:
            what = "hand file" if path == hand_file else "mesh file"
            raise ValueError(
                f"resume: {what} {path!r} changed since the run started (sha256 "
                f"{digest[:12]}... != recorded {recorded[path][:12]}...); start a new run"
            )


def resume_state(
    out_dir: Path, cfg: config_lib.RunConfig, resume: bool, log=print
) -> loop.LoopState | None:
    """The verified state of ``out_dir``'s checkpoint when resuming (None: start the run).
    Raises :class:`CheckpointError` for a bad checkpoint and ``ValueError`` for one written
    with a config whose results differ."""
    path = Path(out_dir) / CHECKPOINT
    if not resume:
        return None
    if not path.is_file():
        log(f"no {CHECKPOINT} in {out_dir} yet: starting the run")
        return None
    saved = load(path)
    diff = config_lib.result_differences(saved["config"], cfg)
    if diff:
        raise ValueError(
            "resume: the checkpoint was written with a different config (" + "; ".join(diff) + ")"
        )
    state = state_from_json(saved["state"])
    check_mesh_files(state, cfg)
    check_planner(state, cfg)
    log(f"resuming after iteration {state.n_done - 1}")
    return state


def check_planner(state: loop.LoopState, cfg, mesh=None) -> None:
    """Refuse to resume with another planner than the one the run's iterations so far used
    (their rows' ``planner``; rows before it was recorded were all planned by "xla"): a
    config's "auto" may resolve differently on another machine (a C++ compiler missing)."""
    from atr_jax.planning import planner

    used = {r.get("planner", "xla") for r in state.rows}
    if not used:
        return
    now = planner.resolve_planner(cfg.planner, mesh, cfg.hand)
    if used != {now}:
        raise ValueError(
            f"resume: the iterations so far were planned with planner {sorted(used)}, but "
            f"planner = {cfg.planner!r} resolves to {now!r} here; set planner = "
            f"{sorted(used)[0]!r} to go on with the same planner"
        )


def design_at(row: dict, base=None):
    """The design of a report row (its limits and initial posture) with the bounds and names
    of ``base``, the hand's original design (default: the paper hand, Table I)."""
    from atr_jax.model import hand

    if base is None:
        return hand.design_from_arrays(row["lower"], row["upper"], row["init"])
    return hand.design_from_arrays(
        row["lower"],
        row["upper"],
        row["init"],
        bound_lower=base.bound_lower,
        bound_upper=base.bound_upper,
        names=base.names,
    )


def run_digests(cfg: config_lib.RunConfig) -> dict[str, str]:
    """SHA-256 of every file a run reads besides the code: the mesh objects' files
    (:func:`atr_jax.model.objects.file_digests`) and the hand's MJCF file (its ``<include>``s and
    mesh assets are not hashed)."""
    from atr_jax.model import objects

    digests = objects.file_digests(cfg.objects)
    if cfg.hand is not None:
        path = str(cfg.hand.mjcf)
        digests[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return digests
