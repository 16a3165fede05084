"""Every planned grasp of a design as a file (``grasps_iterNN.npz``) and its loader.

Every planned grasp of each evaluated design is written into the run folder as
``grasps_iterNN.npz`` (NumPy's ``.npz``, no pickled objects: ``np.load(path)`` reads it) just
before the checkpoint of that iteration, atomically (a temp file, then ``os.replace``). The
file of an iteration that the checkpoint does not hold (a run killed between the two writes)
is not trusted: :func:`load_grasps` checks each file against ``checkpoint.json`` (the
iteration is there and its planned energies are the file's) and refuses it otherwise; the
resumed run plans that iteration again and replaces the file.

The schema (``G`` planned grasps: ``n_chains`` per object, objects in config order; ``n``
DOFs; ``S`` contact slots: one per hand link, then the palm's sectors):

| array | shape, dtype | what |
|---|---|---|
| ``meta`` | () str | JSON: format, version, iteration, frame, quaternion convention, units |
| ``joint_names`` | (n,) str | the hand's DOFs (the order of every joint array) |
| ``object_names`` | (O,) str | the run's object keys (config order) |
| ``object_index`` | (G,) int | each grasp's object (into ``object_names``) |
| ``chain`` | (G,) int | its chain within the object (0 .. n_chains - 1) |
| ``found`` | (G,) bool | the chain found a legal state (else: no grasp; the other values of the row are placeholders) |
| ``wrist_pos`` | (G, 3) float | the closed grasp's palm position (m) ... |
| ``wrist_quat`` | (G, 4) float | ... and orientation, MuJoCo's ``w x y z`` |
| ``preshape_wrist_pos`` | (G, 3) float | the planned (preshape) palm pose before the approach |
| ``preshape_wrist_quat`` | (G, 4) float |  |
| ``preshape_q`` | (G, n) float | planned joint values (rad; m for slides) |
| ``q`` | (G, n) float | closed joint values after autograsp |
| ``energy`` | (G,) float | contact energy, GraspIt's mm units (inf: not found) |
| ``epsilon`` | (G,) float | Ferrari-Canny epsilon (-1: not found) |
| ``force_closure`` | (G,) bool | ``epsilon > 0`` |
| ``kept`` | (G,) bool | among the design's top-k of its object |
| ``rank`` | (G,) int | rank among the kept grasps of its object (0 best; -1: not kept) |
| ``hold`` | (G,) bool | the physics check held it (valid where ``hold_checked``) |
| ``hold_checked`` | (G,) bool | the physics check ran on it (kept grasps of a run with ``hold_check``) |
| ``contact_pos`` | (G, S, 3) float | contact points on the object surface (m) |
| ``contact_normal`` | (G, S, 3) float | inward object normals at them |
| ``contact_valid`` | (G, S) bool | the slot touches (the mask of the two above) |
| ``contact_body`` | (S,) str | the hand body of each slot (palm sectors: the palm) |
| ``contact_body_id`` | (S,) int | its body id in the ``scene_iterNN_*.xml`` files |
| ``lower``, ``upper`` | (n,) float | the design's joint limits |

Frame: the *object frame* (the object's mesh coordinates), which is the world frame of the
run's ``scene_iterNN_<object>.xml``; the wrist pose is the pose of the hand's palm body (the
``mocap`` body of those scenes).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import re
import zipfile
from pathlib import Path

import numpy as np

from atr_jax.util.fileio import atomic_write

FORMAT = "atr-jax grasps"
VERSION = 1
FILE = "grasps_iter{:02d}.npz"
FRAME = "object"  # the object's mesh frame = the world frame of scene_iterNN_<object>.xml
QUATERNION = "w x y z"
_FILE_RE = re.compile(r"^grasps_iter(\d{2,})\.npz$")


class GraspsError(ValueError):
    """A run folder or grasps file that cannot be read (a ``ValueError``)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Grasps:
    """Every planned grasp of one design (the arrays of the module docstring's schema,
    read-only numpy arrays; strings as tuples). ``G`` grasps, ``n`` DOFs, ``S`` contact slots.

    Attributes:
      iteration: the design's ATR iteration.
      path: the file it was read from.
      meta: the file's metadata (format, version, frame, quaternion convention, units).
      joint_names, object_names, contact_body: names (see the schema).
      the arrays: object_index, chain, found, wrist_pos, wrist_quat, preshape_wrist_pos,
        preshape_wrist_quat, preshape_q, q, energy, epsilon, force_closure, kept, rank, hold,
        hold_checked, contact_pos, contact_normal, contact_valid, contact_body_id, lower, upper.
    """

    iteration: int
    path: Path
    meta: dict
    joint_names: tuple[str, ...]
    object_names: tuple[str, ...]
    contact_body: tuple[str, ...]
    object_index: np.ndarray
    chain: np.ndarray
    found: np.ndarray
    wrist_pos: np.ndarray
    wrist_quat: np.ndarray
    preshape_wrist_pos: np.ndarray
    preshape_wrist_quat: np.ndarray
    preshape_q: np.ndarray
    q: np.ndarray
    energy: np.ndarray
    epsilon: np.ndarray
    force_closure: np.ndarray
    kept: np.ndarray
    rank: np.ndarray
    hold: np.ndarray
    hold_checked: np.ndarray
    contact_pos: np.ndarray
    contact_normal: np.ndarray
    contact_valid: np.ndarray
    contact_body_id: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def __len__(self) -> int:
        return len(self.energy)

    @property
    def objects(self) -> tuple[str, ...]:
        """``(G,)`` the object key of each grasp."""
        return tuple(self.object_names[int(k)] for k in self.object_index)

    def wrist_matrix(self, k: int) -> np.ndarray:
        """``(3, 4)`` ``[rot | pos]`` palm pose of closed grasp ``k`` in the object frame."""
        return np.concatenate([quat_to_matrix(self.wrist_quat[k]), self.wrist_pos[k][:, None]], 1)


