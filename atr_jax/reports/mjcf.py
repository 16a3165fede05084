"""The MJCF of a hand design (``hand_iterNN.xml`` of a run).

The MJCF of a hand design (``hand_iterNN.xml`` of a run): loadable by
``mujoco.MjModel.from_xml_path`` from any folder, with the limits at full precision.

* **The paper hand** (``hand=None`` or :func:`atr_jax.model.hand_model.paper`): the hand of
  :func:`atr_jax.model.hand.build_hand_spec` with the design's ranges, a free joint ``wrist`` and a
  keyframe ``init`` (the design's initial posture).
* **A user's MJCF hand**: the user's own file, read with :class:`mujoco.MjSpec`
  (includes resolved; :func:`write_hand` copies its asset files into ``assets/`` beside the
  written file and references them relatively, so a run folder moves whole; :func:`hand_xml`
  without ``out_dir`` makes ``meshdir``/``texturedir`` absolute instead), with each DOF joint's range set to the design's (``limited="true"``) and a
  keyframe ``atr_init`` added (replacing one of that name): the model's ``qpos0`` with the
  DOF joints at the design's initial posture. Everything else (other joints, a wrist or arm,
  actuators, sensors, the user's keyframes, model name) is the user's, as
  :meth:`mujoco.MjSpec.to_xml` writes it (radians).

In both, a locked DOF (``upper - lower < 2 * hand.LOCK_EPS``) gets the range
``value +- hand.LOCK_EPS`` about its midpoint (MuJoCo needs ``range[0] < range[1]``; reading
the file back with :func:`atr_jax.model.mjcf_hand.from_mjcf` gives the locked DOF again), and the
ranges and the keyframe are written with ``repr`` floats from the float64 input values.
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from atr_jax.atr import checkpoint
from atr_jax.model import hand as hand_lib
from atr_jax.model import hand_model
from atr_jax.util.fileio import atomic_write

INIT_KEY = "atr_init"  # the keyframe holding the design's initial posture (MJCF hands)


def no_log_file() -> None:
    """MuJoCo's warnings to the console only: no ``MUJOCO_LOG.TXT`` written into the working
    directory (MuJoCo's default) by a run, which stays inside ``--out`` and the cache."""
    cfg = mujoco.MjLogConfig()
    cfg.logto_console, cfg.logto_file = True, False
    cfg.set()


def _fmt_floats(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def _arrays(design_arrays, n: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """float64 ``lower, upper, init`` of a design or a report row (``n`` entries each when
    given), with a locked DOF's range widened to ``+-LOCK_EPS`` about its midpoint."""
    src = design_arrays
    if isinstance(design_arrays, hand_lib.HandDesign):
        d = design_arrays.validate()
        src = {k: getattr(d, k) for k in ("lower", "upper", "init")}
    lo, hi, q0 = (np.asarray(src[k], np.float64) for k in ("lower", "upper", "init"))
    if n is not None:
        for key, a in (("lower", lo), ("upper", hi), ("init", q0)):
            if a.shape != (n,):
                raise ValueError(f"hand_xml: {key} has shape {a.shape}, the hand has {n} DOFs")
    locked = hi - lo < 2 * hand_lib.LOCK_EPS
    mid = 0.5 * (lo + hi)
    lo = np.where(locked, mid - hand_lib.LOCK_EPS, lo)
    hi = np.where(locked, mid + hand_lib.LOCK_EPS, hi)
    return lo, hi, q0


def _paper_xml(design_arrays, geometry, name) -> str:
    if isinstance(design_arrays, hand_lib.HandDesign):
        design = design_arrays.validate()
    else:
        design = checkpoint.design_at(design_arrays)
    lo, hi, q0 = _arrays(design_arrays)
    root = ET.fromstring(hand_lib.build_hand_spec(design, geometry, name=name).to_xml())
    index = {n: k for k, n in enumerate(hand_lib.DOF_NAMES)}
    seen = 0
    for joint in root.iter("joint"):
        k = index.get(joint.get("name"))
        if k is not None:
            joint.set("range", _fmt_floats([lo[k], hi[k]]))
            seen += 1
    if seen != hand_lib.N_DOF:
        raise RuntimeError(f"hand_xml: found {seen} of the 24 DOF joints in the MJCF")
    for key in root.iter("key"):
        if key.get("name") == "init":
            qpos = key.get("qpos").split()
            key.set("qpos", " ".join(qpos[: len(qpos) - hand_lib.N_DOF]) + " " + _fmt_floats(q0))
    return ET.tostring(root, encoding="unicode") + "\n"


def _user_xml(design_arrays, h: hand_model.HandModel, out_dir=None) -> str:
    """The user's MJCF with the design's ranges (see the module docstring)."""
    names = h.dof_names
    lo, hi, q0 = _arrays(design_arrays, len(names))
    path = Path(h.source.spec.mjcf).absolute()
    spec = mujoco.MjSpec.from_file(str(path))
    hand_model.absolute_asset_dirs(spec, path.parent)
    if out_dir is not None:  # asset files copied beside the file, referenced relatively
        hand_model.portable_assets(spec, Path(out_dir))
    try:
        hand_model.set_ranges(spec, names, lo, hi)
    except ValueError as e:
        raise ValueError(f"{e} ({str(path)!r})") from None
    for key in list(spec.keys):
        if key.name == INIT_KEY:
            spec.delete(key)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = spec.compile()
    qpos = hand_model.init_qpos(model, names, q0)
    spec.add_key(name=INIT_KEY, qpos=qpos.tolist())
    root = ET.fromstring(spec.to_xml())
    index = {n: k for k, n in enumerate(names)}
    seen = set()
    for joint in root.iter("joint"):
        k = index.get(joint.get("name"))
        if k is not None:  # to_xml writes radians, with 6 digits: full precision here
            joint.set("range", _fmt_floats([lo[k], hi[k]]))
            seen.add(k)
    if len(seen) != len(names):
        missing = [names[k] for k in range(len(names)) if k not in seen]
        raise RuntimeError(f"hand_xml: joints {missing} not found in the written MJCF")
    for key in root.iter("key"):
        if key.get("name") == INIT_KEY:
            key.set("qpos", _fmt_floats(qpos))
    return ET.tostring(root, encoding="unicode") + "\n"


def hand_xml(
    design_arrays,
    geometry: hand_lib.HandGeometry | None = None,
    name="atr_hand",
    hand: hand_model.HandModel | None = None,
    out_dir=None,
) -> str:
    """MJCF text of a design (see the module docstring).

    ``MjSpec.to_xml`` prints 6 significant digits, which collapses a locked DOF's
    ``value +- LOCK_EPS`` range to ``range="v v"`` whenever ``|v| >~ 1`` (MuJoCo then refuses
    to load it). So the joint ranges and the initial-posture keyframe are rewritten with
    ``repr`` floats from the float64 input values, with the same +-``hand.LOCK_EPS`` widening.

    Args:
      design_arrays: a :class:`~atr_jax.model.hand.HandDesign` or a mapping with ``lower``,
        ``upper``, ``init`` (``n`` radians each, DOF order, e.g. a report row).
      geometry: the paper hand's dimensions (default the paper's; the paper hand only).
      name: the paper hand's model name (an MJCF hand keeps its own).
      hand: the hand (:class:`~atr_jax.model.hand_model.HandModel`; ``None``: the paper hand).
      out_dir: the folder the file will be in: an MJCF hand's asset files are copied into its
        ``assets/`` and referenced relatively (``None``: ``meshdir`` made absolute).
    """
    if hand is None or hand.is_paper:
        if geometry is None and hand is not None:
            geometry = hand.geometry
        return _paper_xml(design_arrays, geometry, name)
    return _user_xml(design_arrays, hand, out_dir)


def write_hand(design_arrays, path, geometry=None, name="atr_hand", hand=None) -> Path:
    """Write a design's MJCF (see :func:`hand_xml`) atomically; loadable by
    ``mujoco.MjModel.from_xml_path`` (the paper hand: ``nq == 31``, free wrist + 24 hinges);
    an MJCF hand's asset files are copied into ``assets/`` beside it (portable)."""
    path = Path(path)
    return atomic_write(path, hand_xml(design_arrays, geometry, name, hand, path.parent))


__all__ = ["INIT_KEY", "hand_xml", "no_log_file", "write_hand"]
