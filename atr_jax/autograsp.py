"""GraspIt's autograsp as a fixed-length JAX rollout over the scene's distance field
(paper Sec. IV-A; ../shared/spec/GRASPIT.md section 3).

1. **Approach.** The hand translates along its palm normal until its first contact (gap
   <= ``gap_tol`` = 0.1 mm) with the object or an obstacle. Sphere tracing on the distance field
   replaces GraspIt's 10 mm steps with bisection: each step moves by the current clearance
   (capped at ``approach_step``), which can never penetrate, so the gap ends in
   [0, gap_tol]; a preshape already in collision first backs off along -normal (at most
   ``approach_max``). If nothing is met within ``approach_max`` the hand goes back to its preshape
   (GraspIt's approachToContact fails and the fingers close from where the hand was).
2. **Close.** Only flexion DOFs move, each toward its upper limit, distal joints at
   ``distal_ratio`` (50 %) of the proximal velocity. A finger is parametrised by its closing time
   ``t`` (radians of proximal travel). Each iteration either *marches* (advancing ``t`` by the
   larger of a provably safe step, clearance / lever arm, and ``march_step``) or, once a step has
   made a moving link collide, *bisects* the bracket until it is shorter than ``t_tol`` (so the
   link stops within 0.1 mm of the surface). When the proximal link touches, the proximal joint
   stops and the distal keeps going; when the distal link touches, both stop (GraspIt: all
   joints from the touching link back to the base stop). Links also stop on finger-finger and
   distal-palm collision. Locked / demoted DOFs only move inside their (possibly zero) range.
3. **Contacts.** One fixed slot per finger link and four on the palm, valid when the closest
   legality sphere is within ``contact_tol`` (0.2 mm) of the *object* (obstacles give no
   contacts): position on the object surface, inward object normal, friction.

Collision uses exactly the planner's legality geometry (energy.py: spheres, capsules, palm
cylinder), so the grasp that autograsp returns is legal by the planner's own check.
Kernels are for ONE grasp; :func:`atr_jax.evaluate.grasp_and_score` vmaps them.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax import distance, energy
from atr_jax import hand as hand_lib

N_PALM_SLOTS = 4
N_LINK_SLOTS = 8
N_SLOTS = N_LINK_SLOTS + N_PALM_SLOTS


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AutograspParams:
    """Autograsp settings (metres / radians). Traced leaves, so a sweep can vmap them;
    ``approach_iters`` and ``close_iters`` are static loop lengths."""

    approach_step: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(0.01))
    approach_max: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(0.25))
    gap_tol: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(1e-4))
    contact_tol: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(2e-4))
    march_step: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(0.05))
    distal_ratio: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(0.5))
    t_max: jax.Array = dataclasses.field(default_factory=lambda: jnp.float32(5.0))
    approach_iters: int = dataclasses.field(default=48, metadata=dict(static=True))
    close_iters: int = dataclasses.field(default=96, metadata=dict(static=True))


class Grasp(NamedTuple):
    """Result of one autograsp (leading batch axes when vmapped).

    wrist_pos (3,), wrist_rot (3, 3), q (24,): the closed grasp; approached () bool: the
    approach met something; contact_pos (12, 3), contact_normal (12, 3) inward object normals,
    contact_valid (12,) bool (slots: 8 links in finger order proximal/distal, then 4 palm
    sectors); link_clearance (9,): final clearance of the 8 links and the palm (m);
    finger_done (4,) bool: the finger stopped before ``close_iters`` ran out.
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


def _sphere_groups(scene) -> tuple[np.ndarray, np.ndarray]:
    """Static one-hot ``(P, 8)`` link membership and ``(P, 4)`` palm-sector membership."""
    body = np.asarray(scene.sphere_body)
    caps = np.asarray(scene.capsule_body)
    link = (body[:, None] == caps[None, :]).astype(np.float32)
    sector = np.asarray(scene.palm_sector)
    palm = sector >= 0
    palm_groups = np.zeros((len(body), N_PALM_SLOTS), np.float32)
    palm_groups[np.nonzero(palm)[0], sector[palm]] = 1.0
    return link, palm_groups


def _group_min(values: jax.Array, groups: np.ndarray) -> jax.Array:
    """Min of ``values (P,)`` within each column of a one-hot ``(P, G)`` mask -> ``(G,)``."""
    return jnp.min(jnp.where(groups > 0, values[:, None], jnp.inf), axis=0)


def link_clearances(scene, pts: energy.HandPoints) -> jax.Array:
    """``(8,)`` clearance of each finger link: against object + obstacles, the other fingers'
    links, and (distal links) the palm. Negative means collision."""
    link, _ = _sphere_groups(scene)
    sd = jax.vmap(energy.collide_distance, in_axes=(None, 0))(scene, pts.sphere_pos)
    world = _group_min(sd - scene.sphere_radius, link)
    i, j = np.asarray(scene.capsule_pairs).T
    seg = jax.vmap(energy.segment_distance)(
        pts.capsule_a[i], pts.capsule_b[i], pts.capsule_a[j], pts.capsule_b[j]
    )
    gap = seg - scene.capsule_radius[i] - scene.capsule_radius[j]
    pair_onehot = np.zeros((len(i), N_LINK_SLOTS), np.float32)
    pair_onehot[np.arange(len(i)), i] = 1.0
    pair_onehot[np.arange(len(i)), j] = 1.0
    fingers = _group_min(gap, pair_onehot)
    distal = np.asarray(scene.distal_spheres)
    pd = energy.palm_distance(scene, pts.palm_pos, pts.palm_rot, pts.sphere_pos[distal])
    palm = _group_min(pd - scene.sphere_radius[distal], link[distal])
    return jnp.minimum(jnp.minimum(world, fingers), palm)


