"""Gradient refinement of planned preshapes: Adam (optax) on GraspIt's contact energy.

GraspIt's contact energy (:mod:`atr_jax.planning.energy`) is a smooth function of the wrist pose and
the joint angles almost everywhere (distances and normals of a trilinear distance grid,
forward kinematics), so besides annealing a planner can follow its gradient, as DexGraspNet
does after its annealing stage. This module does that for ONE configuration at a time
(callers ``vmap``; :mod:`atr_jax.planning.planner` adds the chain axis):

* :func:`objective` is the contact energy plus a smooth penalty on the legality tests'
  clearances (:func:`atr_jax.planning.energy.legality_gaps`: spheres in the object or an obstacle,
  finger links overlapping, distal links in the palm), ``PENALTY_WEIGHT * relu(MARGIN - gap)^2``
  per test in millimetres; joint limits are not penalised but enforced by projection.
* :func:`descend` runs ``n_steps`` Adam steps (a cosine-decayed learning rate) in one
  ``lax.scan``, projecting every iterate onto the configuration's limits (clipping) and
  holding locked variables (zero-width limits, demoted DOFs) at their start values exactly.
  It keeps the lowest-energy *legal* iterate (the penalty leaves iterates a little illegal
  near contact; the best legal one on the way is the answer).
* :func:`refine` re-checks that iterate with the planner's own energy function (the exact
  legality test) and keeps the start where the result is illegal or not lower: it never
  returns an illegal state or a higher energy than it was given.
* :func:`multistart` is the gradient planner on its own: restarts from random legal states
  (:func:`atr_jax.planning.anneal.init` with ``"random_legal"``), each refined, the best kept.

Step sizes are in radians (rotations and joints); translations move ``LENGTH_SCALE`` metres
per radian of step. Every gradient step costs one energy-and-gradient evaluation and counts
as one step of a chain's budget (:class:`atr_jax.planning.planner.PlanSettings`).

Example::

    fn = jax.tree_util.Partial(objective, scene, lower, upper)
    x, e, at = refine(energy_fn, fn, x0, e0, space, RefineSettings(n_steps=100), 15.0)
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from atr_jax.planning import anneal, energy

LENGTH_SCALE = 0.1  # m of translation per radian of step
PENALTY_WEIGHT = 10.0  # energy units per mm^2 of violated clearance
MARGIN = 2e-4  # m: the penalty keeps clearances this far above zero
OPTIMIZERS = ("adam",)


@dataclasses.dataclass(frozen=True)
class RefineSettings:
    """Static settings of the gradient refinement (hashable; validated on creation).

    Attributes:
      n_steps: gradient steps per descent (each one energy-and-gradient evaluation).
      learning_rate: Adam's initial step, radians (translations: times ``LENGTH_SCALE`` m);
        it decays to zero along a cosine over the descent.
      optimizer: ``"adam"`` (:func:`optax.adam`).
    """

    n_steps: int = 100
    learning_rate: float = 0.01
    optimizer: str = "adam"

    def __post_init__(self):
        lr = self.learning_rate
        checks = (
            (
                "n_steps",
                isinstance(self.n_steps, int)
                and not isinstance(self.n_steps, bool)
                and self.n_steps >= 1,
                "an int >= 1",
            ),
            (
                "learning_rate",
                isinstance(lr, int | float)
                and not isinstance(lr, bool)
                and math.isfinite(lr)
                and 0 < lr <= 1,
                "a number in (0, 1]",
            ),
            ("optimizer", self.optimizer in OPTIMIZERS, f"one of {OPTIMIZERS}"),
        )
        for name, ok, want in checks:
            if not ok:
                raise ValueError(
                    f"RefineSettings.{name}: must be {want}, got {getattr(self, name)!r}"
                )


def penalty(gaps: energy.Gaps) -> jax.Array:
    """``()`` smooth penalty of violated clearances: ``PENALTY_WEIGHT * sum relu(MARGIN -
    gap)^2`` over every test, gaps in mm."""
    total = jnp.zeros((), jnp.result_type(gaps.sphere))
    for g in gaps:
        v = jnp.maximum((MARGIN - g) * energy.MM, 0.0)
        total = total + jnp.sum(v * v)
    return PENALTY_WEIGHT * total


def objective(scene, lower, upper, x):
    """``(energy + penalty, (energy, legal))`` of one configuration ``x (6 + n_dof,)`` (the
    translation relative to the object's centre of mass, as
    :func:`atr_jax.grasp.evaluate.state_energy`): the function :func:`descend` differentiates."""
    pos, rot = anneal.wrist_pose(x)
    q = anneal.joints(x)
    pts = energy.hand_points(scene, pos + scene.com, rot, q)
    e = energy.contact_energy(scene.field, pts.site_pos, pts.site_normal)
    gaps = energy.legality_gaps(scene, pts)
    limits = jnp.all((q >= lower - energy.LIMIT_TOL) & (q <= upper + energy.LIMIT_TOL))
    legal = (
        jnp.all(gaps.sphere >= 0)
        & jnp.all(gaps.capsule >= 0)
        & jnp.all(gaps.palm >= 0)
        & limits
        & jnp.isfinite(e)
    )
    return e + penalty(gaps), (e, legal)


def objective_fn(scene, lower, upper) -> jax.tree_util.Partial:
    """:func:`objective` of a scene and limits as a :class:`jax.tree_util.Partial` (its arrays
    traced, as :func:`atr_jax.grasp.evaluate.energy_fn`)."""
    return jax.tree_util.Partial(objective, scene, lower, upper)


def step_scale(x: jax.Array) -> jax.Array:
    """``(n,)`` metres or radians per unit of step: ``LENGTH_SCALE`` for the translation, 1
    for the rotation variables and the joints."""
    n = x.shape[-1]
    return jnp.where(jnp.arange(n) < 3, LENGTH_SCALE, 1.0).astype(x.dtype)


class Descent(NamedTuple):
    """Outcome of :func:`descend` for one start: the lowest-energy legal iterate ``best_x
    (n,)`` and its energy ``best_energy`` (+inf where none was legal), and ``steps_to_threshold``:
    the step (1-based) whose iterate first had an energy below the threshold and was legal
    (-1 where none did)."""

    best_x: jax.Array
    best_energy: jax.Array
    steps_to_threshold: jax.Array


def _optimizer(settings: RefineSettings):
    schedule = optax.cosine_decay_schedule(settings.learning_rate, settings.n_steps)
    return optax.adam(schedule)


def descend(
    objective_fn, x0: jax.Array, lo: jax.Array, hi: jax.Array, settings: RefineSettings, threshold
) -> Descent:
    """``settings.n_steps`` projected Adam steps on ``objective_fn`` from the configuration
    ``x0 (n,)`` within ``[lo, hi]`` (variables with ``lo == hi`` stay at ``x0`` exactly).

    Step ``t`` evaluates the iterate ``x_t`` (``x_0 = x0``) and its gradient, keeps it if it is
    legal and lower than the best so far, and moves to ``x_{t+1} = clip(x_t + scale * u_t)``
    on the free variables (``u_t``: Adam's update of the gradient in scaled variables)."""
    free = hi > lo
    scale = step_scale(x0)
    opt = _optimizer(settings)
    grad_fn = jax.value_and_grad(lambda x: objective_fn(x), has_aux=True)
    threshold = jnp.asarray(threshold, x0.dtype)

    def body(carry, t):
        x, opt_state, best_x, best_e, reached = carry
        (_, (e, legal)), g = grad_fn(x)
        g = jnp.where(free & jnp.isfinite(g), g * scale, 0.0)  # the gradient in scaled units
        better = legal & (e < best_e)
        best_x = jnp.where(better, x, best_x)
        best_e = jnp.where(better, e, best_e)
        reached = jnp.where((reached < 0) & better & (e < threshold), t + 1, reached)
        u, opt_state = opt.update(g, opt_state, x)
        x = jnp.where(free, jnp.clip(x + scale * u, lo, hi), x)
        return (x, opt_state, best_x, best_e, reached), None

    inf = jnp.full((), jnp.inf, x0.dtype)
    carry = (x0, opt.init(x0), x0, inf, jnp.full((), -1, jnp.int32))
    (_, _, best_x, best_e, reached), _ = jax.lax.scan(
        body, carry, jnp.arange(settings.n_steps, dtype=jnp.int32)
    )
    return Descent(best_x, best_e, reached)


def refine(
    energy_fn,
    objective_fn,
    x0: jax.Array,
    e0: jax.Array,
    space: anneal.SearchSpace,
    settings: RefineSettings,
    threshold,
) -> Descent:
    """Refine ONE configuration ``x0 (n,)`` of energy ``e0`` (+inf: no legal state) by
    :func:`descend` within the configuration limits of ``space``, then re-check the result
    with ``energy_fn`` (``x -> (energy, legal)``, the planner's legality test).

    Returns a :class:`Descent`: the refined configuration and its energy where it is legal
    and lower than ``e0``, else ``x0`` and ``e0`` unchanged (``steps_to_threshold`` counts the
    refinement's steps; -1 where the refinement did not bring the energy below the
    threshold)."""
    d = descend(objective_fn, x0, space.clamp_lower, space.clamp_upper, settings, threshold)
    e_new, legal = energy_fn(d.best_x)
    e_new = jnp.asarray(e_new, jnp.float32)
    better = jnp.asarray(legal, bool) & jnp.isfinite(e_new) & (e_new < e0)
    return Descent(
        best_x=jnp.where(better, d.best_x, x0),
        best_energy=jnp.where(better, e_new, e0),
        steps_to_threshold=jnp.where(better, d.steps_to_threshold, -1),
    )


def n_restarts(n_steps: int, settings: RefineSettings) -> int:
    """Restarts of :func:`multistart` on a budget of ``n_steps`` gradient steps (at least 1)."""
    return max(1, n_steps // settings.n_steps)


def multistart(
    key: jax.Array,
    energy_fn,
    objective_fn,
    space: anneal.SearchSpace,
    n_steps: int,
    settings: RefineSettings,
    threshold,
) -> tuple[Descent, jax.Array]:
    """The gradient planner for ONE chain: :func:`n_restarts` descents of ``settings.n_steps``
    steps, each from its own random legal state (``anneal.init(fold_in(key, r), ...,
    "random_legal")``: the first legal of :data:`atr_jax.planning.anneal.N_INIT_DRAWS` uniform draws),
    each re-checked by :func:`refine`; the lowest energy is kept.

    Returns ``(Descent, n_evaluations)``: ``steps_to_threshold`` is the chain's step (1-based,
    over all its descents) at which its best energy first fell below ``threshold`` (-1:
    never); ``n_evaluations`` counts every energy evaluation (the descents' steps, each one's
    re-check, and the start draws)."""
    r_count = n_restarts(n_steps, settings)
    params = anneal.AnnealParams()
    n = space.lower.shape[-1]
    threshold = jnp.asarray(threshold, jnp.float32)

    def body(carry, r):
        best_x, best_e, reached = carry
        start = anneal.init(jax.random.fold_in(key, r), space, params, "random_legal", energy_fn)
        x0 = space.configuration(start.x)
        d = refine(energy_fn, objective_fn, x0, jnp.inf, space, settings, threshold)
        better = d.best_energy < best_e
        at = r * settings.n_steps + d.steps_to_threshold
        reached = jnp.where((reached < 0) & (d.steps_to_threshold >= 0), at, reached)
        return (
            jnp.where(better, d.best_x, best_x),
            jnp.where(better, d.best_energy, best_e),
            reached,
        ), None

    carry = (
        jnp.zeros((n,), jnp.float32),
        jnp.full((), jnp.inf, jnp.float32),
        jnp.full((), -1, jnp.int32),
    )
    (best_x, best_e, reached), _ = jax.lax.scan(body, carry, jnp.arange(r_count))
    best_x = jnp.where(jnp.isfinite(best_e), best_x, space.configuration(space.default))
    n_eval = r_count * (settings.n_steps + 1 + anneal.N_INIT_DRAWS)
    return Descent(best_x, best_e, reached), jnp.asarray(n_eval, jnp.int32)


__all__ = [
    "LENGTH_SCALE",
    "MARGIN",
    "PENALTY_WEIGHT",
    "Descent",
    "RefineSettings",
    "descend",
    "multistart",
    "n_restarts",
    "objective",
    "objective_fn",
    "penalty",
    "refine",
    "step_scale",
]
