"""Everything a run writes at its end, from its report and checkpoint state.

Everything a run writes at its end, from its report and checkpoint state: the report
files (Table III, Figs. 8-9, MJCF, ``report.md/json``), the design analysis (PCA, coupling,
compliance, Figs. 10-11) and pictures of the minimum-complexity hand (Figs. 6-7).

The only module that imports :mod:`atr_jax.report`, :mod:`atr_jax.analysis` and
:mod:`atr_jax.render`, so the loop (:mod:`atr_jax.atr`) does not depend on them.

Any hand: the hand is :func:`atr_jax.report.hand_of` the report (the paper hand, or
the user's MJCF of ``report["config"]["hand"]`` read again); the solutions and grasps hold its
``n`` DOFs. Where an MJCF hand cannot be read any more (its file moved since the run), the
MJCF files and the hand pictures are skipped with a warning; the tables, figures and analysis
are written from the report alone.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from atr_jax import analysis, checkpoint, fileio, render, table3
from atr_jax import config as config_lib
from atr_jax import report as report_lib


def _hand(report: dict):
    """The run's :class:`~atr_jax.hand_model.HandModel`, or ``None`` (with a warning) where
    an MJCF hand cannot be read any more."""
    try:
        return report_lib.hand_of(report)
    except (ValueError, OSError) as e:
        warnings.warn(f"hand_iterNN.xml and the hand pictures not written: {e}", stacklevel=3)
        return None


def write(report: dict, state, out_dir: Path) -> None:
    """Report files (Table III, figures, MJCF, report.md/json), the design analysis (PCA,
    coupling, compliance) and pictures of the minimum-complexity hand (Fig. 6: initial, fully
    open, fully closed) and of one kept grasp per object with it (Fig. 7); ``state``: the
    run's :class:`~atr_jax.loop.LoopState`."""
    h = _hand(report)
    report_lib.write_all(report, out_dir, hand=h, hand_mjcf=h is not None)
    final = report["minimum_complexity_iteration"]
    n_dof = len(table3.dof_names(report))
    grasps = state.grasps.get(str(final), {})
    if h is not None:
        design = checkpoint.design_at(report["iterations"][final], h.design)
        geometry = None if h.is_paper else h  # the paper hand: its own hand-made geometry
        render.render_hand(design, geometry, path=out_dir / "fig6_final_hand.png")
        if grasps:
            from atr_jax import objects as objects_lib

            entries = report["config"].get("objects", [])
            meshes = config_lib.parse_objects([o for o in entries if not isinstance(o, str)])
            objs = {o.name: objects_lib.load_entry(o) for o in meshes}  # built-ins load by name
            shown = {n: {**g, "object": objs[n]} if n in objs else g for n, g in grasps.items()}
            render.render_grasps(shown, design, out_dir / "fig7_grasps.png", geometry=geometry)
    sols = {
        int(k): np.asarray(v, np.float64).reshape(-1, n_dof) for k, v in state.solutions.items()
    }
    usable = {k: v for k, v in sols.items() if len(v) >= 3}
    if 0 in usable and report["minimum_complexity_iteration"] in usable:
        analysis.write_analysis(report, usable, out_dir)
    fileio.atomic_json(out_dir / "grasps.json", state.grasps)


__all__ = ["write"]
