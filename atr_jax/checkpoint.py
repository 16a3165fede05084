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
import hmac
import json
import math
import secrets
from pathlib import Path

import numpy as np

from atr_jax import config as config_lib
from atr_jax import fileio, provenance
from atr_jax.fileio import atomic_write, json_default

CHECKPOINT = "checkpoint.json"  # in the run's output folder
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


def save(path, config: config_lib.RunConfig | dict, state: dict) -> None:
    """Write the checkpoint of ``config`` and ``state`` atomically, with its content hash and
    its :func:`keyed_hash` by the run's secret (:func:`run_key`, made at the first save)."""
    cfg = config.to_dict() if isinstance(config, config_lib.RunConfig) else config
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
    try:
        if "objects" in d:  # names and mesh tables (paths saved absolute)
            d["objects"] = config_lib.parse_objects(d["objects"])
        if "hand" in d:  # None (the paper hand) or the [hand] table (mjcf saved absolute)
            d["hand"] = config_lib.parse_hand(d["hand"])
        return dataclasses.replace(config_lib.RunConfig(), **d).validate(files=False)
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


# ----------------------------------------------------------------------------- the run's state
# The state is the loop's whole memory between iterations, as JSON values: the report rows,
# each iteration's kept solutions, planned energies and one grasp per object, the design the
# next iteration plans with and the DOFs its predecessor demoted, the stopping point, and the
# time and provenance of every call that ran (a resumed run may change machines or code).


def new_state(design, mesh_sha256: dict | None = None) -> dict:
    """The state before iteration 0, planning with ``design``; ``mesh_sha256``: the digests of
    the run's mesh and hand files (:func:`run_digests`), checked on resume."""
    return {
        "mesh_sha256": dict(mesh_sha256 or {}),
        "rows": [],
        "solutions": {},
        "energies": {},
        "grasps": {},
        "design": design_dict(design),
        "pending_demoted": [],
        "min_complexity": None,
        "stopped_because": None,
        "seconds": 0.0,
    }


def design_dict(d) -> dict:
    """A design's limits, initial posture and bounds as JSON lists (float32 values exactly)."""
    return {k: np.asarray(getattr(d, k), np.float64).tolist() for k in _DESIGN_KEYS}


def state_design(state: dict, names: tuple[str, ...] | None = None):
    """The design the state's next iteration plans with (``names``: the hand's DOF names,
    default the paper hand's)."""
    from atr_jax import hand as hand_lib

    arrays = (state["design"][k] for k in _DESIGN_KEYS)
    return hand_lib.design_from_arrays(*arrays, **({"names": names} if names else {}))


def begin_call(state: dict, setup_seconds: float) -> dict:
    """``state`` with this call's set-up time and provenance appended."""
    state["setup_seconds"] = [*state.get("setup_seconds", []), setup_seconds]
    state["provenance"] = [*state.get("provenance", []), provenance.provenance()]
    return state


def record(state: dict, row: dict, results, use, names) -> np.ndarray:
    """Append an evaluated iteration to ``state``: its report ``row``, the kept solutions
    (``use``: per object, the grasps that enter the utility index) and their preshapes, every
    planned energy and chain record (:func:`chain_records`) and the best kept grasp of each
    object. Returns the pooled kept solutions ``(n, n_dof)``."""
    from atr_jax.anneal import N_POSE

    i = str(row["index"])
    kept = np.concatenate([r.kept_q[m] for r, m in zip(results, use, strict=True)])
    pre = np.concatenate(
        [
            r.preshape_x[np.maximum(r.kept_index, 0)][m][:, N_POSE:]
            for r, m in zip(results, use, strict=True)
        ]
    )
    state["rows"].append(row)
    state["solutions"][i] = kept.tolist()
    # the same kept grasps' planned preshapes (the "preshape" solution) and every chain's
    # planning-time record, for re-analysis without re-planning
    state.setdefault("preshapes", {})[i] = pre.tolist()
    state.setdefault("chains", {})[i] = chain_records(results)
    state.setdefault("energies", {})[i] = np.concatenate([r.energies for r in results]).tolist()
    state["grasps"][i] = {
        name: {
            "q": r.grasp_q[r.kept_index[0]].tolist(),
            "wrist": r.grasp_wrist[r.kept_index[0]].tolist(),
            "epsilon": float(r.epsilon[r.kept_index[0]]),
            "energy": float(r.energies[r.kept_index[0]]),
        }
        for name, r in zip(names, results, strict=True)
        if r.kept_index[0] >= 0
    }
    return kept


