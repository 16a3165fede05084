"""The suite's PNG plots (matplotlib's Agg canvas, no global backend change)."""

from __future__ import annotations

import math
from pathlib import Path

from atr_jax.bench.graspit import GRASPIT
from atr_jax.util import fileio


def _ok(rows, *keys):
    return [
        r
        for r in rows
        if "error" not in r
        and all(
            isinstance(r.get(k), int | float) and math.isfinite(r[k]) and r[k] > 0 for k in keys
        )
    ]


def _save(fig, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fileio.atomic_png(path, fig, dpi=110)


def _no_data(ax):
    ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)


def _chain_scaling(axes, sec, results) -> bool:
    a1, a2 = axes
    rows = _ok(sec.get("chain_scaling", []), "chains", "iterations_per_s", "seconds_per_turn")
    if not rows:
        return False
    x = [r["chains"] for r in rows]
    a1.loglog(x, [r["iterations_per_s"] for r in rows], "o-", label="atr-jax (all chains)")
    a1.axhline(GRASPIT["anneal_one_chain"], color="k", ls="--", lw=0.8, label="GraspIt, 1 chain")
    a1.legend(fontsize=8)
    a2.loglog(x, [r["seconds_per_turn"] for r in rows], "s-", color="C1")
    chunk = results.get("size", {}).get("chain_chunk")
    if chunk and max(x) > chunk:  # above it, a loop turn serves one chunk, not all chains
        for a in (a1, a2):
            a.axvline(chunk, color="0.5", ls=":", lw=0.8)
        a2.annotate(" chunk", (chunk, 0.04), xycoords=("data", "axes fraction"), fontsize=8)
    return True


def _device_scaling(axes, sec, results) -> bool:
    a1, a2 = axes
    rows = _ok(sec.get("device_scaling", []), "devices", "iterations_per_s")
    eff = [r for r in rows if isinstance(r.get("efficiency"), int | float)]
    if not eff:
        return False
    d = [r["devices"] for r in eff]
    a1.plot(d, [r["efficiency"] for r in eff], "o-")
    a1.axhline(1.0, color="k", ls="--", lw=0.8, label="ideal")
    a1.set_ylim(0, max(1.1, max(r["efficiency"] for r in eff) * 1.1))
    a1.legend(fontsize=8)
    base = eff[0]["iterations_per_s"] / eff[0]["devices"] / eff[0]["efficiency"]
    a2.plot(d, [r["iterations_per_s"] for r in eff], "o-", label="measured")
    a2.plot(d, [base * k for k in d], "k--", lw=0.8, label="linear")
    a2.legend(fontsize=8)
    for a in (a1, a2):
        a.set_xticks(d)
    return True


def _energy_scaling(axes, sec, results) -> bool:
    (ax,) = axes
    rows = _ok(sec.get("energy", []), "batch", "evals_per_s")
    if not rows:
        return False
    ax.loglog([r["batch"] for r in rows], [r["evals_per_s"] for r in rows], "o-", label="atr-jax")
    ax.axhspan(*GRASPIT["energy"], color="0.6", alpha=0.5, label="GraspIt")
    ax.legend(fontsize=8)
    return True


# (file, width, title ("{dev}": the device) or None, one ``Axes.set`` dict a panel, draw)
_PLOTS = (
    (
        "chain_scaling.png",
        9,
        "chain-count scaling ({dev})",
        [
            dict(xlabel="chains", ylabel="chain-iterations / s", title="annealing throughput"),
            dict(xlabel="chains", ylabel="seconds per loop turn", title="loop-turn time"),
        ],
        _chain_scaling,
    ),
    (
        "device_scaling.png",
        9,
        "device-count scaling ({dev})",
        [
            dict(xlabel="devices", ylabel="efficiency rate(d) / (d rate(1))", title="efficiency"),
            dict(xlabel="devices", ylabel="chain-iterations / s", title="throughput"),
        ],
        _device_scaling,
    ),
    (
        "energy_scaling.png",
        5,
        None,
        [dict(xlabel="batch", ylabel="evaluations / s", title="contact energy + legality ({dev})")],
        _energy_scaling,
    ),
)


def write_suite_plots(results: dict, out_dir) -> list[str]:
    """``chain_scaling.png``, ``device_scaling.png`` and ``energy_scaling.png`` (Agg, no
    global backend change). Failed rows are left out; an empty plot says "no data"."""
    from matplotlib.figure import Figure

    out, sec = Path(out_dir), results["sections"]
    dev = f"{results['machine'].get('platform')}:{results['machine'].get('device_kind')}"
    names = []
    for name, width, title, panels, draw in _PLOTS:
        fig = Figure(figsize=(width, 3.6))
        axes = fig.subplots(1, len(panels), squeeze=False)[0]
        if not draw(axes, sec, results):
            for a in axes:
                _no_data(a)
        for a, labels in zip(axes, panels, strict=True):
            a.set(**{k: v.format(dev=dev) for k, v in labels.items()})
        if title:
            fig.suptitle(title.format(dev=dev), fontsize=10)
        fig.tight_layout()
        _save(fig, out / name)
        names.append(name)
    return names


__all__ = ["write_suite_plots"]