_NAMES = ("joint_names", "object_names", "contact_body")
_ARRAYS = tuple(f.name for f in dataclasses.fields(Grasps))[6:]


# ----------------------------------------------------------------------------- quaternions
def matrix_to_quat(rot) -> np.ndarray:
    """``(..., 4)`` unit quaternions ``w x y z`` (``w >= 0``) of rotation matrices ``(..., 3, 3)``
    (float64 numpy; Shepperd's method, as MuJoCo's ``mju_mat2Quat``)."""
    r = np.asarray(rot, np.float64)
    out = np.empty(r.shape[:-2] + (4,))
    for idx in np.ndindex(r.shape[:-2]):
        m = r[idx]
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = math.sqrt(tr + 1.0) * 2
            q = [
                0.25 * s,
                (m[2, 1] - m[1, 2]) / s,
                (m[0, 2] - m[2, 0]) / s,
                (m[1, 0] - m[0, 1]) / s,
            ]
        else:
            i = int(np.argmax(np.diag(m)))
            j, k = (i + 1) % 3, (i + 2) % 3
            s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
            q = [0.0] * 4
            q[0] = (m[k, j] - m[j, k]) / s
            q[1 + i] = 0.25 * s
            q[1 + j] = (m[j, i] + m[i, j]) / s
            q[1 + k] = (m[k, i] + m[i, k]) / s
        q = np.asarray(q) / np.linalg.norm(q)
        out[idx] = -q if q[0] < 0 else q
    return out


