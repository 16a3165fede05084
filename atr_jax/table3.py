"""Table III of an ATR run (Hammond et al., Sec. V): the DOF levels of every design, with the
cells demoted to produce it marked, as rows, markdown, CSV, terminal text and a heat-map.

CSV convention: one header row ``iteration,left/abduction,...,opposing/distal_twist`` (the
DOF names; theta_1..theta_6 = abduction, base_rotation, proximal_flexion, proximal_twist,
distal_flexion, distal_twist). The iteration cell is ``Original``, ``1``, ``2``, ... with a
trailing ``*`` on the minimum-complexity design (the paper's ``6*``); a level cell has a
trailing ``*`` when that DOF was demoted to produce this design (``"3*"``).
"""

from __future__ import annotations

import io
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from atr_jax import hand
from atr_jax.fileio import atomic_png, atomic_write

FINGER_LABELS = ("LEFT", "MIDDLE", "RIGHT", "OPPOSING")
THETA_LABELS = tuple(f"θ{k}" for k in range(1, 7))  # theta_1..theta_6 = hand.JOINTS
THETA_LEGEND = (
    "θ1..θ6 = abduction, base rotation, proximal flexion, proximal twist, distal flexion, "
    "distal twist. Levels: 4 = 90°, 3 = 60°, 2 = 30°, 1 = 0° (locked) (Table II)."
)


class Table3Row(NamedTuple):
    """One Table III row: ``label`` ("Original", "1", ..., "6*"), the design's ``index``,
    ``levels`` (24 ints), ``demoted`` (24 bools: demoted to produce this design) and whether it
    is the minimum-complexity design."""

    label: str
    index: int
    levels: tuple[int, ...]
    demoted: tuple[bool, ...]
    min_complexity: bool


def rows(report) -> list[Table3Row]:
    """Table III of a run: one :class:`Table3Row` per iteration, Original first."""
    m = int(report["minimum_complexity_iteration"])
    out = []
    for it in report["iterations"]:
        i = int(it["index"])
        label = ("Original" if i == 0 else str(i)) + ("*" if i == m else "")
        marked = {int(d) for d in it["demoted"]}
        out.append(
            Table3Row(
                label,
                i,
                tuple(int(x) for x in it["levels"]),
                tuple(k in marked for k in range(hand.N_DOF)),
                i == m,
            )
        )
    return out


def elimination_iterations(report) -> tuple[int, ...]:
    """Iterations whose design eliminated a DOF: some level went to 1 from > 1 (Fig. 8 lines)."""
    its = report["iterations"]
    out = []
    for prev, cur in zip(its[:-1], its[1:], strict=True):
        if any(a > 1 and b == 1 for a, b in zip(prev["levels"], cur["levels"], strict=True)):
            out.append(int(cur["index"]))
    return tuple(out)


def markdown_table(labelled_rows, bold) -> str:
    """A Table III markdown table: ``labelled_rows`` are (label, 24 levels), ``bold`` per row
    24 bools (cells printed bold)."""
    cols = ["Iteration"]
    for finger in FINGER_LABELS:
        cols += [f"{finger} {THETA_LABELS[0]}", *THETA_LABELS[1:]]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for (label, levels), marks in zip(labelled_rows, bold, strict=True):
        cells = [f"**{v}**" if b else str(v) for v, b in zip(levels, marks, strict=True)]
        lines.append("| " + " | ".join([label, *cells]) + " |")
    return "\n".join(lines)


def markdown(report) -> str:
    """Table III of a run as a markdown table (demoted cells bold) plus a legend."""
    rs = rows(report)
    table = markdown_table([(r.label, r.levels) for r in rs], [r.demoted for r in rs])
    return (
        f"{table}\n\n**Bold** = DOF demoted to produce that design; `*` = minimum-complexity "
        f"design. {THETA_LEGEND}\n"
    )


