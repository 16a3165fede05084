"""The MJCF of a hand design (``hand_iterNN.xml`` of a run): loadable by
``mujoco.MjModel.from_xml_path``, with the limits at full precision."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from atr_jax import checkpoint, hand
from atr_jax.fileio import atomic_write


def _fmt_floats(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def hand_xml(design_arrays, geometry: hand.HandGeometry | None = None, name="atr_hand") -> str:
    """MJCF text of a design: ``hand.build_hand_spec(...).to_xml()`` with full-precision limits.

    ``MjSpec.to_xml`` prints 6 significant digits, which collapses a locked DOF's
    ``value +- LOCK_EPS`` range to ``range="v v"`` whenever ``|v| >~ 1`` (MuJoCo then refuses
    to load it). So the joint ranges and the ``init`` keyframe are rewritten with ``repr``
    floats from the float64 input values, with the same +-``hand.LOCK_EPS`` widening.

    Args:
      design_arrays: a :class:`~atr_jax.hand.HandDesign` or a mapping with ``lower``,
        ``upper``, ``init`` (24 radians each, e.g. a report row).
    """
    if isinstance(design_arrays, hand.HandDesign):
        design = design_arrays.validate()
        src = {k: getattr(design, k) for k in ("lower", "upper", "init")}
    else:
        design, src = checkpoint.design_at(design_arrays), design_arrays
    lo, hi, q0 = (np.asarray(src[k], np.float64) for k in ("lower", "upper", "init"))
    locked = hi - lo < 2 * hand.LOCK_EPS
    mid = 0.5 * (lo + hi)
    lo = np.where(locked, mid - hand.LOCK_EPS, lo)
    hi = np.where(locked, mid + hand.LOCK_EPS, hi)
    root = ET.fromstring(hand.build_hand_spec(design, geometry, name=name).to_xml())
    index = {n: k for k, n in enumerate(hand.DOF_NAMES)}
    seen = 0
    for joint in root.iter("joint"):
        k = index.get(joint.get("name"))
        if k is not None:
            joint.set("range", _fmt_floats([lo[k], hi[k]]))
            seen += 1
    if seen != hand.N_DOF:
        raise RuntimeError(f"hand_xml: found {seen} of the 24 DOF joints in the MJCF")
    for key in root.iter("key"):
        if key.get("name") == "init":
            qpos = key.get("qpos").split()
            key.set("qpos", " ".join(qpos[: len(qpos) - hand.N_DOF]) + " " + _fmt_floats(q0))
    return ET.tostring(root, encoding="unicode") + "\n"


def write_hand(design_arrays, path, geometry=None, name="atr_hand") -> Path:
    """Write a design's MJCF (see :func:`hand_xml`) atomically; loadable by
    ``mujoco.MjModel.from_xml_path`` (``nq == 31``: free wrist + 24 hinges)."""
    return atomic_write(path, hand_xml(design_arrays, geometry, name))


__all__ = ["hand_xml", "write_hand"]