def stop_reason(
    met: bool, row: dict, n_kept: int, design, cfg: config_lib.RunConfig, threshold: float
) -> str | None:
    """Why the run stops after the iteration of report ``row`` (None: it goes on). ``met``:
    its grasps met the quality criterion (:func:`atr_jax.atr_step.should_stop` is False);
    ``threshold``: the energy threshold in force (:func:`threshold_of`)."""
    from atr_jax import atr_step

    i = row["index"]
    if not met:
        return (
            f"quality fraction {row['quality_fraction']:.3f} < {cfg.min_fraction} "
            f"(energy < {threshold_label(cfg, threshold)}) at iteration {i}"
        )
    if i >= cfg.max_iterations:
        return f"reached max_iterations = {cfg.max_iterations}"
    if n_kept == 0:
        return f"no force-closure grasp kept at iteration {i}"
    if not np.any(np.asarray(design.motion_range) > atr_step.RANGE_TOL):
        return "every DOF is locked"
    return None


def demotion_params(cfg: config_lib.RunConfig, threshold: float | None = None):
    """The :class:`~atr_jax.atr_step.DemotionParams` of ``cfg`` (its stopping rule), with
    ``threshold`` the resolved energy threshold (default: ``cfg``'s number; a quantile not
    yet resolved gives :attr:`~atr_jax.config.RunConfig.provisional_threshold`)."""
    import jax.numpy as jnp

    from atr_jax import atr_step

    if threshold is None:
        threshold = cfg.provisional_threshold
    return atr_step.DemotionParams().replace(
        energy_threshold=jnp.float32(threshold),
        min_fraction=jnp.float32(cfg.min_fraction),
    )


def threshold_label(cfg: config_lib.RunConfig, threshold: float) -> str:
    """``15.0``, or ``quantile:0.72 = 10.21`` for a resolved quantile threshold."""
    if cfg.threshold_quantile is None:
        return f"{float(threshold)}"
    return f"{cfg.energy_threshold} = {float(threshold):.4g}"


def threshold_of(state: dict, cfg: config_lib.RunConfig) -> float | None:
    """The energy threshold in force for a run's ``state``: ``cfg``'s number, or for
    ``"quantile:Q"`` the value resolved from iteration 0's planned energies (recorded as
    ``state["energy_threshold"]``; None before iteration 0)."""
    if cfg.threshold_quantile is None:
        return float(cfg.energy_threshold)
    t = state.get("energy_threshold")
    return None if t is None else float(t)


def chain_records(results) -> dict:
    """Every planned chain's planning-time record, in object order (JSON lists): ``steps``
    (the legal iteration at which its best energy first fell below the threshold; -1 where it
    never did), ``n_legal`` (legal iterations run: the budget unless the draw cap ended it)
    and ``n_draws`` (neighbours drawn)."""
    cat = lambda f: np.concatenate([np.asarray(getattr(r, f)) for r in results])  # noqa: E731
    reached = cat("reached_threshold").astype(bool)
    return {
        "steps": np.where(reached, cat("steps_to_threshold"), -1).astype(int).tolist(),
        "n_legal": cat("n_legal").astype(int).tolist(),
        "n_draws": cat("n_draws").astype(int).tolist(),
    }


def survival_of(records: dict, budget: int) -> dict:
    """:func:`atr_jax.survival.chain_statistics` of :func:`chain_records` ``records``."""
    from atr_jax import survival

    steps = np.asarray(records["steps"], np.int64)
    return survival.chain_statistics(
        steps, steps >= 0, records["n_legal"], records["n_draws"], budget
    )


