"""GraspIt's hand-contact energy and the planner's legality test.

GraspIt's hand-contact energy and the planner's legality test (paper Sec. III-C/III-D;
../shared/spec/GRASPIT.md section 1).

For virtual contacts ``x_i`` with pad normals ``c_i`` and ``p_i = closest_object_point(x_i) -
x_i`` (millimetres)::

    E = mean_i [ |p_i| + 50 (1 - c_i . p_i / |p_i|) ]

A state is *legal* when (1) the hand's sphere union does not enter the object or any obstacle,
(2) no two finger links of different fingers overlap and no distal link enters the palm, and
(3) every joint is inside its limits. Illegal states get no energy (the annealer rejects them).

Kernels take ONE configuration (wrist pose + 24 joint angles); callers ``vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.model import distance, kinematics, sdf

MM = 1000.0  # GraspIt energies are in millimetre-based units.
ALIGN_WEIGHT = 50.0  # GraspIt's weight of the normal-alignment term.
LIMIT_TOL = 1e-5  # rad; float32 round-off allowance on joint limits.


class HandPoints(NamedTuple):
    """World-frame hand geometry of one configuration (see :func:`hand_points`)."""

    site_pos: jax.Array  # (S, 3)
    site_normal: jax.Array  # (S, 3)
    sphere_pos: jax.Array  # (P, 3)
    capsule_a: jax.Array  # (8, 3)
    capsule_b: jax.Array  # (8, 3)
    palm_pos: jax.Array  # (3,)
    palm_rot: jax.Array  # (3, 3)


def hand_points(scene, wrist_pos: jax.Array, wrist_rot: jax.Array, q: jax.Array) -> HandPoints:
    """World-frame geometry of the hand for one configuration.

    Args:
      scene: a :class:`atr_jax.model.scene.Scene`.
      wrist_pos: ``(3,)`` palm origin in the object frame (m).
      wrist_rot: ``(3, 3)`` palm orientation.
      q: ``(24,)`` joint angles (rad).

    Returns:
      sites ``(S, 3)`` and their pad normals ``(S, 3)``, sphere centres ``(P, 3)``, finger-link
      capsule end points ``(8, 3)`` x 2, and the palm pose.
    """
    xpos, xmat = kinematics.forward(scene.kin, wrist_pos, wrist_rot, q)
    site_pos, site_normal = kinematics.sites(scene.kin, xpos, xmat)
    spheres = kinematics.body_points(xpos, xmat, scene.sphere_body, scene.sphere_pos)
    cap_a = kinematics.body_points(xpos, xmat, scene.capsule_body, scene.capsule_a)
    cap_b = kinematics.body_points(xpos, xmat, scene.capsule_body, scene.capsule_b)
    return HandPoints(site_pos, site_normal, spheres, cap_a, cap_b, xpos[0], xmat[0])


def collide_distance(scene, p: jax.Array) -> jax.Array:
    """``()`` signed distance of ``p (3,)`` to the object and all its obstacles."""
    return jnp.minimum(
        distance.cell_distance(scene.collide_field, p), distance.plane_distance(scene.planes, p)
    )


def contact_terms(
    field, site_pos: jax.Array, site_normal: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Per-contact ``(|p_i|, alignment_i)`` in GraspIt units: mm and ``50 (1 - c.p/|p|)``."""
    d, n = jax.vmap(distance.grid_distance_and_normal, in_axes=(None, 0))(field, site_pos)
    return _terms(d, n, site_normal)


def _terms(d, n, site_normal):
    """GraspIt's per-contact terms from signed distances ``d`` and outward normals ``n``."""
    # p = closest - x = -d n, so p/|p| = -sign(d) n; at d = 0 the alignment term is 50.
    cos = -jnp.sign(d) * jnp.sum(site_normal * n, axis=-1)
    return jnp.abs(d) * MM, ALIGN_WEIGHT * (1.0 - cos)


def contact_energy(field, site_pos: jax.Array, site_normal: jax.Array) -> jax.Array:
    """GraspIt's hand-contacts energy ``()`` (mm-based units) of sites ``(S, 3)`` on a
    :class:`~atr_jax.model.distance.DistanceGrid` (the planner's fast field)."""
    dist, align = contact_terms(field, site_pos, site_normal)
    return jnp.mean(dist + align)


def exact_contact_energy(field, site_pos: jax.Array, site_normal: jax.Array) -> jax.Array:
    """The same energy on an exact :mod:`atr_jax.model.sdf` field (used to re-score planned grasps)."""
    d, n = jax.vmap(sdf.distance_and_normal, in_axes=(None, 0))(field, site_pos)
    dist, align = _terms(d, n, site_normal)
    return jnp.mean(dist + align)


