"""GraspIt's autograsp as a fixed-length JAX rollout.

GraspIt's autograsp as a fixed-length JAX rollout over the scene's distance field
(paper Sec. IV-A; ../shared/spec/GRASPIT.md section 3).

1. **Approach.** The hand translates along its approach direction (the paper hand: the palm
   normal) until its first contact (gap
   <= ``gap_tol`` = 0.1 mm) with the object or an obstacle. Sphere tracing on the distance field
   replaces GraspIt's 10 mm steps with bisection: each step moves by the current clearance
   (capped at ``approach_step``), which can never penetrate, so the gap ends in
   [0, gap_tol]; a preshape already in collision first backs off along -normal (at most
   ``approach_max``). If nothing is met within ``approach_max`` the hand goes back to its preshape
   (GraspIt's approachToContact fails and the fingers close from where the hand was).
2. **Close.** Only the hand's closing joints move (the paper hand: the flexion DOFs), each at
   its closing velocity (:mod:`atr_jax.model.hand_model`; the paper hand: proximal 1, distal 0.5)
   toward the limit on its side. A finger (a child subtree of the palm) is parametrised by its
   closing time ``t`` (the paper hand: radians of proximal travel). Each iteration either *marches* (advancing ``t`` by the
   larger of a provably safe step, clearance / lever arm, and ``march_step``) or, once a step has
   made a moving link collide, *bisects* the bracket until it is shorter than ``t_tol`` (so the
   link stops within 0.1 mm of the surface). When a link touches, the joints that move it stop
   and the others keep going (GraspIt: all joints from the touching link back to the base
   stop): the paper hand's proximal link stops its proximal joint, its distal link both.
   Links also stop on self-collision (the paper hand: finger-finger and distal-palm). Locked / demoted DOFs only move inside their (possibly zero) range.
3. **Contacts.** One fixed slot per link and four on the palm, valid when the closest
   legality sphere is within ``contact_tol`` (0.2 mm) of the *object* (obstacles give no
   contacts): position on the object surface, inward object normal, friction.

Collision uses exactly the planner's legality geometry (energy.py: spheres, capsules, palm
cylinder), so the grasp that autograsp returns is legal by the planner's own check.
Kernels are for ONE grasp; :func:`atr_jax.grasp.evaluate.grasp_and_score` vmaps them.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.model import distance, hand_model
from atr_jax.planning import energy

N_PALM_SLOTS = hand_model.N_PALM_SECTORS  # palm contact slots; a hand has one per link too


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AutograspParams:
    """Autograsp settings (metres / radians). Traced leaves, so a sweep can vmap them;
    ``approach_iters`` and ``close_iters`` are static loop lengths. The joints' closing
    velocities are the hand's (:attr:`atr_jax.model.hand_model.HandModel.close_velocity`)."""

    approach_step: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(0.01))
    approach_max: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(0.25))
    gap_tol: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(1e-4))
    contact_tol: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(2e-4))
    march_step: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(0.05))
    t_max: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(5.0))
    approach_iters: int = dataclasses.field(default=48, metadata=dict(static=True))
    close_iters: int = dataclasses.field(default=96, metadata=dict(static=True))


class Grasp(NamedTuple):
    """Result of one autograsp (leading batch axes when vmapped).

    wrist_pos (3,), wrist_rot (3, 3), q (n,): the closed grasp; approached () bool: the
    approach met something; contact_pos (L + 4, 3), contact_normal (L + 4, 3) inward object
    normals, contact_valid (L + 4,) bool (slots: the hand's L links in its layout's order - the
    paper hand: 8, proximal/distal per finger - then 4 palm sectors); link_clearance (L + 1,):
    final clearance of the links and the palm (m); finger_done (F,) bool: the finger stopped
    before ``close_iters`` ran out.
    """

    wrist_pos: jax.Array
    wrist_rot: jax.Array
    q: jax.Array
    approached: jax.Array
    contact_pos: jax.Array
    contact_normal: jax.Array
    contact_valid: jax.Array
    link_clearance: jax.Array
    finger_done: jax.Array


