"""Planning time as survival data: how long the annealing chains take to reach the threshold.

A chain's *event* is the legal iteration (1-based) after which its best contact energy first
fell below the stopping threshold. A chain that never got there is *censored* at the legal
iterations it ran (the budget, or fewer when the draw cap ended it): it is known only to need
more. Averaging the censored chains in at their budget (:func:`censored_mean`, the report's
``mean_steps_to_threshold``) mixes "how fast" with "how often": as the share of chains that
never reach the threshold grows, that mean grows with the budget even when every chain that
does reach it gets there sooner. The statistics here keep the two apart:

* :func:`kaplan_meier`: the survival curve ``S(t)``, the share of chains still above the
  threshold after ``t`` legal iterations (the product-limit estimator, right censoring);
* :func:`median_steps`: the smallest ``t`` with ``S(t) <= 1/2``, over *all* chains; ``None``
  when fewer than half are seen to reach the threshold (the median is then beyond the data);
* :func:`restricted_mean`: the area under ``S`` up to a horizon (the budget), the mean steps of
  ``min(T, horizon)``; it is bounded by the horizon whatever the censored chains would do;
* :func:`chain_statistics`: these, the reached share, the median among the chains that reach,
  and the annealing neighbours drawn per legal iteration (GraspIt's collision checks per counted
  step) for a set of chains.
"""

from __future__ import annotations

import numpy as np


def _check(times, events) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, np.float64).ravel()
    e = np.asarray(events, bool).ravel()
    if t.shape != e.shape:
        raise ValueError(f"times and events differ in length ({t.size} != {e.size})")
    if t.size and (not np.all(np.isfinite(t)) or t.min() < 0):
        raise ValueError("times: expected finite numbers >= 0")
    return t, e


def kaplan_meier(times, events) -> tuple[np.ndarray, np.ndarray]:
    """The product-limit estimate of ``S(t)``: ``(t (m,), S (m,))`` at the distinct event
    times, ``S`` right-continuous (the share still above the threshold just after ``t``).
    ``events[i]``: chain ``i`` reached the threshold at ``times[i]``; else it was censored
    there (a censoring tied with an event counts as after it)."""
    t, e = _check(times, events)
    if not e.any():
        return np.zeros(0), np.zeros(0)
    ts, deaths = np.unique(t[e], return_counts=True)
    at_risk = t.size - np.searchsorted(np.sort(t), ts, side="left")  # chains with T >= t
    return ts, np.cumprod(1.0 - deaths / at_risk)


def median_steps(times, events) -> float | None:
    """The Kaplan-Meier median, ``min {t : S(t) <= 1/2}`` over every chain; ``None`` when
    ``S`` stays above one half (fewer than half of the chains are seen to reach)."""
    ts, s = kaplan_meier(times, events)
    hit = np.flatnonzero(s <= 0.5)
    return float(ts[hit[0]]) if hit.size else None


def restricted_mean(times, events, horizon: float) -> float:
    """The restricted mean ``int_0^horizon S(t) dt``: the mean of ``min(T, horizon)`` for the
    chains' steps ``T`` to the threshold, censoring taken into account; ``<= horizon``."""
    t, _ = _check(times, events)
    if t.size == 0:
        return float("nan")
    ts, s = kaplan_meier(times, events)
    keep = ts < horizon
    edges = np.concatenate([[0.0], ts[keep], [float(horizon)]])
    levels = np.concatenate([[1.0], s[keep]])
    return float(np.sum(levels * np.diff(edges)))


def censored_mean(times, events) -> float:
    """The plain mean of the recorded times, censored chains at their censoring time (the
    statistic that confounds speed with the unreached share; kept for comparison)."""
    t, _ = _check(times, events)
    return float(t.mean()) if t.size else float("nan")


def chain_statistics(steps, reached, n_legal, n_draws, horizon: float) -> dict:
    """Survival statistics of a set of chains (numpy arrays, one entry per chain).

    ``steps``: the legal iteration at which the chain reached the threshold (ignored where
    ``reached`` is False); ``n_legal``: legal iterations it ran (its censoring time when it did
    not reach); ``n_draws``: neighbours it drew; ``horizon``: the budget (legal iterations).
    Returns ``{"n_chains", "reached_share", "median_steps", "restricted_mean_steps",
    "horizon", "censored_mean_steps", "median_steps_reached", "draws_per_legal_iteration"}``;
    ``median_steps`` is ``None`` when under half reach, ``median_steps_reached`` (the median
    among the chains that reach) ``None`` when none does."""
    reached = np.asarray(reached, bool)
    steps = np.asarray(steps, np.float64)
    n_legal = np.asarray(n_legal, np.float64)
    times = np.where(reached, steps, n_legal)
    legal = float(n_legal.sum())
    return {
        "n_chains": int(reached.size),
        "reached_share": float(reached.mean()) if reached.size else float("nan"),
        "median_steps": median_steps(times, reached),
        "restricted_mean_steps": restricted_mean(times, reached, horizon),
        "horizon": float(horizon),
        "censored_mean_steps": censored_mean(times, reached),
        "median_steps_reached": float(np.median(steps[reached])) if reached.any() else None,
        "draws_per_legal_iteration": float(np.sum(n_draws) / legal) if legal > 0 else None,
    }


def draws_per_legal_iteration(row: dict) -> float | None:
    """A report row's neighbours drawn per legal iteration: from its ``survival`` entry, or
    for rows written before it from its ``budget`` (mean draws / mean legal iterations, the
    same ratio); ``None`` when the row has neither."""
    s = row.get("survival")
    if s and s.get("draws_per_legal_iteration") is not None:
        return float(s["draws_per_legal_iteration"])
    b = row.get("budget")
    if b and float(b["mean_legal_iterations"]) > 0:
        return float(b["mean_draws"]) / float(b["mean_legal_iterations"])
    return None


def median_steps_reached(row: dict) -> float | None:
    """A report row's median steps among the chains that reach the threshold (rows written
    before ``survival`` have it as ``median_steps_to_threshold``)."""
    s = row.get("survival")
    if s:
        return s["median_steps_reached"]
    return row.get("median_steps_to_threshold")


def median_steps_all(row: dict) -> float | None:
    """A report row's Kaplan-Meier median over all chains (``None``: under half reach, or a
    row written before survival statistics were recorded)."""
    s = row.get("survival")
    return None if not s else s["median_steps"]


__all__ = [
    "censored_mean",
    "chain_statistics",
    "draws_per_legal_iteration",
    "kaplan_meier",
    "median_steps",
    "median_steps_all",
    "median_steps_reached",
    "restricted_mean",
]