def quat_to_matrix(quat) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices of quaternions ``(..., 4)`` ``w x y z``."""
    q = np.asarray(quat, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def axis_angle_matrix(axis, angle) -> np.ndarray:
    """``(..., 3, 3)`` rotations by ``angle (...)`` about unit ``axis (..., 3)`` (Rodrigues)."""
    a = np.asarray(axis, np.float64)
    t = np.asarray(angle, np.float64)[..., None, None]
    k = np.zeros(a.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * (k @ k)


def preshape_pose(x, com) -> tuple[np.ndarray, np.ndarray]:
    """``(pos (N, 3), rot (N, 3, 3))`` palm poses in the object frame of planned states
    ``x (N, 6 + n)`` (:func:`atr_jax.planning.anneal.wrist_pose`, whose translation is relative to the
    object's centre of mass ``com``), in float64 numpy."""
    x = np.asarray(x, np.float64)
    theta, phi, alpha = x[:, 3], x[:, 4], x[:, 5]
    axis = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    return x[:, :3] + np.asarray(com, np.float64), axis_angle_matrix(axis, alpha)


# ----------------------------------------------------------------------------- writing
def contact_bodies(hand) -> tuple[str, ...]:
    """The hand body of each contact slot: its links, then the palm once per palm sector."""
    from atr_jax.model.hand_model import N_PALM_SECTORS

    return tuple(hand.layout.links) + (hand.palm,) * N_PALM_SECTORS


def grasp_arrays(index: int, design, results, holds, objs, hand) -> dict:
    """The arrays of one design's ``grasps_iterNN.npz`` (the module docstring's schema).

    Args:
      index: the ATR iteration; design: its :class:`~atr_jax.model.hand.HandDesign`.
      results: one :class:`~atr_jax.grasp.evaluate.ObjectResult` per object (numpy).
      holds: per object a ``(top_k,)`` bool mask aligned with ``kept_mask`` (the physics
        check), or ``None`` where it did not run.
      objs: the run's :class:`~atr_jax.model.objects.GraspObject` list (names, centres of mass).
      hand: the :class:`~atr_jax.model.hand_model.HandModel` (joint and contact body names).
    """
    import mujoco

    names = contact_bodies(hand)
    model = hand.spec(design, free_wrist=False).compile()
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in names]
    cols: dict[str, list] = {k: [] for k in _ARRAYS if k not in ("contact_body_id",)}
    n_dof = len(hand.dof_names)
    for o, (r, obj) in enumerate(zip(results, objs, strict=True)):
        n = len(r.energies)
        rank = np.full(n, -1, np.int64)
        hold = np.zeros(n, bool)
        checked = np.zeros(n, bool)
        for slot, g in enumerate(np.asarray(r.kept_index)):
            if g >= 0:
                rank[g] = slot
                if holds is not None and holds[o] is not None:
                    checked[g], hold[g] = True, bool(holds[o][slot])
        ppos, prot = preshape_pose(r.preshape_x, obj.com)
        wrist = np.asarray(r.grasp_wrist, np.float64)
        cols["object_index"].append(np.full(n, o, np.int64))
        cols["chain"].append(np.arange(n, dtype=np.int64))
        cols["found"].append(np.isfinite(r.energies))
        cols["wrist_pos"].append(wrist[:, :, 3])
        cols["wrist_quat"].append(matrix_to_quat(wrist[:, :, :3]))
        cols["preshape_wrist_pos"].append(ppos)
        cols["preshape_wrist_quat"].append(matrix_to_quat(prot))
        cols["preshape_q"].append(np.asarray(r.preshape_x, np.float64)[:, -n_dof:])
        cols["q"].append(np.asarray(r.grasp_q, np.float64))
        cols["energy"].append(np.asarray(r.energies, np.float64))
        cols["epsilon"].append(np.asarray(r.epsilon, np.float64))
        cols["force_closure"].append(np.asarray(r.force_closure, bool))
        cols["kept"].append(rank >= 0)
        cols["rank"].append(rank)
        cols["hold"].append(hold)
        cols["hold_checked"].append(checked)
        cols["contact_pos"].append(np.asarray(r.contact_pos, np.float64))
        cols["contact_normal"].append(np.asarray(r.contact_normal, np.float64))
        cols["contact_valid"].append(np.asarray(r.contact_valid, bool))
    out = {k: np.concatenate(v) for k, v in cols.items() if k not in ("lower", "upper")}
    out["lower"] = np.asarray(design.lower, np.float64)
    out["upper"] = np.asarray(design.upper, np.float64)
    out["contact_body_id"] = np.asarray(ids, np.int64)
    out["joint_names"] = np.asarray(hand.dof_names, str)
    out["object_names"] = np.asarray([o.name for o in objs], str)
    out["contact_body"] = np.asarray(names, str)
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "iteration": int(index),
        "hand": hand.name,
        "frame": FRAME,
        "frame_note": "the object's mesh frame: the world frame of scene_iterNN_<object>.xml; "
        "wrist_*: the pose of the palm body",
        "quaternion": QUATERNION,
        "units": {"length": "m", "angle": "rad", "energy": "GraspIt mm units"},
    }
    out["meta"] = np.asarray(json.dumps(meta))
    return out