def segment_distance(p1, q1, p2, q2) -> jax.Array:
    """Distance between segments ``p1q1`` and ``p2q2`` (each ``(3,)``); Ericson 5.1.9,
    branch-free (clamps instead of cases)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = jnp.dot(d1, d1), jnp.dot(d2, d2)
    f, c, b = jnp.dot(d2, r), jnp.dot(d1, r), jnp.dot(d1, d2)
    denom = a * e - b * b
    s = jnp.where(
        denom > 1e-12 * a * e, jnp.clip((b * f - c * e) / jnp.maximum(denom, 1e-30), 0, 1), 0.0
    )
    t = (b * s + f) / jnp.maximum(e, 1e-30)
    s = jnp.where(t < 0, jnp.clip(-c / jnp.maximum(a, 1e-30), 0, 1), s)
    s = jnp.where(t > 1, jnp.clip((b - c) / jnp.maximum(a, 1e-30), 0, 1), s)
    t = jnp.clip(t, 0, 1)
    return jnp.linalg.norm(p1 + d1 * s - (p2 + d2 * t))


def palm_distance(scene, palm_pos, palm_rot, points) -> jax.Array:
    """Signed distance ``(P,)`` of points to the palm (a cylinder of the palm's circumradius,
    a conservative stand-in for the polygonal prism)."""
    local = kinematics.matmul(points - palm_pos[None, :], palm_rot)
    half = 0.5 * scene.palm_thickness
    dr = jnp.linalg.norm(local[:, :2], axis=-1) - scene.palm_radius
    dz = jnp.abs(local[:, 2] + half) - half
    outside = jnp.sqrt(jnp.maximum(dr, 0) ** 2 + jnp.maximum(dz, 0) ** 2)
    return outside + jnp.minimum(jnp.maximum(dr, dz), 0.0)


class Legality(NamedTuple):
    """The three legality tests of one configuration and the overall ``legal``."""

    penetration: jax.Array  # () bool: no sphere inside the object or an obstacle
    self_collision: jax.Array  # () bool: no finger-finger / distal-palm overlap
    limits: jax.Array  # () bool: joints inside their limits

    @property
    def legal(self) -> jax.Array:
        return self.penetration & self.self_collision & self.limits


class Gaps(NamedTuple):
    """Clearances (m) of the legality tests of one configuration: each entry is a distance minus
    the distance it must reach, so a state passes the geometric tests when every gap is >= 0."""

    sphere: jax.Array  # (P,) sphere centre to object/obstacles minus the sphere's radius
    capsule: jax.Array  # (K,) finger-finger capsule pairs: axis distance minus both radii
    palm: jax.Array  # (D,) distal spheres to the palm minus their radii


def legality_gaps(scene, points: HandPoints) -> Gaps:
    """The :class:`Gaps` of one configuration (the geometric half of :func:`legality`)."""
    sd = jax.vmap(collide_distance, in_axes=(None, 0))(scene, points.sphere_pos)
    i, j = np.asarray(scene.capsule_pairs, np.int64).reshape(-1, 2).T
    seg = jax.vmap(segment_distance)(
        points.capsule_a[i], points.capsule_b[i], points.capsule_a[j], points.capsule_b[j]
    )
    distal = np.asarray(scene.distal_spheres, np.int64)
    pd = palm_distance(scene, points.palm_pos, points.palm_rot, points.sphere_pos[distal])
    return Gaps(
        sphere=sd - scene.sphere_radius,
        capsule=seg - (scene.capsule_radius[i] + scene.capsule_radius[j]),
        palm=pd - jnp.asarray(scene.sphere_radius)[distal],
    )


def legality(scene, points: HandPoints, q, lower, upper) -> Legality:
    """Legality of one configuration (see the module docstring)."""
    gaps = legality_gaps(scene, points)
    limits_ok = jnp.all((q >= lower - LIMIT_TOL) & (q <= upper + LIMIT_TOL))
    return Legality(
        jnp.all(gaps.sphere >= 0), jnp.all(gaps.capsule >= 0) & jnp.all(gaps.palm >= 0), limits_ok
    )


def energy_and_legality(scene, wrist_pos, wrist_rot, q, lower, upper):
    """``(energy (), legal () bool)`` for one configuration: the planner's objective."""
    pts = hand_points(scene, wrist_pos, wrist_rot, q)
    energy = contact_energy(scene.field, pts.site_pos, pts.site_normal)
    legal = legality(scene, pts, q, lower, upper).legal
    return energy, legal & jnp.isfinite(energy)
