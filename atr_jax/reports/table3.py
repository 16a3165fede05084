"""Table III of an ATR run: the DOF levels of every design.

Table III of an ATR run (Hammond et al., Sec. V): the DOF levels of every design, with the
cells demoted to produce it marked, as rows, markdown, CSV, terminal text and a heat-map.

CSV convention: one header row ``iteration,<DOF names>`` in DOF order
(``left/abduction,...,opposing/distal_twist`` for the paper hand; theta_1..theta_6 =
abduction, base_rotation, proximal_flexion, proximal_twist, distal_flexion, distal_twist).
The iteration cell is ``Original``, ``1``, ``2``, ... with a trailing ``*`` on the
minimum-complexity design (the paper's ``6*``); a level cell has a trailing ``*`` when that DOF
was demoted to produce this design (``"3*"``).

**Any hand**: the DOF names and the finger groups come from the report
(:func:`layout`: its ``"dof_names"`` and ``"hand"["groups"]``; a report without them is the
paper hand's). The paper hand keeps the paper's layout (fingers LEFT, MIDDLE, RIGHT,
OPPOSING, columns θ1..θ6); another hand's markdown, terminal table and heat-map group its
columns by finger (the group's label on its first column) and label each column with the
joint's own name.
"""

from __future__ import annotations

import io
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from atr_jax.model import hand
from atr_jax.util.fileio import atomic_png, atomic_write

FINGER_LABELS = ("LEFT", "MIDDLE", "RIGHT", "OPPOSING")
THETA_LABELS = tuple(f"θ{k}" for k in range(1, 7))  # theta_1..theta_6 = hand.JOINTS
THETA_LEGEND = (
    "θ1..θ6 = abduction, base rotation, proximal flexion, proximal twist, distal flexion, "
    "distal twist. Levels: 4 = 90°, 3 = 60°, 2 = 30°, 1 = 0° (locked) (Table II)."
)


LEVEL_LEGEND = "Levels: 4 = 90°, 3 = 60°, 2 = 30°, 1 = 0° (locked) (Table II)."


class Table3Layout(NamedTuple):
    """How a run's Table III is laid out (:func:`layout`).

    Attributes:
      dof_names: the ``n`` DOF names in DOF order (the CSV header).
      groups: ``(label, DOF indices)`` per finger; the tables show the columns in this order.
      column_labels: ``(n,)`` per DOF, its column label (θ1..θ6 for the paper hand, else the
        joint's name).
      legend: the text under the tables (what the columns and levels mean).
      is_paper: the paper hand's 24-DOF layout.
    """

    dof_names: tuple[str, ...]
    groups: tuple[tuple[str, tuple[int, ...]], ...]
    column_labels: tuple[str, ...]
    legend: str
    is_paper: bool

    @property
    def order(self) -> tuple[int, ...]:
        """The DOF index of each table column, group after group."""
        return tuple(k for _, idx in self.groups for k in idx)


PAPER_LAYOUT = Table3Layout(
    dof_names=hand.DOF_NAMES,
    groups=tuple((f, tuple(range(6 * i, 6 * i + 6))) for i, f in enumerate(FINGER_LABELS)),
    column_labels=THETA_LABELS * len(FINGER_LABELS),
    legend=THETA_LEGEND,
    is_paper=True,
)


def dof_names(report) -> tuple[str, ...]:
    """A report's DOF names: its ``"dof_names"`` (or ``"hand"["dof_names"]``); the paper
    hand's :data:`~atr_jax.model.hand.DOF_NAMES` for a report without them (an older report)."""
    names = report.get("dof_names")
    if names is None:
        names = (report.get("hand") or {}).get("dof_names")
    return hand.DOF_NAMES if names is None else tuple(str(n) for n in names)


def layout(report) -> Table3Layout:
    """The Table III layout of a report (see :class:`Table3Layout`): the paper's for the
    paper hand's DOF names, else the report's ``"hand"["groups"]`` (one group ``"joints"``
    holding every DOF where the report has none, or where they do not cover each DOF once)."""
    names = dof_names(report)
    if names == hand.DOF_NAMES:
        return PAPER_LAYOUT
    n = len(names)
    raw = (report.get("hand") or {}).get("groups") or ()
    groups = tuple((str(label), tuple(int(k) for k in idx)) for label, idx in raw)
    if sorted(k for _, idx in groups for k in idx) != list(range(n)):
        groups = (("joints", tuple(range(n))),)
    fingers = "; ".join(f"{label}: {len(idx)}" for label, idx in groups)
    legend = f"Columns: the hand's {n} DOFs by finger ({fingers}). {LEVEL_LEGEND}"
    return Table3Layout(names, groups, names, legend, False)


class Table3Row(NamedTuple):
    """One Table III row: ``label`` ("Original", "1", ..., "6*"), the design's ``index``,
    ``levels`` (``n`` ints, DOF order; 24 for the paper hand), ``demoted`` (``n`` bools:
    demoted to produce this design) and whether it is the minimum-complexity design."""

    label: str
    index: int
    levels: tuple[int, ...]
    demoted: tuple[bool, ...]
    min_complexity: bool


def rows(report) -> list[Table3Row]:
    """Table III of a run: one :class:`Table3Row` per iteration, Original first."""
    m = int(report["minimum_complexity_iteration"])
    n = len(dof_names(report))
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
                tuple(k in marked for k in range(n)),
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


