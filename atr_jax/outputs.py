"""Everything a run writes at its end, from its report and checkpoint state: the report
files (Table III, Figs. 8-9, MJCF, ``report.md/json``), the design analysis (PCA, coupling,
compliance, Figs. 10-11) and pictures of the minimum-complexity hand (Figs. 6-7).

The only module that imports :mod:`atr_jax.report`, :mod:`atr_jax.analysis` and
:mod:`atr_jax.render`, so the loop (:mod:`atr_jax.atr`) does not depend on them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from atr_jax import analysis, checkpoint, fileio, render
from atr_jax import config as config_lib
from atr_jax import report as report_lib


def write(report: dict, state: dict, out_dir: Path) -> None:
    """Report files (Table III, figures, MJCF, report.md/json), the design analysis (PCA,
    coupling, compliance) and pictures of the minimum-complexity hand (Fig. 6: initial, fully
    open, fully closed) and of one kept grasp per object with it (Fig. 7)."""
    report_lib.write_all(report, out_dir)
    final = report["minimum_complexity_iteration"]
    design = checkpoint.design_at(report["iterations"][final])
    render.render_hand(design, path=out_dir / "fig6_final_hand.png")
    grasps = state["grasps"].get(str(final), {})
    if grasps:
        from atr_jax import objects as objects_lib

        entries = report["config"].get("objects", [])
        meshes = config_lib.parse_objects([o for o in entries if not isinstance(o, str)])
        objs = {o.name: objects_lib.load_entry(o) for o in meshes}  # built-ins load by name
        shown = {n: {**g, "object": objs[n]} if n in objs else g for n, g in grasps.items()}
        render.render_grasps(shown, design, out_dir / "fig7_grasps.png")
    sols = {
        int(k): np.asarray(v, np.float64).reshape(-1, 24) for k, v in state["solutions"].items()
    }
    usable = {k: v for k, v in sols.items() if len(v) >= 3}
    if 0 in usable and report["minimum_complexity_iteration"] in usable:
        analysis.write_analysis(report, usable, out_dir)
    fileio.atomic_json(out_dir / "grasps.json", state["grasps"])


__all__ = ["write"]