def _onehot(index, n: int) -> np.ndarray:
    """Static ``(len(index), n)`` one-hot rows (an index of -1 gives a zero row)."""
    idx = np.asarray(index, np.int64).reshape(-1)
    out = np.zeros((len(idx), n), np.float32)
    rows = np.nonzero(idx >= 0)[0]
    out[rows, idx[rows]] = 1.0
    return out


def _sphere_groups(scene) -> tuple[np.ndarray, np.ndarray]:
    """Static one-hot ``(P, L)`` link membership and ``(P, 4)`` palm-sector membership."""
    link = _onehot(scene.sphere_link, scene.n_links)
    return link, _onehot(scene.palm_sector, N_PALM_SLOTS)


def _group_min(values: jax.Array, groups: np.ndarray) -> jax.Array:
    """Min of ``values (P,)`` within each column of a one-hot ``(P, G)`` mask -> ``(G,)``
    (``inf`` for an empty column)."""
    if groups.shape[0] == 0:
        return jnp.full((groups.shape[1],), jnp.inf, values.dtype)
    return jnp.min(jnp.where(groups > 0, values[:, None], jnp.inf), axis=0)


def _group_any(values: jax.Array, groups: np.ndarray) -> jax.Array:
    """Any of ``values (P,)`` within each column of a static ``(P, G)`` mask -> ``(G,)``."""
    if groups.shape[0] == 0:
        return jnp.zeros((groups.shape[1],), bool)
    return jnp.any((groups > 0) & values[:, None], axis=0)


def link_clearances(scene, pts: energy.HandPoints) -> jax.Array:
    """``(L,)`` clearance of each link: against object + obstacles, the links and palm parts
    it may not touch (the scene's capsule pairs), and (the paper hand's distal links) the palm
    cylinder. Negative means collision."""
    link, _ = _sphere_groups(scene)
    sd = jax.vmap(energy.collide_distance, in_axes=(None, 0))(scene, pts.sphere_pos)
    world = _group_min(sd - scene.sphere_radius, link)
    clear = world
    if scene.capsule_pairs:
        i, j = np.asarray(scene.capsule_pairs).T
        seg = jax.vmap(energy.segment_distance)(
            pts.capsule_a[i], pts.capsule_b[i], pts.capsule_a[j], pts.capsule_b[j]
        )
        gap = seg - scene.capsule_radius[i] - scene.capsule_radius[j]
        cap_link = np.asarray(scene.capsule_link)
        pair_onehot = np.maximum(
            _onehot(cap_link[i], scene.n_links), _onehot(cap_link[j], scene.n_links)
        )
        clear = jnp.minimum(clear, _group_min(gap, pair_onehot))
    if scene.distal_spheres:
        distal = np.asarray(scene.distal_spheres)
        pd = energy.palm_distance(scene, pts.palm_pos, pts.palm_rot, pts.sphere_pos[distal])
        clear = jnp.minimum(clear, _group_min(pd - scene.sphere_radius[distal], link[distal]))
    return clear


def approach_direction(scene, wrist_rot: jax.Array) -> jax.Array:
    """``(3,)`` the approach direction in the object frame (the palm frame's
    ``scene.approach``; exact for an axis direction such as the paper hand's +z)."""
    out = None
    for k, a in enumerate(scene.approach):
        if a == 0.0:
            continue
        term = wrist_rot[:, k] if a == 1.0 else a * wrist_rot[:, k]
        out = term if out is None else out + term
    return out


