"""Figs. 8-9 of an ATR run, drawn from its report.

Figs. 8-9 of an ATR run, from its report: planning time and aggregate motion range, and
contact energy and the quality-solution share, per design iteration. Drawn on a bare matplotlib
``Figure`` (Agg on save; pyplot and its global state are never touched)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from atr_jax.reports import paper, table3
from atr_jax.util.fileio import atomic_png


def _figure():
    from matplotlib.figure import Figure  # imported when drawing: the loop never needs it

    return Figure(figsize=(7, 4), layout="constrained")


def _iteration_axis(ax, report) -> np.ndarray:
    rows = table3.rows(report)
    x = np.array([r.index for r in rows])
    ax.set_xticks(x, [r.label for r in rows])
    ax.set_xlabel("design iteration (* = minimum complexity)")
    for k, i in enumerate(table3.elimination_iterations(report)):
        ax.axvline(i, color="0.4", ls="--", lw=1, label="DOF eliminated" if k == 0 else None)
    return x


def _legend(fig, ax, ax2) -> None:
    # One legend for both y axes, outside the plot so it never hides data.
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    fig.legend(h1 + h2, l1 + l2, loc="outside lower center", ncols=len(h1 + h2), fontsize=8)


def _column(report, key, scale=1.0) -> np.ndarray:
    return np.array([scale * float(it[key]) for it in report["iterations"]])


def _series(report, fn) -> np.ndarray:
    return np.array([np.nan if (v := fn(it)) is None else float(v) for it in report["iterations"]])


def plot_fig8(report, path) -> Path:
    """Fig. 8: planning effort (top) and aggregate motion range per iteration; dashed vertical
    lines where a DOF was eliminated (:func:`~atr_jax.reports.table3.elimination_iterations`).

    The planning time is drawn as survival data (:mod:`atr_jax.planning.survival`): the median legal
    iterations to the energy threshold over all chains (Kaplan-Meier; missing where under
    half of the chains reach it, or in rows written before it was recorded) and among the
    chains that reach it; the bottom panel gives the neighbours drawn per legal iteration
    (GraspIt's collision checks per counted step) and the share of chains that reach."""
    from matplotlib.figure import Figure

    from atr_jax.planning import survival

    fig = Figure(figsize=(7, 6), layout="constrained")
    ax, bx = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    x = _iteration_axis(ax, report)
    _iteration_axis(bx, report)
    km = _series(report, survival.median_steps_all)
    if np.isfinite(km).any():
        ax.plot(x, km, "o-", color="tab:blue", label="median steps to threshold, all chains")
    ax.plot(
        x,
        _series(report, survival.median_steps_reached),
        "o--",
        color="tab:blue",
        alpha=0.55,
        label="median steps, chains that reach",
    )
    ax.set_ylabel("legal iterations to threshold", color="tab:blue")
    ax.set_ylim(bottom=0)
    ax.set_xlabel("")
    ax2 = ax.twinx()
    ax2.plot(
        x, _column(report, "aggregate_range_rad"), "s-", color="tab:red", label="aggregate range"
    )
    ax2.set_ylabel("aggregate motion range (rad)", color="tab:red")
    ax2.set_ylim(bottom=0)
    bx.plot(
        x,
        _series(report, survival.draws_per_legal_iteration),
        "d-",
        color="tab:gray",
        label="draws per legal iteration",
    )
    bx.set_ylabel("draws per legal iteration")
    bx.set_ylim(bottom=0)
    bx2 = bx.twinx()
    reached = [it.get("reached_threshold_fraction") for it in report["iterations"]]
    bx2.plot(
        x,
        [np.nan if v is None else 100 * float(v) for v in reached],
        "^:",
        color="tab:green",
        label="chains that reach %",
    )
    bx2.set_ylabel("chains that reach (%)", color="tab:green")
    bx2.set_ylim(0, 105)
    h = [a.get_legend_handles_labels() for a in (ax, ax2, bx, bx2)]
    fig.legend(
        sum((a[0] for a in h), []),
        sum((a[1] for a in h), []),
        loc="outside lower center",
        ncols=3,
        fontsize=8,
    )
    ax.set_title("Planning effort and aggregate motion range (cf. paper Fig. 8)")
    return atomic_png(path, fig)


def plot_fig9(report, path) -> Path:
    """Fig. 9: mean contact energy (left) and quality-solution share in % (right) per
    iteration, with the stopping thresholds (:func:`atr_jax.reports.paper.run_threshold`, and
    ``config["min_fraction"]``, default 0.6) as horizontal dotted lines; with a hold check,
    the share of kept grasps that hold (%, right axis) as a dashed line."""
    cfg = report.get("config", {})
    threshold = paper.run_threshold(report)
    min_fraction = float(cfg.get("min_fraction", paper.PAPER["min_fraction"]))
    fig = _figure()
    ax = fig.add_subplot()
    x = _iteration_axis(ax, report)
    ax.plot(x, _column(report, "mean_energy"), "o-", color="tab:purple", label="mean energy")
    ax.axhline(threshold, color="tab:purple", ls=":", lw=1, label=f"energy {threshold:g}")
    ax.set_ylabel("mean hand contact energy", color="tab:purple")
    ax2 = ax.twinx()
    ax2.plot(
        x, _column(report, "quality_fraction", 100.0), "s-", color="tab:green", label="quality %"
    )
    ax2.axhline(
        100 * min_fraction, color="tab:green", ls=":", lw=1, label=f"{100 * min_fraction:g} %"
    )
    holds = [it.get("hold") for it in report["iterations"]]
    if any(h is not None and h.get("hold_fraction") is not None for h in holds):
        share = [
            100 * h["hold_fraction"] if h and h.get("hold_fraction") is not None else np.nan
            for h in holds
        ]
        ax2.plot(x, share, "^--", color="tab:orange", label="kept that hold %")
    ax2.set_ylabel(f"solutions with energy < {threshold:g} (%)", color="tab:green")
    ax2.set_ylim(0, 105)
    _legend(fig, ax, ax2)
    ax.set_title("Contact energy and quality-solution share (cf. paper Fig. 9)")
    return atomic_png(path, fig)


__all__ = ["plot_fig8", "plot_fig9"]