def approach(scene, wrist_pos, wrist_rot, q, params: AutograspParams):
    """Translate along the palm normal to first contact. Returns ``(wrist_pos, approached)``."""
    pts = energy.hand_points(scene, wrist_pos, wrist_rot, q)
    normal = wrist_rot[:, 2]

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
    t: jax.Array  # (4,) accepted closing time per finger
    hi: jax.Array  # (4,) bracket end (inf: marching)
    hit_prox: jax.Array  # (4,) bool: the proximal link collided at hi
    hit_dist: jax.Array  # (4,) bool
    p_stop: jax.Array  # (4,) time at which the proximal joint stopped (inf: moving)
    d_stop: jax.Array  # (4,)
    clear: jax.Array  # (4,) min clearance of the finger's moving links at t


def close(scene, wrist_pos, wrist_rot, q0, lower, upper, params: AutograspParams):
    """Close the flexion DOFs (see the module docstring). Returns ``(q, finger_done)``."""
    prox = np.asarray(hand_lib.PROXIMAL_FLEXION)
    dist = np.asarray(hand_lib.DISTAL_FLEXION)
    v_p = jnp.ones((4,), q0.dtype)
    v_d = params.distal_ratio * v_p
    qp0, qd0 = q0[prox], q0[dist]
    # Time each joint reaches its upper limit (a locked joint: 0).
    t_lim_p = jnp.maximum(upper[prox] - qp0, 0.0) / v_p
    t_lim_d = jnp.maximum(upper[dist] - qd0, 0.0) / jnp.maximum(v_d, 1e-9)
    # Largest speed of any link point per unit t: proximal lever + distal lever * ratio.
    g = scene.capsule_b[0::2, 0] + scene.capsule_b[1::2, 0] + scene.capsule_radius[0::2]
    lever = g + (scene.capsule_b[1::2, 0] + scene.capsule_radius[1::2]) * params.distal_ratio
    t_tol = params.gap_tol / lever

    def angles(t, p_stop, d_stop):
        tp = jnp.minimum(jnp.minimum(t, p_stop), t_lim_p)
        td = jnp.minimum(jnp.minimum(t, d_stop), t_lim_d)
        return q0.at[prox].set(qp0 + v_p * tp).at[dist].set(qd0 + v_d * td)

    def finished(s):
        return (s.t >= jnp.minimum(s.p_stop, t_lim_p)) & (s.t >= jnp.minimum(s.d_stop, t_lim_d))

    def evaluate(q):
        pts = energy.hand_points(scene, wrist_pos, wrist_rot, q)
        c = link_clearances(scene, pts)
        return c[0::2], c[1::2]  # (4,) proximal, (4,) distal

    def body(s: _CloseState, _):
        done = finished(s) | (s.t >= params.t_max)
        t_end = jnp.minimum(
            jnp.maximum(jnp.minimum(s.p_stop, t_lim_p), jnp.minimum(s.d_stop, t_lim_d)),
            params.t_max,
        )
        safe = jnp.maximum(s.clear, 0.0) / lever
        march = jnp.minimum(s.t + jnp.maximum(safe, params.march_step), t_end)
        bracket = jnp.isfinite(s.hi)
        cand = jnp.where(done, s.t, jnp.where(bracket, 0.5 * (s.t + s.hi), march))
        c_prox, c_dist = evaluate(angles(cand, s.p_stop, s.d_stop))
        prox_moves = s.t < jnp.minimum(s.p_stop, t_lim_p)
        dist_moves = prox_moves | (s.t < jnp.minimum(s.d_stop, t_lim_d))
        hit_p = prox_moves & (c_prox < 0)
        hit_d = dist_moves & (c_dist < 0)
        hit = (hit_p | hit_d) & ~done
        t = jnp.where(hit | done, s.t, cand)
        hi = jnp.where(hit, cand, s.hi)
        hit_prox = jnp.where(hit, hit_p, s.hit_prox)
        hit_dist = jnp.where(hit, hit_d, s.hit_dist)
        clear = jnp.where(
            hit | done,
            s.clear,
            jnp.minimum(
                jnp.where(prox_moves, c_prox, jnp.inf), jnp.where(dist_moves, c_dist, jnp.inf)
            ),
        )
        # Resolve a bracket that is short enough: stop the touching link's joints at t.
        resolve = jnp.isfinite(hi) & (hi - t <= t_tol)
        p_stop = jnp.where(resolve & (hit_prox | hit_dist), jnp.minimum(s.p_stop, t), s.p_stop)
        d_stop = jnp.where(resolve & hit_dist, jnp.minimum(s.d_stop, t), s.d_stop)
        hi = jnp.where(resolve, jnp.inf, hi)
        # Keep ``clear`` (the clearance at t of the links that were moving, a lower bound for
        # those still moving): resetting it to inf made the next march jump straight to t_end.
        return _CloseState(t, hi, hit_prox, hit_dist, p_stop, d_stop, clear), None

    inf = jnp.full((4,), jnp.inf, q0.dtype)
    zero = jnp.zeros((4,), q0.dtype)
    c_prox, c_dist = evaluate(q0)
    s0 = _CloseState(zero, inf, zero > 0, zero > 0, inf, inf, jnp.minimum(c_prox, c_dist))
    s, _ = jax.lax.scan(body, s0, None, length=params.close_iters)
    return angles(s.t, s.p_stop, s.d_stop), finished(s) | (s.t >= params.t_max)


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
      scene: :class:`atr_jax.scene.Scene`.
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