def to_csv(report) -> str:
    """Table III as CSV text (see the module docstring for the ``*`` convention)."""
    buf = io.StringIO()
    buf.write(",".join(["iteration", *hand.DOF_NAMES]) + "\n")
    for r in rows(report):
        cells = [f"{v}*" if b else str(v) for v, b in zip(r.levels, r.demoted, strict=True)]
        buf.write(",".join([r.label, *cells]) + "\n")
    return buf.getvalue()


def write(report, out_dir) -> tuple[Path, Path]:
    """Write ``table3.csv`` and ``table3.md`` into ``out_dir``; returns both paths."""
    out = Path(out_dir)
    md = f"# Table III - DOF demotion levels\n\n{markdown(report)}"
    return atomic_write(out / "table3.csv", to_csv(report)), atomic_write(out / "table3.md", md)


def print_table(report, file=None) -> None:
    """Plain-text Table III for a terminal (demoted cells with a trailing ``*``); ``file``
    defaults to ``sys.stdout`` at call time."""
    file = sys.stdout if file is None else file
    rs = rows(report)
    width = max(9, *(len(r.label) for r in rs))
    group = "  ".join(f"{f:<17}" for f in FINGER_LABELS)
    print(f"{'':<{width}}  {group}".rstrip(), file=file)
    theta = "  ".join(" ".join(f"{k:<2}" for k in range(1, 7)) for _ in FINGER_LABELS)
    print(f"{'iteration':<{width}}  {theta}".rstrip(), file=file)
    for r in rs:
        cells = [f"{v}*" if b else f"{v} " for v, b in zip(r.levels, r.demoted, strict=True)]
        fingers = "  ".join(" ".join(cells[6 * f : 6 * f + 6]) for f in range(4))
        print(f"{r.label:<{width}}  {fingers}".rstrip(), file=file)
    print(
        "* after a level: demoted in that iteration; after an iteration: minimum complexity",
        file=file,
    )
    print(THETA_LEGEND, file=file)


def plot_heatmap(report, path) -> Path:
    """Table III as a heat-map (levels 1..4), demoted cells outlined in red."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    rs = rows(report)
    lv = np.array([r.levels for r in rs])
    fig = Figure(figsize=(10, 0.45 * len(rs) + 1.8), layout="constrained")
    ax = fig.add_subplot()
    cmap = ListedColormap(["#f0f0f0", "#c6dbef", "#6baed6", "#2171b5"])
    im = ax.imshow(lv, cmap=cmap, norm=BoundaryNorm([0.5, 1.5, 2.5, 3.5, 4.5], 4), aspect="auto")
    for i, r in enumerate(rs):
        for k in range(hand.N_DOF):
            color = "white" if lv[i, k] == 4 else "black"
            ax.text(k, i, str(lv[i, k]), ha="center", va="center", fontsize=8, color=color)
            if r.demoted[k]:
                box = Rectangle((k - 0.45, i - 0.45), 0.9, 0.9, fill=False, ec="#d62728", lw=2.5)
                ax.add_patch(box).set_zorder(3)
    for f in range(1, 4):  # finger separators, under the outlines
        ax.axvline(6 * f - 0.5, color="white", lw=3, zorder=2)
    ax.set_xticks(range(hand.N_DOF), [t for _ in FINGER_LABELS for t in THETA_LABELS], fontsize=8)
    ax.set_yticks(range(len(rs)), [r.label for r in rs])
    ax.set_ylabel("design iteration")
    top = ax.secondary_xaxis("top")
    top.set_xticks([6 * f + 2.5 for f in range(4)], FINGER_LABELS)
    top.tick_params(length=0)
    fig.colorbar(im, ax=ax, ticks=[1, 2, 3, 4], label="level", shrink=0.8)
    ax.set_title("Table III - DOF levels (red outline: demoted in that iteration)")
    return atomic_png(path, fig)


__all__ = [
    "FINGER_LABELS",
    "THETA_LABELS",
    "THETA_LEGEND",
    "Table3Row",
    "elimination_iterations",
    "markdown",
    "markdown_table",
    "plot_heatmap",
    "print_table",
    "rows",
    "to_csv",
    "write",
]
