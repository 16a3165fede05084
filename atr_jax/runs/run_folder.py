"""A run folder read back: its config, report, designs and grasps (:func:`load_run`).

A run writes its folder as it goes (:mod:`atr_jax.atr.checkpoint`: the loop state after every
iteration; :mod:`atr_jax.reports.grasps`: every planned grasp of every design; ``report.json`` when it
ends). :func:`load_run` reads a finished, paused or killed run's folder into one
:class:`Run`: the config, the verified loop state, the report (for an unfinished run the
partial report its checkpoint gives, as ``atr-jax analyse`` prints), every evaluated design,
and the grasps of any design on demand.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from atr_jax.atr import checkpoint, loop
from atr_jax.atr import config as config_lib
from atr_jax.model import hand
from atr_jax.reports import grasps


@dataclasses.dataclass(frozen=True, eq=False)
class Run:
    """One run folder, read back (see the module docstring).

    Attributes:
      path: the run folder.
      config: the run's :class:`~atr_jax.atr.config.RunConfig` (from its checkpoint).
      state: the verified :class:`~atr_jax.atr.loop.LoopState` after the last iteration.
      report: ``report.json`` of a finished run, else the partial report of its checkpoint.
      finished: whether the stopping rule fired (a paused or killed run: False).
    """

    path: Path
    config: config_lib.RunConfig
    state: loop.LoopState
    report: dict
    finished: bool

    @property
    def designs(self) -> tuple[hand.HandDesign, ...]:
        """The design of every evaluated iteration (iteration ``i``: ``designs[i]``)."""
        base = self.config.hand_design()
        names = None if self.config.hand is None else base.names
        return tuple(
            hand.design_from_arrays(
                row["lower"], row["upper"], row["init"], base.bound_lower, base.bound_upper, names
            )
            for row in self.state.rows
        )

    @property
    def minimum_complexity_iteration(self) -> int | None:
        """The last iteration whose grasps met the quality criterion (None: none so far)."""
        return self.state.min_complexity

    def grasps(self, iteration: int | None = None) -> grasps.Grasps:
        """Every planned grasp of one design (:func:`atr_jax.reports.grasps.load_grasps`; ``None``:
        the minimum-complexity design)."""
        return grasps.load_grasps(self.path, iteration)


def load_run(run_dir) -> Run:
    """Read the run folder ``run_dir`` (finished, paused or killed) into a :class:`Run`.

    Raises ``ValueError`` naming the folder or file when it is no run folder or its checkpoint
    does not verify."""
    path = Path(run_dir)
    ckpt = path / checkpoint.CHECKPOINT
    if not ckpt.is_file():
        raise ValueError(
            f"load_run: {str(path)!r} has no {checkpoint.CHECKPOINT} (not a run folder, or the "
            "run stopped before its first iteration)"
        )
    saved, state = checkpoint.read(ckpt, require_hash=False)
    cfg = config_lib.from_dict(saved)
    report_path = path / "report.json"
    if report_path.is_file() and not state.live:
        report = json.loads(report_path.read_text())
    else:
        from atr_jax.runs import driver

        report = driver.build_report(cfg, state)
    return Run(path=path, config=cfg, state=state, report=report, finished=not state.live)


__all__ = ["Run", "load_run"]