def next_design(design, kept: np.ndarray, cfg: config_lib.RunConfig, params):
    """The demoted design (:func:`atr_jax.atr_step.demote`) from an iteration's pooled kept
    solutions, padded to the pool's static size (objects x top_k) with a mask; returns
    ``(design, demoted DOF indices)``."""
    import jax.numpy as jnp

    from atr_jax import atr_step

    n_pool = len(cfg.objects) * cfg.top_k
    pool = jnp.zeros((n_pool, kept.shape[1]), jnp.float32)
    pool = pool.at[: len(kept)].set(jnp.asarray(kept, jnp.float32))
    new, demoted = atr_step.demote(
        design,
        pool,
        n_demote=cfg.n_demote,
        mask=jnp.arange(n_pool) < len(kept),
        variant=cfg.utility_variant,
        params=params,
    )
    return new, list(atr_step.demoted_indices(demoted))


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


def check_mesh_files(state: dict, cfg: config_lib.RunConfig) -> None:
    """Raise ``ValueError`` naming the file when a mesh file of ``cfg``'s objects or its hand's
    MJCF file differs from the one the run started with (its digest in ``state``; states
    written before digests were recorded are not checked)."""
    recorded = state.get("mesh_sha256")
    if recorded is None:
        return
    hand_file = None if cfg.hand is None else str(cfg.hand.mjcf)
    for path, digest in run_digests(cfg).items():
        if recorded.get(path, digest) != digest:
            what = "hand file" if path == hand_file else "mesh file"
            raise ValueError(
                f"resume: {what} {path!r} changed since the run started (sha256 "
                f"{digest[:12]}... != recorded {recorded[path][:12]}...); start a new run"
            )


def resume_state(out_dir: Path, cfg: config_lib.RunConfig, resume: bool, log=print) -> dict | None:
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
    check_mesh_files(saved["state"], cfg)
    check_planner(saved["state"], cfg)
    log(f"resuming after iteration {len(saved['state']['rows']) - 1}")
    return saved["state"]


def check_planner(state: dict, cfg, mesh=None) -> None:
    """Refuse to resume with another planner than the one the run's iterations so far used
    (their rows' ``planner``; rows before it was recorded were all planned by "xla"): a
    config's "auto" may resolve differently on another machine (a C++ compiler missing)."""
    from atr_jax import planner as planner_lib

    used = {r.get("planner", "xla") for r in state["rows"]}
    if not used:
        return
    now = planner_lib.resolve_planner(cfg.planner, mesh, cfg.hand)
    if used != {now}:
        raise ValueError(
            f"resume: the iterations so far were planned with planner {sorted(used)}, but "
            f"planner = {cfg.planner!r} resolves to {now!r} here; set planner = "
            f"{sorted(used)[0]!r} to go on with the same planner"
        )


def design_at(row: dict, base=None):
    """The design of a report row (its limits and initial posture) with the bounds and names
    of ``base``, the hand's original design (default: the paper hand, Table I)."""
    from atr_jax import hand as hand_lib

    if base is None:
        return hand_lib.design_from_arrays(row["lower"], row["upper"], row["init"])
    return hand_lib.design_from_arrays(
        row["lower"],
        row["upper"],
        row["init"],
        bound_lower=base.bound_lower,
        bound_upper=base.bound_upper,
        names=base.names,
    )


