"""Everything a run writes at its end, from its report and checkpoint state.

Everything a run writes at its end, from its report and checkpoint state: the report
files (Table III, Figs. 8-9, MJCF, ``report.md/json``), the design analysis (PCA, coupling,
compliance, Figs. 10-11) and pictures of the minimum-complexity hand (Figs. 6-7).

The only module that imports :mod:`atr_jax.reports.report`, :mod:`atr_jax.reports.analysis` and
:mod:`atr_jax.reports.render`, so the loop (:mod:`atr_jax.runs.driver`) does not depend on them.

Any hand: the hand is :func:`atr_jax.reports.report.hand_of` the report (the paper hand, or
the user's MJCF of ``report["config"]["hand"]`` read again); the solutions and grasps hold its
``n`` DOFs. Where an MJCF hand cannot be read any more (its file moved since the run), the
MJCF files and the hand pictures are skipped with a warning; the tables, figures and analysis
are written from the report alone.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from atr_jax.atr import checkpoint, config
from atr_jax.atr.demotion import RANGE_TOL
from atr_jax.reports import analysis, render, sim, table3
from atr_jax.reports import grasps as grasps_lib
from atr_jax.reports import report as report_lib
from atr_jax.util import fileio


def _hand(report: dict):
    """The run's :class:`~atr_jax.model.hand_model.HandModel`, or ``None`` (with a warning) where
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
    run's :class:`~atr_jax.atr.loop.LoopState`."""
    h = _hand(report)
    report_lib.write_all(report, out_dir, hand=h, hand_mjcf=h is not None)
    final = report["minimum_complexity_iteration"]
    n_dof = len(table3.dof_names(report))
    grasps = state.grasps.get(str(final), {})
    if h is not None:
        design = checkpoint.design_at(report["iterations"][final], h.design)
        geometry = None if h.is_paper else h  # the paper hand: its own hand-made geometry
        render.render_hand(design, geometry, path=out_dir / "fig6_final_hand.png")
        names = report["iterations"][final].get("objects") or grasps  # every object of the run
        if names:
            from atr_jax.model import objects

            entries = report["config"].get("objects", [])
            meshes = config.parse_objects([o for o in entries if not isinstance(o, str)])
            objs = {o.name: objects.load_entry(o) for o in meshes}  # built-ins load by name
            # in the run's order; an object with no kept grasp is an empty panel, not dropped
            shown = {n: dict(grasps.get(n, {})) for n in names}
            shown = {n: {**g, "object": objs[n]} if n in objs else g for n, g in shown.items()}
            render.render_grasps(shown, design, out_dir / "fig7_grasps.png", geometry=geometry)
    sols = {
        int(k): np.asarray(v, np.float64).reshape(-1, n_dof) for k, v in state.solutions.items()
    }
    usable = {k: v for k, v in sols.items() if len(v) >= 3}
    if 0 in usable and report["minimum_complexity_iteration"] in usable:
        analysis.write_analysis(report, usable, out_dir)
    fileio.atomic_json(out_dir / "grasps.json", state.grasps)
    if h is not None:
        write_simulation(report, out_dir, h, usable)


def grasps_writer(out_dir: Path, objs, hand):
    """``(index, design, results, holds) -> None``: write a design's ``grasps_iterNN.npz``
    (:func:`atr_jax.reports.grasps.write_grasps`) into ``out_dir``; the loop calls it before each
    iteration's checkpoint."""

    def write(index, design, results, holds):
        grasps_lib.write_grasps(out_dir, index, design, results, holds, objs, hand)

    return write


def run_objects(report: dict) -> list:
    """The :class:`~atr_jax.model.objects.GraspObject` of every object of the report's run."""
    from atr_jax.model import objects

    cfg = report["config"]
    entries = config.parse_objects(list(cfg.get("objects", [])))
    return [objects.load_entry(o, friction=cfg.get("friction") or None) for o in entries]


def write_simulation(report: dict, out_dir: Path, hand, solutions=None, compliant=False) -> dict:
    """Every design's simulation files (:mod:`atr_jax.reports.sim`): ``sim_hand_iterNN.xml``, a
    ``scene_iterNN_<object>.xml`` per object with a keyframe per kept grasp (read from the
    design's ``grasps_iterNN.npz``; without one, e.g. a run older than those files, the scene
    has no keyframes) and, where ``solutions`` (``{iteration: kept grasps (m, n)}``) give
    coupling suggestions, ``coupling_iterNN.xml``. Returns ``{file name: path}``."""
    objs = run_objects(report)
    names = list(hand.dof_names)
    written = {}
    for it in report["iterations"]:
        i = int(it["index"])
        design = checkpoint.design_at(it, hand.design)
        try:
            g = grasps_lib.load_grasps(out_dir, i)
        except grasps_lib.GraspsError as e:
            warnings.warn(f"scene_iter{i:02d}_*.xml written without keyframes: {e}", stacklevel=2)
            g = None
        written.update(sim.write_iteration(out_dir, i, design, hand, objs, g, compliant=compliant))
        sols = (solutions or {}).get(i)
        if sols is not None:
            rng = np.asarray(it["upper"], np.float64) - np.asarray(it["lower"], np.float64)
            coup = analysis.coupling_suggestions(sols, rng > RANGE_TOL, names=names)
            path = sim.write_coupling(out_dir, i, coup.suggestions, sols, names)
            if path is not None:
                written[path.name] = path
    return written


__all__ = ["grasps_writer", "run_objects", "write", "write_simulation"]
