"""Pure step functions of the ATR loop: utility index, demotion, stopping (Hammond et al.).

Implements the per-iteration statistics of the actuation topology reduction algorithm:

* Sec. IV-C.1, eq. (1): the utility index ``g_util`` of every DOF from the kept grasps
  (:func:`utility_index`), and the demotion of the ``n_demote = 4`` DOFs with the lowest
  utility to the graduated motion-range scale of Table II (:func:`demote`).
* Sec. IV-C.2: a demoted DOF's initial posture becomes the mean of its solution values and its
  new range is centred on that mean (``mean +- range / 2``).
* Sec. IV-D: the loop stops once fewer than 60 % of the planned grasps have contact energy
  below 15.00 (:func:`should_stop`).
* Sec. V, Table III: a design's per-DOF level is read back from its ranges (:func:`levels`).

Everything here is a pure function of arrays: jittable, and vmappable over solutions, masks,
designs and :class:`DemotionParams` (the Table II boundaries and stopping thresholds), so a
sweep can run many configurations at once. Counts (``n_demote``) and variants are static.
All angles are radians, like :class:`~atr_jax.model.hand.HandDesign`; Table II's degrees are only
the defaults (see :meth:`DemotionParams.from_degrees`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.model.hand import HandDesign

# Ranges within this many radians count as equal (float32 `upper - lower` of a 90 deg range is
# not exactly deg2rad(90)); a range <= RANGE_TOL counts as locked.
RANGE_TOL = 1e-4

UTILITY_VARIANTS = ("range", "spread")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DemotionParams:
    """Table II scale and Sec. IV-D stopping thresholds; every field a traced array (sweepable).

    Attributes:
      std_bounds: ``(3,)`` radians, ascending: the smallest std of levels 2, 3 and 4
        (paper: 15, 30, 45 deg). ``std >= std_bounds[k]`` reaches level ``k + 2``.
      level_ranges: ``(4,)`` radians, ascending: the demoted motion range of levels 1..4
        (paper: 0 (locked), 30, 60, 90 deg). ``level_ranges[0]`` should be 0.
      energy_threshold: ``()`` contact energy below which a grasp counts as good (paper: 15.00).
      min_fraction: ``()`` the loop stops when the good fraction falls below this (paper: 0.6).
    """

    std_bounds: jax.Array = dataclasses.field(
        default_factory=lambda: jnp.deg2rad(jnp.asarray([15.0, 30.0, 45.0], jnp.float32))
    )
    level_ranges: jax.Array = dataclasses.field(
        default_factory=lambda: jnp.deg2rad(jnp.asarray([0.0, 30.0, 60.0, 90.0], jnp.float32))
    )
    energy_threshold: jax.Array = dataclasses.field(
        default_factory=lambda: jnp.asarray(15.0, jnp.float32)
    )
    min_fraction: jax.Array = dataclasses.field(
        default_factory=lambda: jnp.asarray(0.6, jnp.float32)
    )

    @classmethod
    def from_degrees(
        cls,
        std_bounds_deg=(15.0, 30.0, 45.0),
        level_ranges_deg=(0.0, 30.0, 60.0, 90.0),
        energy_threshold=15.0,
        min_fraction=0.6,
    ) -> DemotionParams:
        """Build params from Table II-style degrees (validated eagerly, outside jit)."""
        sb = np.asarray(std_bounds_deg, np.float64)
        lr = np.asarray(level_ranges_deg, np.float64)
        if sb.shape != (3,) or np.any(np.diff(sb) < 0) or np.any(sb < 0):
            raise ValueError(f"DemotionParams.std_bounds: need 3 ascending values >= 0, got {sb}")
        if lr.shape != (4,) or np.any(np.diff(lr) <= 0) or lr[0] != 0.0:
            raise ValueError(
                f"DemotionParams.level_ranges: need 4 strictly ascending values from 0, got {lr}"
            )
        if not 0.0 <= float(min_fraction) <= 1.0:
            raise ValueError(f"DemotionParams.min_fraction: must be in [0, 1], got {min_fraction}")
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return cls(
            f32(np.deg2rad(sb)), f32(np.deg2rad(lr)), f32(energy_threshold), f32(min_fraction)
        )

    def replace(self, **changes) -> DemotionParams:
        return dataclasses.replace(self, **changes)


def _params(params: DemotionParams | None) -> DemotionParams:
    return DemotionParams() if params is None else params


def _valid_mask(n: int, mask) -> jax.Array:
    return jnp.ones((n,), bool) if mask is None else jnp.asarray(mask, bool)


def solution_mean_std(solutions: jax.Array, mask: jax.Array | None = None):
    """Masked per-DOF mean and population std (ddof=0) of the kept grasps.

    Args:
      solutions: ``(n, 24)`` joint values (radians) of the kept grasps.
      mask: optional ``(n,)`` bool, True for valid rows; invalid rows are ignored entirely.

    Returns:
      ``(mean, std, n_valid)``: ``(24,)``, ``(24,)`` and ``()`` int32. With no valid row the
      mean and std are 0 (callers should check ``n_valid``; :func:`demote` does).
    """
    x = jnp.asarray(solutions)
    m = _valid_mask(x.shape[0], mask)[:, None]
    n_valid = jnp.sum(m, dtype=jnp.int32)
    denom = jnp.maximum(n_valid, 1).astype(x.dtype)
    mean = jnp.sum(jnp.where(m, x, 0.0), axis=0) / denom
    # Two-pass variance: float32 sums of squares lose digits for joint values far from 0.
    var = jnp.sum(jnp.where(m, jnp.square(x - mean[None, :]), 0.0), axis=0) / denom
    return mean, jnp.sqrt(var), n_valid


def utility_index(
    solutions: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    variant: str = "range",
    mask: jax.Array | None = None,
) -> jax.Array:
    """Utility index ``g_util`` of eq. (1), per DOF.

    ``variant="range"`` (default) follows the text of Sec. IV-C: std of the solution values
    over the DOF's total motion range ``upper - lower``. ``variant="spread"`` is the literal
    formula, std over ``max(x) - min(x)`` of the (valid) samples; a DOF whose samples do not
    spread at all gets 0 (it is unused, so it is demoted first).

    Locked DOFs (range <= ``RANGE_TOL``) get ``+inf`` in both variants, so they are never chosen
    for demotion.

    Args:
      solutions: ``(n, 24)`` joint values (radians) of the kept grasps.
      lower, upper: ``(24,)`` the current design's joint limits.
      variant: ``"range"`` or ``"spread"`` (static).
      mask: optional ``(n,)`` bool, True for valid rows (pools have static shapes).

    Returns:
      ``(24,)`` utility indices (dimensionless).
    """
    if variant not in UTILITY_VARIANTS:
        raise ValueError(
            f"utility_index: variant must be one of {UTILITY_VARIANTS}, got {variant!r}"
        )
    x = jnp.asarray(solutions)
    _, std, _ = solution_mean_std(x, mask)
    motion_range = jnp.asarray(upper) - jnp.asarray(lower)
    locked = motion_range <= RANGE_TOL
    if variant == "range":
        denom = motion_range
    else:
        m = _valid_mask(x.shape[0], mask)[:, None]
        spread = jnp.max(jnp.where(m, x, -jnp.inf), axis=0) - jnp.min(
            jnp.where(m, x, jnp.inf), axis=0
        )
        # No valid rows gives -inf spread; treat like zero spread.
        denom = jnp.where(jnp.isfinite(spread), spread, 0.0)
    safe = jnp.where(denom > 0, denom, 1.0)
    util = jnp.where(denom > 0, std / safe, 0.0)
    return jnp.where(locked, jnp.inf, util)


def level_of_std(std: jax.Array, params: DemotionParams | None = None) -> jax.Array:
    """Table II level (int32, 1..4) that a std (radians, any shape) falls in.

    Level 4: std >= 45 deg; 3: 45 > std >= 30; 2: 30 > std >= 15; 1: std < 15 (paper defaults).
    """
    bounds = _params(params).std_bounds
    std = jnp.asarray(std)
    b = jnp.reshape(bounds, (1,) * std.ndim + bounds.shape)
    return 1 + jnp.sum(std[..., None] >= b, axis=-1, dtype=jnp.int32)


def range_of_level(level: jax.Array, params: DemotionParams | None = None) -> jax.Array:
    """Demoted motion range (radians) of a Table II level 1..4 (any shape; clipped into 1..4).

    Paper defaults: 4 -> 90 deg, 3 -> 60 deg, 2 -> 30 deg, 1 -> 0 (locked).
    """
    ranges = _params(params).level_ranges
    idx = jnp.clip(jnp.asarray(level, jnp.int32) - 1, 0, ranges.shape[0] - 1)
    return ranges[idx]


def levels_from_range(
    motion_range: jax.Array, params: DemotionParams | None = None, tol: float = RANGE_TOL
) -> jax.Array:
    """Table III level (int32) of motion ranges (radians, any shape).

    ``range >= 90 deg`` -> 4, ``>= 60`` -> 3, ``>= 30`` -> 2 and any range in ``(0, 30)``
    -> 2 too (it is still actuated), locked (``<= tol``) -> 1. Comparisons allow ``tol``.
    """
    lr = _params(params).level_ranges
    r = jnp.asarray(motion_range)
    level = jnp.where(r >= lr[3] - tol, 4, jnp.where(r >= lr[2] - tol, 3, 2))
    return jnp.where(r <= tol, 1, level).astype(jnp.int32)


def levels(design: HandDesign, params: DemotionParams | None = None) -> jax.Array:
    """``(24,)`` int32 Table III levels of a design, read from its ranges."""
    return levels_from_range(design.motion_range, params)


def _demoted_range(
    std: jax.Array, current: jax.Array, params: DemotionParams, tol: float
) -> jax.Array:
    """New range for a demoted DOF: the Table II range of its std level, strictly narrower.

    If that level's range is not smaller than ``current``, the DOF moves to the next smaller
    Table II range (the largest one below ``current``; below the smallest actuated one: 0).
    """
    lr = params.level_ranges
    candidate = range_of_level(level_of_std(std, params), params)
    smaller = jnp.where(lr[None, :] < (current - tol)[:, None], lr[None, :], 0.0)
    next_smaller = jnp.max(smaller, axis=-1)
    return jnp.where(candidate < current - tol, candidate, next_smaller)


def demote(
    design: HandDesign,
    solutions: jax.Array,
    n_demote: int = 4,
    mask: jax.Array | None = None,
    variant: str = "range",
    params: DemotionParams | None = None,
) -> tuple[HandDesign, jax.Array]:
    """Demote the ``n_demote`` unlocked DOFs with the lowest utility (Sec. IV-C, Table II).

    For each demoted DOF, with ``std`` and ``mean`` of its valid solution values:

    * new range = Table II range of the level ``std`` falls in; if that is not smaller than the
      current range, the next smaller Table II range instead (so from 30 deg: locked). Ranges
      never grow; the range is also capped at the bound width ``bound_upper - bound_lower``.
    * ``init = mean``; limits ``mean +- range / 2``, shifted (not shrunk) to fit inside
      ``[bound_lower, bound_upper]``.
    * range 0 (level 1): locked at the mean, ``lower = upper = init = clip(mean, bounds)``.

    Ties in utility go to the lowest DOF index (stable sort). If fewer than ``n_demote`` DOFs
    are unlocked, all unlocked ones are demoted. Demotions may all land on one finger. With no
    valid solution row nothing is demoted.

    Args:
      design: the current :class:`HandDesign` (``(24,)`` float32 fields).
      solutions: ``(n, 24)`` joint values (radians) of the kept grasps.
      n_demote: how many DOFs to demote (static int, paper: 4).
      mask: optional ``(n,)`` bool, True for valid rows.
      variant: utility variant, see :func:`utility_index` (static).
      params: Table II scale; ``None`` = the paper's.

    Returns:
      ``(new_design, demoted)``: the new design (same dtype and bounds) and a ``(24,)`` bool
      mask of the demoted DOFs (:func:`demoted_indices` turns it into indices on the host).
    """
    if not isinstance(n_demote, int) or isinstance(n_demote, bool) or n_demote < 0:
        raise ValueError(f"demote: n_demote must be a static int >= 0, got {n_demote!r}")
    p = _params(params)
    args = (design, solutions, mask, p)
    if not any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves(args)):
        # called eagerly: the rows padded to a power of two >= 8 (masked), bounded programs
        from atr_jax.util import parallel

        x = jnp.asarray(solutions, design.lower.dtype)
        n = x.shape[0]
        rows = max(8, 1 << max(n - 1, 0).bit_length())
        valid = _valid_mask(n, mask)
        x = jnp.concatenate([x, jnp.zeros((rows - n, x.shape[1]), x.dtype)])
        valid = jnp.concatenate([valid, jnp.zeros((rows - n,), bool)])
        parallel.bound_programs(demote_program)
        return demote_program(design, x, n_demote, valid, variant, p)
    return demote_kernel(design, solutions, n_demote, mask, variant, p)


def demote_kernel(design, solutions, n_demote, mask, variant, p):
    """:func:`demote` traced at the given shapes (``p``: the :class:`DemotionParams`)."""
    dtype = design.lower.dtype
    x = jnp.asarray(solutions, dtype)
    mean, std, n_valid = solution_mean_std(x, mask)
    util = utility_index(x, design.lower, design.upper, variant=variant, mask=mask)

    current = design.motion_range
    locked = current <= RANGE_TOL
    # Stable argsort on utility: equal utilities keep index order, i.e. lowest index first.
    # Locked DOFs have +inf utility and sort last; they are masked out explicitly anyway.
    order = jnp.argsort(util, stable=True)
    chosen = jnp.zeros((current.shape[0],), bool).at[order[:n_demote]].set(True)
    demoted = chosen & ~locked & (n_valid > 0)

    bl, bu = design.bound_lower, design.bound_upper
    new_range = jnp.minimum(_demoted_range(std, current, p, RANGE_TOL), bu - bl).astype(dtype)
    # Centre on the mean, then shift into the bounds: clip the lower limit to [bl, bu - range].
    lo = jnp.clip(mean - 0.5 * new_range, bl, bu - new_range)
    hi = jnp.minimum(lo + new_range, bu)
    init = jnp.clip(mean, lo, hi)
    lock = new_range <= RANGE_TOL
    locked_at = jnp.clip(mean, bl, bu)
    lo = jnp.where(lock, locked_at, lo)
    hi = jnp.where(lock, locked_at, hi)
    init = jnp.where(lock, locked_at, init)

    new_design = design.replace(
        lower=jnp.where(demoted, lo, design.lower),
        upper=jnp.where(demoted, hi, design.upper),
        init=jnp.where(demoted, init, design.init),
    )
    return new_design, demoted


demote_program = jax.jit(demote_kernel, static_argnames=("n_demote", "variant"))


def demoted_indices(demoted) -> tuple[int, ...]:
    """Host helper: the DOF indices set in a ``(24,)`` bool mask (not jittable)."""
    return tuple(int(i) for i in np.flatnonzero(np.asarray(demoted)))


def quality_fraction(
    energies: jax.Array, threshold: float | jax.Array = 15.0, mask: jax.Array | None = None
) -> jax.Array:
    """Fraction of (valid) grasps with contact energy strictly below ``threshold`` (Sec. IV-D).

    Args:
      energies: ``(n,)`` contact energies of all planned grasps of the iteration (before
        pruning). Non-finite energies count as bad.
      threshold: ``()`` energy threshold (paper: 15.00).
      mask: optional ``(n,)`` bool, True for valid entries.

    Returns:
      ``()`` float32 fraction in [0, 1]; 0 with no valid entry.
    """
    e = jnp.asarray(energies, jnp.float32)
    m = _valid_mask(e.shape[0], mask)
    good = jnp.sum(m & (e < threshold), dtype=jnp.int32)  # NaN < t is False: never good.
    n = jnp.maximum(jnp.sum(m, dtype=jnp.int32), 1)
    # One correctly rounded division: an exact 6/10 rounds to the same float32 as 0.6, so the
    # "exactly 60 %" edge compares equal in should_stop.
    return good.astype(jnp.float32) / n.astype(jnp.float32)


def should_stop(
    energies: jax.Array,
    threshold: float | jax.Array = 15.0,
    min_fraction: float | jax.Array = 0.6,
    mask: jax.Array | None = None,
) -> jax.Array:
    """``()`` bool: True when the good-grasp fraction falls below ``min_fraction`` (Sec. IV-D).

    Exactly ``min_fraction`` does not stop ("falls below" is strict); no valid grasp stops
    (fraction 0). Arguments as in :func:`quality_fraction`; pass
    ``params.energy_threshold, params.min_fraction`` to sweep them.
    """
    frac = quality_fraction(energies, threshold, mask)
    return frac < jnp.asarray(min_fraction, jnp.float32)


__all__ = [
    "RANGE_TOL",
    "UTILITY_VARIANTS",
    "DemotionParams",
    "demote",
    "demote_kernel",
    "demote_program",
    "demoted_indices",
    "level_of_std",
    "levels",
    "levels_from_range",
    "quality_fraction",
    "range_of_level",
    "should_stop",
    "solution_mean_std",
    "utility_index",
]