def markdown_table(labelled_rows, bold, table_layout: Table3Layout = PAPER_LAYOUT) -> str:
    """A Table III markdown table: ``labelled_rows`` are (label, ``n`` levels in DOF order),
    ``bold`` per row ``n`` bools (cells printed bold); columns as ``table_layout`` (default the
    paper hand's: 24 levels)."""
    cols = ["Iteration"]
    for label, idx in table_layout.groups:
        names = [table_layout.column_labels[k] for k in idx]
        cols += [f"{label} {names[0]}", *names[1:]]
    order = table_layout.order
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for (label, levels), marks in zip(labelled_rows, bold, strict=True):
        levels, marks = list(levels), list(marks)
        if len(levels) != len(order) or len(marks) != len(order):
            raise ValueError(
                f"markdown_table: row {label!r} has {len(levels)} levels and {len(marks)} marks, "
                f"expected {len(order)}"
            )
        cells = [f"**{levels[k]}**" if marks[k] else str(levels[k]) for k in order]
        lines.append("| " + " | ".join([label, *cells]) + " |")
    return "\n".join(lines)


def markdown(report) -> str:
    """Table III of a run as a markdown table (demoted cells bold) plus a legend."""
    rs, lay = rows(report), layout(report)
    table = markdown_table([(r.label, r.levels) for r in rs], [r.demoted for r in rs], lay)
    return (
        f"{table}\n\n**Bold** = DOF demoted to produce that design; `*` = minimum-complexity "
        f"design. {lay.legend}\n"
    )


def to_csv(report) -> str:
    """Table III as CSV text (see the module docstring for the ``*`` convention)."""
    buf = io.StringIO()
    buf.write(",".join(["iteration", *dof_names(report)]) + "\n")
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
    rs, lay = rows(report), layout(report)
    width = max(9, *(len(r.label) for r in rs))
    # one block per finger, its label above its cells, the joint's number in it (θk) below
    spans = [max(3 * len(idx) - 1, len(label)) for label, idx in lay.groups]
    group = "  ".join(f"{label:<{w}}" for (label, _), w in zip(lay.groups, spans, strict=True))
    print(f"{'':<{width}}  {group}".rstrip(), file=file)
    theta = "  ".join(
        f"{' '.join(f'{k:<2}' for k in range(1, len(idx) + 1)):<{w}}"
        for (_, idx), w in zip(lay.groups, spans, strict=True)
    )
    print(f"{'iteration':<{width}}  {theta}".rstrip(), file=file)
    for r in rs:
        cells = [f"{v}*" if b else f"{v} " for v, b in zip(r.levels, r.demoted, strict=True)]
        fingers = "  ".join(
            f"{' '.join(cells[k] for k in idx):<{w}}"
            for (_, idx), w in zip(lay.groups, spans, strict=True)
        )
        print(f"{r.label:<{width}}  {fingers}".rstrip(), file=file)
    print(
        "* after a level: demoted in that iteration; after an iteration: minimum complexity",
        file=file,
    )
    if not lay.is_paper:
        joints = "; ".join(
            f"{label}: " + ", ".join(f"{j} = {lay.dof_names[k]}" for j, k in enumerate(idx, 1))
            for label, idx in lay.groups
        )
        print(f"Joints: {joints}.", file=file)
    print(lay.legend, file=file)


def plot_heatmap(report, path) -> Path:
    """Table III as a heat-map (levels 1..4), demoted cells outlined in red."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    rs, lay = rows(report), layout(report)
    order = list(lay.order)
    n = len(order)
    lv = np.array([r.levels for r in rs])[:, order]
    marked = np.array([r.demoted for r in rs])[:, order]
    fig = Figure(figsize=(max(10.0, 0.4 * n), 0.45 * len(rs) + 1.8), layout="constrained")
    ax = fig.add_subplot()
    cmap = ListedColormap(["#f0f0f0", "#c6dbef", "#6baed6", "#2171b5"])
    im = ax.imshow(lv, cmap=cmap, norm=BoundaryNorm([0.5, 1.5, 2.5, 3.5, 4.5], 4), aspect="auto")
    for i in range(len(rs)):
        for k in range(n):
            color = "white" if lv[i, k] == 4 else "black"
            ax.text(k, i, str(lv[i, k]), ha="center", va="center", fontsize=8, color=color)
            if marked[i, k]:
                box = Rectangle((k - 0.45, i - 0.45), 0.9, 0.9, fill=False, ec="#d62728", lw=2.5)
                ax.add_patch(box).set_zorder(3)
    starts = np.cumsum([0] + [len(idx) for _, idx in lay.groups])
    for s in starts[1:-1]:  # finger separators, under the outlines
        ax.axvline(s - 0.5, color="white", lw=3, zorder=2)
    labels = [lay.column_labels[k] for k in order]
    if lay.is_paper:
        ax.set_xticks(range(n), labels, fontsize=8)
    else:
        ax.set_xticks(range(n), labels, fontsize=7, rotation=60, ha="right")
    ax.set_yticks(range(len(rs)), [r.label for r in rs])
    ax.set_ylabel("design iteration")
    top = ax.secondary_xaxis("top")
    centres = [s + (len(idx) - 1) / 2 for s, (_, idx) in zip(starts, lay.groups, strict=False)]
    top.set_xticks(centres, [label for label, _ in lay.groups])
    top.tick_params(length=0)
    fig.colorbar(im, ax=ax, ticks=[1, 2, 3, 4], label="level", shrink=0.8)
    ax.set_title("Table III - DOF levels (red outline: demoted in that iteration)")
    return atomic_png(path, fig)


__all__ = [
    "FINGER_LABELS",
    "LEVEL_LEGEND",
    "PAPER_LAYOUT",
    "THETA_LABELS",
    "THETA_LEGEND",
    "Table3Layout",
    "Table3Row",
    "dof_names",
    "elimination_iterations",
    "layout",
    "markdown",
    "markdown_table",
    "plot_heatmap",
    "print_table",
    "rows",
    "to_csv",
    "write",
]