def approach(scene, wrist_pos, wrist_rot, q, params: AutograspParams):
    """Translate along the approach direction to first contact. Returns ``(wrist_pos,
    approached)``."""
    pts = energy.hand_points(scene, wrist_pos, wrist_rot, q)
    normal = approach_direction(scene, wrist_rot)

    def clearance(s):
        centres = pts.sphere_pos + s * normal[None, :]
        sd = jax.vmap(energy.collide_distance, in_axes=(None, 0))(scene, centres)
        return jnp.min(sd - scene.sphere_radius)

    def body(s, _):
        c = clearance(s)
        # In collision (c < 0): back off along -normal (GraspIt backs off first), overshooting
        # by gap_tol / 2 so the trace leaves the surface in finitely many steps.
        back = jnp.maximum(c - 0.5 * params.gap_tol, -params.approach_step)
        fwd = jnp.minimum(c, params.approach_step)
        move = jnp.where(c > params.gap_tol, fwd, jnp.where(c < 0, back, 0.0))
        return jnp.clip(s + move, -params.approach_max, params.approach_max), None

    s, _ = jax.lax.scan(body, jnp.zeros_like(wrist_pos[0]), None, length=params.approach_iters)
    c = clearance(s)
    approached = (c >= 0) & (c <= params.gap_tol)
    s = jnp.where(approached, s, 0.0)
    return wrist_pos + s * normal, approached


class _CloseState(NamedTuple):
    t: jax.Array  # (F,) accepted closing time per finger
    hi: jax.Array  # (F,) bracket end (inf: marching)
    hit: jax.Array  # (L,) bool: the link collided at its finger's hi
    stop: jax.Array  # (J,) time at which each closing joint stopped (inf: moving)
    clear: jax.Array  # (F,) min clearance of the finger's moving links at t


def close(scene, wrist_pos, wrist_rot, q0, lower, upper, params: AutograspParams):
    """Close the closing joints (see the module docstring). Returns ``(q, finger_done)``."""
    cj = np.asarray(scene.closing, np.int64)  # closing joints (DOF indices)
    n_f, n_l = scene.n_fingers, scene.n_links
    joint_f = _onehot(scene.closing_finger, n_f)  # (J, F)
    link_f = _onehot(scene.link_finger, n_f)  # (L, F)
    moves = np.asarray(scene.link_joints, bool).reshape(n_l, len(cj))  # (L, J)
    jf = np.maximum(np.asarray(scene.closing_finger, np.int64), 0)
    lf = np.asarray(scene.link_finger, np.int64)
    v = scene.close_velocity
    q_c = q0[cj]
    # Time each joint reaches its limit in its closing direction (a locked joint: 0).
    room = jnp.where(v > 0, upper[cj] - q_c, q_c - lower[cj])
    t_lim = jnp.maximum(room, 0.0) / jnp.maximum(jnp.abs(v), 1e-9)
    lever = jnp.maximum(scene.finger_lever, 1e-9)
    t_tol = params.gap_tol / lever

    def per_joint(x):  # (F,) -> (J,)
        return x[jf]

    def angles(t, stop):
        tj = jnp.minimum(jnp.minimum(per_joint(t), stop), t_lim)
        return q0.at[cj].set(q_c + v * tj)

    def joint_end(stop):
        return jnp.minimum(stop, t_lim)

    def finished(s):
        done_j = per_joint(s.t) >= joint_end(s.stop)
        return ~_group_any(~done_j, joint_f)

    def evaluate(q):
        pts = energy.hand_points(scene, wrist_pos, wrist_rot, q)
        return link_clearances(scene, pts)

    def body(s: _CloseState, _):
        done = finished(s) | (s.t >= params.t_max)
        end_j = jnp.where(joint_f > 0, joint_end(s.stop)[:, None], -jnp.inf)
        t_end = jnp.minimum(jnp.max(end_j, axis=0, initial=-jnp.inf), params.t_max)
        safe = jnp.maximum(s.clear, 0.0) / lever
        march = jnp.minimum(s.t + jnp.maximum(safe, params.march_step), t_end)
        bracket = jnp.isfinite(s.hi)
        cand = jnp.where(done, s.t, jnp.where(bracket, 0.5 * (s.t + s.hi), march))
        c = evaluate(angles(cand, s.stop))  # (L,)
        joint_moves = per_joint(s.t) < joint_end(s.stop)  # (J,)
        link_moves = jnp.any(moves & joint_moves[None, :], axis=1)  # (L,)
        hit_l = link_moves & (c < 0)
        hit = _group_any(hit_l, link_f) & ~done  # (F,)
        t = jnp.where(hit | done, s.t, cand)
        hi = jnp.where(hit, cand, s.hi)
        hit_link = jnp.where(hit[lf], hit_l, s.hit)
        clear = jnp.where(
            hit | done, s.clear, _group_min(jnp.where(link_moves, c, jnp.inf), link_f)
        )
        # Resolve a bracket that is short enough: stop the joints that move a touching link
        # (GraspIt: every joint from the touching link back to the base), at t.
        resolve = jnp.isfinite(hi) & (hi - t <= t_tol)
        touched = jnp.any(moves & hit_link[:, None], axis=0)  # (J,)
        stop = jnp.where(per_joint(resolve) & touched, jnp.minimum(s.stop, per_joint(t)), s.stop)
        hi = jnp.where(resolve, jnp.inf, hi)
        # Keep ``clear`` (the clearance at t of the links that were moving, a lower bound for
        # those still moving): resetting it to inf made the next march jump straight to t_end.
        return _CloseState(t, hi, hit_link, stop, clear), None

    zero = jnp.zeros((n_f,), q0.dtype)
    s0 = _CloseState(
        zero,
        jnp.full((n_f,), jnp.inf, q0.dtype),
        jnp.zeros((n_l,), bool),
        jnp.full((len(cj),), jnp.inf, q0.dtype),
        _group_min(evaluate(q0), link_f),
    )
    s, _ = jax.lax.scan(body, s0, None, length=params.close_iters)
    return angles(s.t, s.stop), finished(s) | (s.t >= params.t_max)