def run_digests(cfg: config_lib.RunConfig) -> dict[str, str]:
    """SHA-256 of every file a run reads besides the code: the mesh objects' files
    (:func:`atr_jax.objects.file_digests`) and the hand's MJCF file (its ``<include>``s and
    mesh assets are not hashed)."""
    from atr_jax import objects

    digests = objects.file_digests(cfg.objects)
    if cfg.hand is not None:
        path = str(cfg.hand.mjcf)
        digests[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return digests


def finite_mean(x: np.ndarray) -> float:
    """Mean of the finite values (a row's mean energy; NaN when none is finite)."""
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


def verify_state(state, cfg: config_lib.RunConfig, require_energies: bool = True) -> None:
    """Schema and history checks of a checkpoint's ``state`` against its config ``cfg``."""
    from atr_jax import atr_step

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
    base = cfg.hand_design()  # the original design (the paper hand: Table I)
    n_dof = len(base.names)
    for k in _DESIGN_KEYS:
        _vec(state["design"].get(k), f"state.design.{k}", n_dof)
    _need(
        all(isinstance(i, int) and 0 <= i < n_dof for i in state["pending_demoted"]),
        f"state.pending_demoted: expected DOF indices 0..{n_dof - 1}",
    )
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
    threshold = _verified_threshold(state, cfg, rows, energies)
    params = demotion_params(cfg, threshold)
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
            got = _vec(row[k], f"{where}.{k}", n_dof)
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
        design = design_at(row, base)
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
                and _same_number(row["quality_fraction"], float(np.mean(e < threshold))),
                f"{where}.quality_fraction: {row['quality_fraction']!r} is not the fraction of "
                f"its energies below {threshold}",
            )
            _need(
                _is_num(row["mean_energy"]) and _same_number(row["mean_energy"], finite_mean(e)),
                f"{where}.mean_energy: {row['mean_energy']!r} is not the mean of its energies",
            )
            per = row["objects"]
            _need(
                isinstance(per, dict) and list(per) == list(cfg.object_names),
                f"{where}.objects: expected the config's objects",
            )
            for j, name in enumerate(cfg.object_names):
                eo = e[j * cfg.n_chains : (j + 1) * cfg.n_chains]
                m = per[name]
                _need(
                    isinstance(m, dict)
                    and _is_num(m.get("quality_fraction"))
                    and _same_number(m["quality_fraction"], float(np.mean(eo < threshold)))
                    and _is_num(m.get("mean_energy"))
                    and _same_number(m["mean_energy"], finite_mean(eo)),
                    f"{where}.objects.{name}: metrics do not match its energies",
                )
        sol = _matrix(state["solutions"].get(str(i)), f"state.solutions[{i}]", n_dof)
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
        _verify_records(state, row, i, cfg, len(sol), n_dof)
        going_on = stop_reason(met, row, len(sol), design, cfg, threshold) is None
        if not last:
            _need(going_on, f"{where}: the run should have stopped here (stopping rule)")
        if going_on:
            expected, expected_demoted = next_design(design, sol, cfg, params)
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


def _verified_threshold(state: dict, cfg: config_lib.RunConfig, rows: list, energies) -> float:
    """The threshold the rows were judged by: ``cfg``'s number, or its quantile of iteration 0's
    energies, which must be the recorded ``state["energy_threshold"]``."""
    recorded = state.get("energy_threshold")
    if cfg.threshold_quantile is None:
        _need(
            recorded is None or _same_number(float(recorded), float(cfg.energy_threshold)),
            f"state.energy_threshold: {recorded!r}, but the config's is {cfg.energy_threshold}",
        )
        return float(cfg.energy_threshold)
    if not rows:
        _need(recorded is None, "state.energy_threshold: resolved with no iteration planned")
        return cfg.provisional_threshold
    _need(
        isinstance(energies, dict) and isinstance(energies.get("0"), list),
        f"state.energies[0]: needed to resolve energy_threshold = {cfg.energy_threshold!r}",
    )
    want = cfg.resolve_threshold(np.asarray(energies["0"], np.float64))
    _need(
        _is_num(recorded) and _same_number(float(recorded), want),
        f"state.energy_threshold: {recorded!r} is not the {cfg.energy_threshold} of iteration "
        f"0's energies ({want!r})",
    )
    return want


def _verify_records(state: dict, row: dict, i: int, cfg, n_kept: int, n_dof: int) -> None:
    """Row ``i``'s chain records and kept preshapes, where the state has them (states written
    before they were recorded have neither): their shapes, and the row's survival statistics
    recomputed from the records."""
    where = f"state.rows[{i}]"
    pre = (state.get("preshapes") or {}).get(str(i))
    if pre is not None:
        got = _matrix(pre, f"state.preshapes[{i}]", n_dof)
        _need(len(got) == n_kept, f"state.preshapes[{i}]: {len(got)} rows, expected {n_kept}")
    rec = (state.get("chains") or {}).get(str(i))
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
        want = survival_of(rec, max(cfg.n_iterations, 1))
        _need(
            isinstance(row["survival"], dict)
            and all(_same_number(row["survival"].get(k), v) for k, v in want.items()),
            f"{where}.survival: does not match state.chains[{i}]",
        )
