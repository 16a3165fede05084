"""The ATR loop's state and its pure transitions: record a design's results, stop, demote.

:class:`LoopState` is the loop's whole memory between iterations (frozen; its JSON form is the
checkpoint's ``state``, :mod:`atr_jax.atr.checkpoint`). One iteration of a run, of every
replicate of a sweep and of a checkpoint's verification goes through the same functions:

1. :func:`record` appends the design's report row and its results (kept solutions, planned
   energies, chain records, the best grasp per object);
2. :func:`conclude` applies the stopping rule (:func:`stop_reason`, the only place that
   states it) and, unless the run stops, derives the next design (:func:`next_design`:
   :func:`atr_jax.atr.demotion.demote` of the pooled kept solutions).

A run (:func:`atr_jax.runs.driver.run`), the sweep's batched replicates (:mod:`atr_jax.runs.replicates`)
and ``--resume`` call both; :func:`atr_jax.atr.checkpoint.verify_state` replays :func:`conclude`
over a saved state's rows and compares. The quality share of the stopping rule is over all
planned grasps of the iteration (:func:`quality_share`), not over the kept ones.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from atr_jax.atr import config as config_lib
from atr_jax.atr import demotion
from atr_jax.model import hand

DESIGN_KEYS = ("lower", "upper", "init", "bound_lower", "bound_upper")


@dataclasses.dataclass(frozen=True)
class LoopState:
    """The ATR loop between two iterations (JSON values; iteration keys are ``str(index)``).

    Attributes:
      rows: the report row of every evaluated design (schema: :mod:`atr_jax.reports.report`).
      design: the limits, initial posture and bounds the next iteration plans with
        (:func:`design_dict`).
      pending_demoted: the DOFs whose demotion gave ``design`` (the next row's ``demoted``).
      min_complexity: the last iteration whose grasps met the quality criterion (None: none).
      stopped_because: why the run stopped (None: it goes on).
      seconds: the iterations' seconds, summed.
      solutions: per iteration, the kept solutions that entered the utility index.
      preshapes: per iteration, the same grasps' planned preshapes.
      energies: per iteration, every planned grasp's contact energy (None: a state written
        before they were recorded).
      chains: per iteration, every chain's planning-time record (:func:`chain_records`).
      grasps: per iteration and object, its best kept grasp.
      energy_threshold: a ``"quantile:Q"`` threshold once resolved (else None).
      mesh_sha256: the digests of the run's mesh and hand files, checked on resume.
      setup_seconds: the set-up time of every call that ran.
      provenance: the code and machine of every call that ran.
    """

    rows: tuple[dict, ...] = ()
    design: dict[str, list[float]] = dataclasses.field(default_factory=dict)
    pending_demoted: tuple[int, ...] = ()
    min_complexity: int | None = None
    stopped_because: str | None = None
    seconds: float = 0.0
    solutions: dict[str, list] = dataclasses.field(default_factory=dict)
    preshapes: dict[str, list] = dataclasses.field(default_factory=dict)
    energies: dict[str, list] | None = dataclasses.field(default_factory=dict)
    chains: dict[str, dict] = dataclasses.field(default_factory=dict)
    grasps: dict[str, dict] = dataclasses.field(default_factory=dict)
    energy_threshold: float | None = None
    mesh_sha256: dict[str, str] = dataclasses.field(default_factory=dict)
    setup_seconds: tuple[float, ...] = ()
    provenance: tuple[dict, ...] = ()

    @property
    def live(self) -> bool:
        """True while the run goes on (the stopping rule has not fired)."""
        return self.stopped_because is None

    @property
    def n_done(self) -> int:
        """Iterations evaluated so far (the next one's index)."""
        return len(self.rows)

    def replace(self, **changes) -> LoopState:
        return dataclasses.replace(self, **changes)


def design_dict(d) -> dict[str, list[float]]:
    """A design's limits, initial posture and bounds as JSON lists (float32 values exactly)."""
    return {k: np.asarray(getattr(d, k), np.float64).tolist() for k in DESIGN_KEYS}


def new_state(design, mesh_sha256: dict | None = None) -> LoopState:
    """The state before iteration 0, planning with ``design``; ``mesh_sha256``: the digests of
    the run's mesh and hand files (:func:`atr_jax.atr.checkpoint.run_digests`), checked on resume."""
    return LoopState(design=design_dict(design), mesh_sha256=dict(mesh_sha256 or {}))


def begin_call(state: LoopState, setup_seconds: float, provenance: dict) -> LoopState:
    """``state`` with one more call's set-up time and provenance."""
    return state.replace(
        setup_seconds=(*state.setup_seconds, float(setup_seconds)),
        provenance=(*state.provenance, provenance),
    )


def with_resolved_threshold(state: LoopState, threshold: float, seconds: float) -> LoopState:
    """``state`` with a ``"quantile:Q"`` threshold resolved, in ``seconds`` that count as this
    call's set-up."""
    setup = (*state.setup_seconds[:-1], state.setup_seconds[-1] + seconds)
    return state.replace(energy_threshold=float(threshold), setup_seconds=setup)


def state_design(state: LoopState, base=None) -> hand.HandDesign:
    """The design the state's next iteration plans with (``base``: the hand's original
    design, for its DOF names; default the paper hand's)."""
    arrays = (state.design[k] for k in DESIGN_KEYS)
    return hand.design_from_arrays(*arrays, **({"names": base.names} if base else {}))


def threshold_of(state: LoopState, cfg: config_lib.RunConfig) -> float | None:
    """The energy threshold in force: ``cfg``'s number, or for ``"quantile:Q"`` the value
    resolved from iteration 0's planned energies (None before iteration 0)."""
    if cfg.threshold_quantile is None:
        return float(cfg.energy_threshold)
    return state.energy_threshold


def threshold_label(cfg: config_lib.RunConfig, threshold: float) -> str:
    """``15.0``, or ``quantile:0.72 = 10.21`` for a resolved quantile threshold."""
    if cfg.threshold_quantile is None:
        return f"{float(threshold)}"
    return f"{cfg.energy_threshold} = {float(threshold):.4g}"


def demotion_params(cfg: config_lib.RunConfig, threshold: float | None = None):
    """The :class:`~atr_jax.atr.demotion.DemotionParams` of ``cfg``, with ``threshold`` the
    resolved energy threshold (default: ``cfg``'s number; a quantile not yet resolved gives
    :attr:`~atr_jax.atr.config.RunConfig.provisional_threshold`)."""
    import jax.numpy as jnp

    if threshold is None:
        threshold = cfg.provisional_threshold
    return demotion.DemotionParams().replace(
        energy_threshold=jnp.float32(threshold),
        min_fraction=jnp.float32(cfg.min_fraction),
    )


# ----------------------------------------------------------------------------- measuring


def quality_share(energies, threshold: float) -> float:
    """The share of ``energies`` strictly below ``threshold`` (non-finite ones count as bad):
    a row's ``quality_fraction``, over every planned grasp of the iteration."""
    return float(np.mean(np.asarray(energies) < float(threshold)))


def finite_mean(x) -> float:
    """Mean of the finite values (a row's mean energy; NaN when none is finite)."""
    x = np.asarray(x)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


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
    """:func:`atr_jax.planning.survival.chain_statistics` of :func:`chain_records` ``records``."""
    from atr_jax.planning import survival

    steps = np.asarray(records["steps"], np.int64)
    return survival.chain_statistics(
        steps, steps >= 0, records["n_legal"], records["n_draws"], budget
    )


# ----------------------------------------------------------------------------- transitions


def record(state: LoopState, row: dict, results, use, names) -> tuple[LoopState, np.ndarray]:
    """``state`` with an evaluated iteration appended: its report ``row``, the kept solutions
    (``use``: per object, the grasps that enter the utility index) and their preshapes, every
    planned energy and chain record and the best kept grasp of each object (``names``: the
    objects'). Returns ``(state, pooled kept solutions (n, n_dof))``."""
    from atr_jax.planning.anneal import N_POSE

    i = str(row["index"])
    pairs = list(zip(results, use, strict=True))
    kept = np.concatenate([r.kept_q[m] for r, m in pairs])
    pre = np.concatenate(
        [r.preshape_x[np.maximum(r.kept_index, 0)][m][:, N_POSE:] for r, m in pairs]
    )
    best = {
        name: {
            "q": r.grasp_q[r.kept_index[0]].tolist(),
            "wrist": r.grasp_wrist[r.kept_index[0]].tolist(),
            "epsilon": float(r.epsilon[r.kept_index[0]]),
            "energy": float(r.energies[r.kept_index[0]]),
        }
        for name, r in zip(names, results, strict=True)
        if r.kept_index[0] >= 0
    }
    energies = np.concatenate([r.energies for r in results]).tolist()
    new = state.replace(
        rows=(*state.rows, row),
        solutions={**state.solutions, i: kept.tolist()},
        preshapes={**state.preshapes, i: pre.tolist()},
        energies={**(state.energies or {}), i: energies},
        chains={**state.chains, i: chain_records(results)},
        grasps={**state.grasps, i: best},
    )
    return new, kept


def quality_met(fraction: float, min_fraction: float) -> bool:
    """The quality criterion (Sec. IV-D): a design's share of good grasps (a row's
    ``quality_fraction``) is not below ``min_fraction`` (exactly it meets the criterion:
    "falls below" is strict)."""
    return bool(fraction >= min_fraction)


def stop_reason(
    row: dict, n_kept: int, design, cfg: config_lib.RunConfig, threshold: float
) -> str | None:
    """The stopping rule: why the run stops after the iteration of report ``row`` (None: it
    goes on). In order: its grasps miss the quality criterion (:func:`quality_met`), it was
    iteration ``max_iterations``, no grasp was kept (``n_kept``), every DOF of ``design`` is
    locked. ``threshold``: the energy threshold in force (:func:`threshold_of`)."""
    i = row["index"]
    if not quality_met(row["quality_fraction"], cfg.min_fraction):
        return (
            f"quality fraction {row['quality_fraction']:.3f} < {cfg.min_fraction} "
            f"(energy < {threshold_label(cfg, threshold)}) at iteration {i}"
        )
    if i >= cfg.max_iterations:
        return f"reached max_iterations = {cfg.max_iterations}"
    if n_kept == 0:
        return f"no force-closure grasp kept at iteration {i}"
    if not np.any(np.asarray(design.motion_range) > demotion.RANGE_TOL):
        return "every DOF is locked"
    return None


def next_design(design, kept: np.ndarray, cfg: config_lib.RunConfig, params):
    """The demoted design (:func:`atr_jax.atr.demotion.demote`) from an iteration's pooled kept
    solutions, padded to the pool's static size (objects x top_k) with a mask; returns
    ``(design, demoted DOF indices)``."""
    import jax.numpy as jnp

    n_pool = len(cfg.objects) * cfg.top_k
    pool = jnp.zeros((n_pool, kept.shape[1]), jnp.float32)
    pool = pool.at[: len(kept)].set(jnp.asarray(kept, jnp.float32))
    # at the pool's own static shape (one program per run): demote's eager padding to a power
    # of two would sum the masked rows in another order, and round the new limits differently
    new, demoted = demotion.demote_program(
        design,
        pool,
        n_demote=cfg.n_demote,
        mask=jnp.arange(n_pool) < len(kept),
        variant=cfg.utility_variant,
        p=demotion.DemotionParams() if params is None else params,
    )
    return new, tuple(demotion.demoted_indices(demoted))


@dataclasses.dataclass(frozen=True)
class Rule:
    """What the stopping rule and the demotion of one run read: its config, the
    :class:`~atr_jax.atr.demotion.DemotionParams` and the energy threshold in force."""

    config: config_lib.RunConfig
    params: Any
    threshold: float


def conclude(state: LoopState, row: dict, kept: np.ndarray, design, rule: Rule):
    """After :func:`record`: apply the stopping rule to the iteration of ``row`` (planned with
    ``design``; ``kept``: its pooled kept solutions) and, unless the run stops, derive the next
    design. Returns ``(state, the next iteration's design)`` (``design`` itself when the run
    stops)."""
    reason = stop_reason(row, len(kept), design, rule.config, rule.threshold)
    changes: dict[str, Any] = {
        "stopped_because": reason,
        "seconds": state.seconds + float(row.get("seconds", 0.0)),
    }
    if quality_met(row["quality_fraction"], rule.config.min_fraction):
        changes["min_complexity"] = int(row["index"])
    if reason is None:
        design, demoted = next_design(design, kept, rule.config, rule.params)
        changes.update(design=design_dict(design), pending_demoted=demoted)
    return state.replace(**changes), design


__all__ = [
    "DESIGN_KEYS",
    "LoopState",
    "Rule",
    "begin_call",
    "chain_records",
    "conclude",
    "demotion_params",
    "design_dict",
    "finite_mean",
    "new_state",
    "next_design",
    "quality_met",
    "quality_share",
    "record",
    "state_design",
    "stop_reason",
    "survival_of",
    "threshold_label",
    "threshold_of",
    "with_resolved_threshold",
]