def contacts(scene, pts: energy.HandPoints, params: AutograspParams):
    """Contact slots (see :class:`Grasp`) from the closest sphere of each link/palm sector."""
    link, palm_groups = _sphere_groups(scene)
    groups = np.concatenate([link, palm_groups], axis=1)  # (P, 12)
    d, n = jax.vmap(distance.grid_distance_and_normal, in_axes=(None, 0))(
        scene.field, pts.sphere_pos
    )
    gap = d - scene.sphere_radius
    gmin = _group_min(gap, groups)  # (12,)
    # First sphere attaining the group minimum (min, then argmax of equality: MEASURED.md).
    is_min = (groups > 0) & (gap[:, None] <= gmin[None, :])
    k = jnp.argmax(is_min, axis=0)
    closest = pts.sphere_pos[k] - d[k][:, None] * n[k]
    valid = gmin <= params.contact_tol
    return closest, -n[k], valid, gmin


def autograsp(
    scene, wrist_pos, wrist_rot, q, lower, upper, params: AutograspParams | None = None
) -> Grasp:
    """Approach + close + contacts for ONE preshape (see the module docstring).

    Args:
      scene: :class:`atr_jax.model.scene.Scene`.
      wrist_pos, wrist_rot: ``(3,)``, ``(3, 3)`` preshape wrist pose in the object frame.
      q: ``(24,)`` preshape joint angles; lower, upper: ``(24,)`` the design's limits.
      params: :class:`AutograspParams`.
    """
    params = AutograspParams() if params is None else params
    pos, approached = approach(scene, wrist_pos, wrist_rot, q, params)
    q_closed, done = close(scene, pos, wrist_rot, q, lower, upper, params)
    pts = energy.hand_points(scene, pos, wrist_rot, q_closed)
    cpos, cnormal, cvalid, _ = contacts(scene, pts, params)
    link_c = link_clearances(scene, pts)
    sd = jax.vmap(energy.collide_distance, in_axes=(None, 0))(scene, pts.sphere_pos)
    palm_c = jnp.min(
        jnp.where(np.asarray(scene.sphere_body) == 0, sd - scene.sphere_radius, jnp.inf)
    )
    return Grasp(
        pos,
        wrist_rot,
        q_closed,
        approached,
        cpos,
        cnormal,
        cvalid,
        jnp.concatenate([link_c, palm_c[None]]),
        done,
    )


__all__ = [
    "AutograspParams",
    "Grasp",
    "approach",
    "autograsp",
    "close",
    "contacts",
    "link_clearances",
]