def write_grasps(out_dir, index: int, design, results, holds, objs, hand) -> Path:
    """Write ``grasps_iterNN.npz`` of one design (:func:`grasp_arrays`) atomically into
    ``out_dir``; returns its path."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **grasp_arrays(index, design, results, holds, objs, hand))
    return atomic_write(Path(out_dir) / FILE.format(int(index)), buf.getvalue())


# ----------------------------------------------------------------------------- reading
def _checkpoint_state(run_dir: Path):
    """The run's loop state (:func:`atr_jax.atr.checkpoint.read`: the checkpoint verified)."""
    from atr_jax.atr import checkpoint

    path = run_dir / "checkpoint.json"
    if not path.is_file():
        raise GraspsError(
            f"load_grasps: {str(run_dir)!r} has no checkpoint.json (not a run folder, or the "
            "run stopped before its first iteration)"
        )
    try:
        return checkpoint.read(path, require_hash=False)[1]
    except ValueError as e:
        raise GraspsError(f"load_grasps: {str(path)!r} cannot be read ({e})") from None


def iterations(run_dir) -> list[int]:
    """The iterations whose grasps file is in ``run_dir`` (whether trusted or not)."""
    return sorted(int(m.group(1)) for p in Path(run_dir).iterdir() if (m := _FILE_RE.match(p.name)))


def load_grasps(run_dir, iteration: int | None = None) -> Grasps:
    """Every planned grasp of one design of the run in ``run_dir`` (:class:`Grasps`).

    ``iteration``: the ATR iteration (``None``: the minimum-complexity design, the report's
    ``minimum_complexity_iteration``; of a partial run, the last design that met the quality
    criterion so far). Raises :class:`GraspsError` (a ``ValueError``) naming the folder or file
    when the folder is no run, the iteration is not in its checkpoint, its file is missing or
    does not match the checkpoint (written by a run killed before that iteration's
    checkpoint)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise GraspsError(f"load_grasps: no run folder {str(run_dir)!r}")
    state = _checkpoint_state(run_dir)
    done = state.n_done
    if iteration is None:
        iteration = int(state.min_complexity or 0)
    if isinstance(iteration, bool) or not isinstance(iteration, int | np.integer):
        raise GraspsError(f"load_grasps: iteration must be an int, got {iteration!r}")
    iteration = int(iteration)
    if not 0 <= iteration < done:
        have = f"iterations 0-{done - 1}" if done else "no iteration"
        raise GraspsError(
            f"load_grasps: iteration {iteration} is not in {str(run_dir)!r} (its checkpoint "
            f"holds {have})"
        )
    path = run_dir / FILE.format(iteration)
    if not path.is_file():
        raise GraspsError(
            f"load_grasps: {str(path)!r} is missing (a run written before grasps files "
            "existed? `atr-jax analyse` does not re-plan)"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data.pop("meta")))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise GraspsError(f"load_grasps: {str(path)!r} cannot be read ({e})") from None
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise GraspsError(
            f"load_grasps: {str(path)!r}: format {meta.get('format')!r} version "
            f"{meta.get('version')!r}, expected {FORMAT!r} version {VERSION}"
        )
    missing = sorted((set(_ARRAYS) | set(_NAMES)) - set(data))
    if missing or meta.get("iteration") != iteration:
        raise GraspsError(f"load_grasps: {str(path)!r}: not iteration {iteration}'s grasps file")
    energies = np.asarray((state.energies or {}).get(str(iteration), []), np.float64)
    if not np.array_equal(energies, data["energy"]):
        raise GraspsError(
            f"load_grasps: {str(path)!r} does not match the checkpoint's iteration {iteration} "
            "(left by a run killed before that iteration's checkpoint): resume the run"
        )
    for a in data.values():
        a.setflags(write=False)
    return Grasps(
        iteration=iteration,
        path=path,
        meta=meta,
        **{k: tuple(str(s) for s in data[k]) for k in _NAMES},
        **{k: data[k] for k in _ARRAYS},
    )


__all__ = [
    "FILE",
    "FORMAT",
    "FRAME",
    "Grasps",
    "GraspsError",
    "QUATERNION",
    "VERSION",
    "axis_angle_matrix",
    "contact_bodies",
    "grasp_arrays",
    "iterations",
    "load_grasps",
    "matrix_to_quat",
    "preshape_pose",
    "quat_to_matrix",
    "write_grasps",
]
