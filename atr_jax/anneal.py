"""GraspIt's simulated-annealing grasp planner as a vectorised JAX kernel (GRASPIT.md Sec. 2).

Ingber's "very fast simulated re-annealing" exactly as GraspIt's ``SimAnn`` runs it, for
thousands of independent chains at once:

* state: wrist pose in GraspIt's axis-angle space relative to the object frame
  ``(Tx, Ty, Tz, theta, phi, alpha)`` followed by the 24 joint angles (:func:`search_space`);
* cooling ``T(c, d, k) = T0 exp(-c k^(1/d))`` with a per-chain counter ``k`` that starts at
  ``K0`` and advances only on iterations that found a legal neighbour;
* Ingber neighbour on every free variable at once, out-of-limit values redrawn (circular
  variables wrap), up to ``n_tries`` (11) neighbours per iteration until one is legal;
* Metropolis acceptance on ``ERR_ADJ``-scaled energies, in log space;
* GraspIt's budget: a chain runs until its counter has advanced ``n_steps`` times, i.e. until
  ``n_steps`` *legal* iterations (a failed iteration, all tries illegal, does not count), or
  until it has drawn ``max_draws`` neighbours (default ``n_tries * n_steps``, the most that
  ``n_steps`` iterations can draw), so a chain stuck in illegal space still ends.

The energy is generic: ``energy_fn(x) -> (energy (), legal () bool)`` for ONE state ``x (n,)``.
A non-finite energy counts as illegal, so it is never accepted and never becomes best.

API (pure, key first): :func:`init`, :func:`step`, :func:`run` act on ONE chain; :func:`plan`
adds the chain axis in one place (``jax.vmap`` with explicit ``in_axes``), in chunks of
``chunk_size`` chains, optionally sharded over a device mesh. Per-chain keys are made by
``plan`` before chunking, so a chain's result depends only on its key.

Example::

    space = search_space(paper_hand())
    res = plan(jax.random.key(0), energy_fn, space, n_chains=1024, n_steps=graspit_steps())
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.hand import N_DOF, HandDesign

N_POSE = 6
N_STATE = N_POSE + N_DOF  # 30
POSE_NAMES: tuple[str, ...] = ("Tx", "Ty", "Tz", "theta", "phi", "alpha")
INIT_MODES = ("default", "random", "random_legal")
N_INIT_DRAWS = 32  # candidates drawn by init="random_legal"
TRIES_MODES = ("async", "lazy", "batched")


def _f32(x) -> jax.Array:
    return jnp.asarray(x, dtype=jnp.float32)


# ----------------------------------------------------------------------------- state space


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """GraspIt ``SearchVariable`` table, all ``(n,)`` arrays (``n = 30`` for the paper hand).

    Attributes:
      lower, upper: variable limits; ``lower == upper`` means locked (never perturbed).
      max_jump: GraspIt ``maxJump``: a neighbour moves a variable by ``y * max_jump``, |y| <= 1.
      circular: bool; circular variables wrap around instead of being redrawn.
      default: GraspIt's initial value of every variable.
    """

    lower: jax.Array
    upper: jax.Array
    max_jump: jax.Array
    circular: jax.Array
    default: jax.Array

    @property
    def free(self) -> jax.Array:
        """``(n,)`` bool: variables that the neighbour function perturbs."""
        return self.upper > self.lower

    def replace(self, **changes) -> SearchSpace:
        return dataclasses.replace(self, **changes)

    def validate(self) -> SearchSpace:
        """Check shapes and values eagerly (outside jit); raise ``ValueError`` naming the field."""
        lo = np.asarray(self.lower, np.float64)
        n = lo.shape[0] if lo.ndim == 1 else -1
        for field in ("lower", "upper", "max_jump", "circular", "default"):
            value = np.asarray(getattr(self, field), np.float64)
            if value.ndim != 1 or value.shape[0] != n:
                raise ValueError(f"SearchSpace.{field}: expected shape ({n},), got {value.shape}")
            bad = ~np.isfinite(value)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"SearchSpace.{field}[{i}]: not finite ({value[i]})")
        hi, mj, x0 = (
            np.asarray(getattr(self, f), np.float64) for f in ("upper", "max_jump", "default")
        )
        for i in range(n):
            if lo[i] > hi[i]:
                raise ValueError(
                    f"SearchSpace.lower[{i}]: {lo[i]} > upper {hi[i]} (inverted limits)"
                )
            if not lo[i] <= x0[i] <= hi[i]:
                raise ValueError(f"SearchSpace.default[{i}]: {x0[i]} outside [{lo[i]}, {hi[i]}]")
            if mj[i] < 0 or (hi[i] > lo[i] and mj[i] == 0):
                raise ValueError(
                    f"SearchSpace.max_jump[{i}]: {mj[i]} must be > 0 for a free variable"
                )
        return self


def search_space(design: HandDesign, translation_scale: float = 1.0) -> SearchSpace:
    """GraspIt's axis-angle state space for a hand design (GRASPIT.md Sec. 2, "State space").

    Wrist pose (metres, radians), then one variable per DOF:
    Tx, Ty in (-0.25, 0.25), default 0, maxJump 0.15; Tz in (-0.25, 0.35), default 0.35,
    maxJump 0.15; theta in (0, pi), default 0, maxJump pi/5; phi in (-pi, pi) circular,
    default 0, maxJump pi/2; alpha in (0, pi), default pi/2, maxJump pi/2. Joints: the design's
    limits, default = lower limit, maxJump = half the range (0 for a locked DOF).

    Args:
      design: joint limits (24,).
      translation_scale: multiplies the translation limits, defaults and jumps (GraspIt's
        mm ranges are for human-scale objects; 1.0 = GraspIt's 250/350/150 mm).

    Returns:
      a validated :class:`SearchSpace` with ``n = 30`` float32 variables.
    """
    s = float(translation_scale)
    pi = math.pi
    pose_lo = [-0.25 * s, -0.25 * s, -0.25 * s, 0.0, -pi, 0.0]
    pose_hi = [0.25 * s, 0.25 * s, 0.35 * s, pi, pi, pi]
    pose_mj = [0.15 * s, 0.15 * s, 0.15 * s, pi / 5, pi / 2, pi / 2]
    pose_x0 = [0.0, 0.0, 0.35 * s, 0.0, 0.0, pi / 2]
    lo_j = _f32(design.lower)
    hi_j = jnp.maximum(_f32(design.upper), lo_j)  # a locked DOF: upper == lower
    space = SearchSpace(
        lower=jnp.concatenate([_f32(pose_lo), lo_j]),
        upper=jnp.concatenate([_f32(pose_hi), hi_j]),
        max_jump=jnp.concatenate([_f32(pose_mj), 0.5 * (hi_j - lo_j)]),
        circular=jnp.concatenate(
            [jnp.asarray([False, False, False, False, True, False]), jnp.zeros(N_DOF, bool)]
        ),
        default=jnp.concatenate([_f32(pose_x0), lo_j]),
    )
    return space.validate()


def axis_angle_matrix(theta: jax.Array, phi: jax.Array, alpha: jax.Array) -> jax.Array:
    """Rotation (3, 3) by ``alpha`` about ``(sin th cos ph, sin th sin ph, cos th)`` (Rodrigues)."""
    st = jnp.sin(theta)
    axis = jnp.stack([st * jnp.cos(phi), st * jnp.sin(phi), jnp.cos(theta)])
    zero = jnp.zeros_like(theta)
    k = jnp.stack(
        [
            jnp.stack([zero, -axis[2], axis[1]]),
            jnp.stack([axis[2], zero, -axis[0]]),
            jnp.stack([-axis[1], axis[0], zero]),
        ]
    )
    eye = jnp.eye(3, dtype=k.dtype)
    return (
        eye
        + jnp.sin(alpha) * k
        + (1.0 - jnp.cos(alpha)) * jnp.matmul(k, k, precision=jax.lax.Precision.HIGHEST)
    )


def wrist_pose(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Wrist pose of a state ``x (30,)`` in the object frame: ``(pos (3,), rot (3, 3))``."""
    return x[:3], axis_angle_matrix(x[3], x[4], x[5])


def joints(x: jax.Array) -> jax.Array:
    """Joint angles of a state ``x (30,)``: ``(24,)``."""
    return x[N_POSE:]


# ----------------------------------------------------------------------------- schedule


def _param(value, dtype=jnp.float32):
    return dataclasses.field(default_factory=lambda: jnp.asarray(value, dtype))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AnnealParams:
    """GraspIt's ``ANNEAL_DEFAULT`` parameters, scalar ``jax.Array`` leaves (vmappable = sweepable).

    Attributes:
      t0: initial temperature T0 (1e6).
      k0: initial step counter K0 (30000, int32).
      y_c, y_dims: neighbour cooling constants YC (7), YDIMS (8).
      h_c, h_dims: acceptance cooling constants HC (7), HDIMS (8).
      nbr_adj: NBR_ADJ (1), multiplies the neighbour temperature.
      err_adj: ERR_ADJ (1e-6), scales energies before the Metropolis test.
    """

    t0: jax.Array = _param(1e6)
    k0: jax.Array = _param(30000, jnp.int32)
    y_c: jax.Array = _param(7.0)
    y_dims: jax.Array = _param(8.0)
    h_c: jax.Array = _param(7.0)
    h_dims: jax.Array = _param(8.0)
    nbr_adj: jax.Array = _param(1.0)
    err_adj: jax.Array = _param(1e-6)

    def replace(self, **changes) -> AnnealParams:
        return dataclasses.replace(self, **changes)


def log_cooling(t0: jax.Array, c: jax.Array, d: jax.Array, k: jax.Array) -> jax.Array:
    """``log T(c, d, k) = log T0 - c k^(1/d)`` (log space: T reaches 1e-12 and below)."""
    kf = jnp.asarray(k, jnp.float32)  # exact up to 2^24 steps
    return jnp.log(t0) - c * kf ** (1.0 / d)


def log_temperatures(params: AnnealParams, k: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(log Ty, log Th)`` at step counter ``k``: neighbour (times NBR_ADJ) and acceptance."""
    log_ty = log_cooling(params.t0, params.y_c, params.y_dims, k) + jnp.log(params.nbr_adj)
    log_th = log_cooling(params.t0, params.h_c, params.h_dims, k)
    return log_ty, log_th


def graspit_steps(max_steps: int = 125_000, reading: str = "graspit", k0: int = 30_000) -> int:
    """Real iterations for a GraspIt "max steps" setting.

    GraspIt's planner counts steps from K0, so under ``reading="graspit"`` (the default, used by
    the paper preset) ``max_steps = 125_000`` means ``125_000 - 30_000 = 95_000`` iterations;
    ``reading="iterations"`` takes ``max_steps`` literally.
    """
    if reading == "graspit":
        if max_steps <= k0:
            raise ValueError(f"graspit_steps: max_steps={max_steps} must exceed K0={k0}")
        return int(max_steps - k0)
    if reading == "iterations":
        return int(max_steps)
    raise ValueError(f"graspit_steps: reading must be 'graspit' or 'iterations', got {reading!r}")


# ----------------------------------------------------------------------------- neighbour


def _ingber_s(y: jax.Array, log_t: jax.Array, log_l: jax.Array) -> jax.Array:
    """Inverse of the Ingber map: ``s = sign(y) log(1 + |y|/T) / log(1 + 1/T)`` in [-1, 1]."""
    return jnp.sign(y) * jnp.log1p(jnp.abs(y) * jnp.exp(-log_t)) / log_l


def ingber_y(s: jax.Array, log_t: jax.Array) -> jax.Array:
    """Ingber's map ``y = sign(s) T ((1 + 1/T)^|s| - 1)`` of ``s = 2u - 1`` in [-1, 1].

    Computed as ``T expm1(|s| log1p(1/T))`` with ``log1p(1/T) = softplus(-log T)``: stable for
    the T ~ 1e-5 .. 1e-12 of GraspIt's schedule, where ``(1 + 1/T)^s`` in float32 would lose
    all digits of small steps. ``P(Y <= y) = 1/2 + sign(y)/2 log(1 + |y|/T) / log(1 + 1/T)``.
    """
    log_l = jax.nn.softplus(-log_t)
    return jnp.sign(s) * jnp.exp(log_t) * jnp.expm1(jnp.abs(s) * log_l)


def neighbour(key: jax.Array, x: jax.Array, space: SearchSpace, log_ty: jax.Array) -> jax.Array:
    """Ingber neighbour of one state ``x (n,)``: every free variable moves at once.

    GraspIt redraws an out-of-limit value (up to 100 times, then keeps it as is) and wraps a
    circular one. Redrawing until in limits samples ``y`` from its distribution truncated to
    ``[(lo - v)/maxJump, (hi - v)/maxJump]``; we sample that truncated law directly by inverse
    CDF (one uniform per variable, no loop). This equals GraspIt's law except for its
    100-failures event, which cannot happen in practice: with ``maxJump <= range / 2`` the
    allowed interval always holds probability >= 1/2, so P(100 failures) <= 2^-100. A final
    clip guards float rounding, so an out-of-limit value never appears. Locked variables stay
    at ``lower``.
    """
    u = jax.random.uniform(key, x.shape, dtype=jnp.float32)
    lo, hi = space.lower, space.upper
    free, circ = space.free, space.circular
    mj = jnp.where(free, space.max_jump, 1.0)  # 1.0 avoids 0/0 on locked DOFs (masked below)
    log_l = jax.nn.softplus(-log_ty)
    # allowed s-interval: all of [-1, 1] for circular variables, else the in-limits part.
    a = jnp.clip((lo - x) / mj, -1.0, 0.0)
    b = jnp.clip((hi - x) / mj, 0.0, 1.0)
    s_lo = jnp.where(circ, -1.0, _ingber_s(a, log_ty, log_l))
    s_hi = jnp.where(circ, 1.0, _ingber_s(b, log_ty, log_l))
    s = s_lo + u * (s_hi - s_lo)
    v = x + ingber_y(s, log_ty) * mj
    period = hi - lo
    v_wrapped = lo + jnp.mod(v - lo, jnp.where(circ, period, 1.0))
    v = jnp.clip(jnp.where(circ, v_wrapped, v), lo, hi)
    return jnp.where(free, v, lo)


def initial_state(key: jax.Array, space: SearchSpace, init: str = "default") -> jax.Array:
    """Initial state ``(n,)``: GraspIt's ``default`` values, or ``random`` uniform in limits.

    ``"default"`` is GraspIt's behaviour (and this module's default); ``"random"`` spreads
    thousands of parallel chains over the space. Locked variables are at ``lower`` either way.
    """
    if init == "default":
        return jnp.where(space.free, space.default, space.lower)
    if init == "random":
        u = jax.random.uniform(key, space.lower.shape, dtype=jnp.float32)
        x = space.lower + u * (space.upper - space.lower)
        return jnp.where(space.free, jnp.clip(x, space.lower, space.upper), space.lower)
    raise ValueError(f"init must be one of {INIT_MODES}, got {init!r}")


# ----------------------------------------------------------------------------- one chain


class AnnealState(NamedTuple):
    """State of ONE chain (add a leading chain axis under vmap).

    Attributes:
      x: current state (n,); energy: its energy (+inf before the first accepted neighbour,
        GraspIt uses 1e8; both make the first legal neighbour always accepted).
      k: GraspIt step counter (int32), K0 + number of legal iterations.
      best_x, best_energy: lowest-energy accepted state (+inf if none).
      n_legal, n_accept: iterations that found a legal neighbour / accepted it.
      step: iterations run (legal or not).
      steps_to_threshold: the legal iteration (``n_legal``, 1-based) after which best_energy
        first fell below ``threshold``; -1 while it has not.
      n_draws: neighbours drawn over the iterations: per iteration, tries up to and including
        the first legal one (``n_tries`` if none). The same in every ``tries`` mode; it is the
        chain's energy evaluations in ``"lazy"`` and in ``"async"`` with one try per turn, and
        then also its loop turns (the initial state's evaluations are not counted).
    """

    x: jax.Array
    energy: jax.Array
    k: jax.Array
    best_x: jax.Array
    best_energy: jax.Array
    n_legal: jax.Array
    n_accept: jax.Array
    step: jax.Array
    steps_to_threshold: jax.Array
    n_draws: jax.Array


def init(
    key: jax.Array, space: SearchSpace, params: AnnealParams, init: str = "default", energy_fn=None
):
    """Initial :class:`AnnealState` of one chain. ``init`` is static.

    ``"random_legal"`` draws :data:`N_INIT_DRAWS` uniform states and starts from the first legal
    one (GraspIt's default state if none is): a chain started inside the object would otherwise
    stay stuck, its tiny low-temperature neighbours all illegal, and under ``vmap`` one stuck
    chain makes every iteration of its chunk run all ``n_tries`` evaluations.
    """
    if init == "random_legal":
        if energy_fn is None:
            raise ValueError("init='random_legal' needs energy_fn")
        cands = jax.vmap(lambda j: initial_state(jax.random.fold_in(key, j), space, "random"))(
            jnp.arange(N_INIT_DRAWS)
        )
        _, legal = jax.vmap(lambda c: _evaluate(energy_fn, c))(cands)
        first = jnp.argmax(legal)
        x = jnp.where(jnp.any(legal), cands[first], initial_state(key, space, "default"))
    else:
        x = initial_state(key, space, init)
    inf = jnp.full((), jnp.inf, jnp.float32)
    zero = jnp.zeros((), jnp.int32)
    return AnnealState(
        x=x,
        energy=inf,
        k=jnp.asarray(params.k0, jnp.int32),
        best_x=x,
        best_energy=inf,
        n_legal=zero,
        n_accept=zero,
        step=zero,
        steps_to_threshold=zero - 1,
        n_draws=zero,
    )


def _evaluate(energy_fn, x):
    energy, legal = energy_fn(x)
    energy = jnp.asarray(energy, jnp.float32)
    # a non-finite energy is treated as illegal: never accepted, never best.
    return energy, jnp.asarray(legal, bool) & jnp.isfinite(energy)


def _legal_neighbour(key, x, energy_fn, space, log_ty, n_tries: int, tries: str):
    """First legal of up to ``n_tries`` neighbours: ``(found, x_new, e_new, draws)``.

    Try ``j`` always uses ``fold_in(key, j)``, so both modes give identical results.
    ``"lazy"`` evaluates neighbours one at a time in a bounded while_loop (under vmap it runs
    as many rounds as the chunk's slowest chain); ``"batched"`` evaluates all ``n_tries`` at once.
    """
    if tries == "batched":
        xs = jax.vmap(lambda j: neighbour(jax.random.fold_in(key, j), x, space, log_ty))(
            jnp.arange(n_tries)
        )
        es, ok = jax.vmap(functools.partial(_evaluate, energy_fn))(xs)
        first = jnp.argmax(ok)
        draws = jnp.where(ok[first], first + 1, n_tries).astype(jnp.int32)
        return ok[first], xs[first], jnp.where(ok[first], es[first], 0.0), draws
    if tries != "lazy":
        raise ValueError(f"tries must be one of {TRIES_MODES}, got {tries!r}")

    def cond(carry):
        j, found, _, _ = carry
        return (~found) & (j < n_tries)

    def body(carry):
        j, _, _, _ = carry
        x_try = neighbour(jax.random.fold_in(key, j), x, space, log_ty)
        e_try, ok = _evaluate(energy_fn, x_try)
        return j + 1, ok, x_try, jnp.where(ok, e_try, 0.0)

    carry0 = (jnp.zeros((), jnp.int32), jnp.zeros((), bool), x, jnp.zeros((), jnp.float32))
    draws, found, x_new, e_new = jax.lax.while_loop(cond, body, carry0)
    return found, x_new, e_new, draws


def step(
    key: jax.Array,
    state: AnnealState,
    energy_fn,
    space: SearchSpace,
    params: AnnealParams,
    threshold: jax.Array,
    n_tries: int = 11,
    tries: str = "lazy",
) -> AnnealState:
    """One GraspIt ``SimAnn::iterate`` of one chain.

    Draw up to ``n_tries`` neighbours at ``Ty(k)`` until one is legal; if none, the iteration
    fails and ``k`` does not advance. Else accept with ``log u < ERR_ADJ (E_cur - E_new) / Th(k)``
    (always if ``E_new < E_cur``) and advance ``k``.
    """
    key_nbr, key_accept = jax.random.split(key)
    log_ty, log_th = log_temperatures(params, state.k)
    found, x_new, e_new, draws = _legal_neighbour(
        key_nbr, state.x, energy_fn, space, log_ty, n_tries, tries
    )
    return _finish_iteration(
        state, found, x_new, e_new, key_accept, log_th, params, threshold, draws
    )


def _finish_iteration(state, found, x_new, e_new, key_accept, log_th, params, threshold, draws):
    """Metropolis on the iteration's legal neighbour (if ``found``) and the bookkeeping;
    ``draws``: the neighbours the iteration drew."""
    log_u = jnp.log(jax.random.uniform(key_accept, (), dtype=jnp.float32))
    log_p = params.err_adj * (state.energy - e_new) * jnp.exp(-log_th)  # +inf on the first
    accept = found & ((e_new < state.energy) | (log_u < log_p))
    better = accept & (e_new < state.best_energy)
    best_energy = jnp.where(better, e_new, state.best_energy)
    n = state.step + 1
    n_legal = state.n_legal + found.astype(jnp.int32)
    reached = (state.steps_to_threshold < 0) & (best_energy < threshold)
    return AnnealState(
        x=jnp.where(accept, x_new, state.x),
        energy=jnp.where(accept, e_new, state.energy),
        k=state.k + found.astype(jnp.int32),
        best_x=jnp.where(better, x_new, state.best_x),
        best_energy=best_energy,
        n_legal=n_legal,
        n_accept=state.n_accept + accept.astype(jnp.int32),
        step=n,
        steps_to_threshold=jnp.where(reached, n_legal, state.steps_to_threshold),
        n_draws=state.n_draws + draws,
    )


def default_max_draws(n_steps: int, n_tries: int = 11) -> int:
    """The default cap on a chain's neighbour draws: ``n_tries * n_steps``, what ``n_steps``
    iterations that all fail would draw. A chain with GraspIt's usual share of failed iterations
    (about a fifth near the object) reaches its ``n_steps`` legal iterations long before."""
    return int(n_tries) * int(n_steps)


def _max_draws(max_draws: int | None, n_steps: int, n_tries: int) -> int:
    return default_max_draws(n_steps, n_tries) if max_draws is None else int(max_draws)


def finished(state: AnnealState, n_steps: int, max_draws: int) -> jax.Array:
    """``()`` bool: the chain has used its budget (``n_steps`` legal iterations, GraspIt's
    counter advanced ``n_steps`` times) or its draw cap. Checked between iterations: an
    iteration that has started always completes, so ``n_draws`` may end up to ``n_tries - 1``
    past ``max_draws``."""
    return (state.n_legal >= n_steps) | (state.n_draws >= max_draws)


def _record(trace, state, found, record_every: int):
    """Write the best energy into ``trace`` after every ``record_every``-th legal iteration."""
    n_blocks = trace.shape[0]
    if not n_blocks:
        return trace
    at = state.n_legal // record_every - 1
    rec = found & (state.n_legal % record_every == 0) & (at < n_blocks)
    return jnp.where(rec, trace.at[jnp.clip(at, 0, n_blocks - 1)].set(state.best_energy), trace)


def run_async(
    key: jax.Array,
    energy_fn,
    space: SearchSpace,
    params: AnnealParams,
    threshold: jax.Array,
    *,
    n_steps: int,
    n_tries: int = 11,
    init_mode: str = "default",
    record_every: int = 0,
    tries_per_turn: int = 1,
    max_draws: int | None = None,
) -> tuple[AnnealState, jax.Array]:
    """:func:`run` with ``tries_per_turn`` energy evaluations per loop turn (``tries="async"``).

    Each turn draws the chain's next ``tries_per_turn`` neighbours (tries ``j .. j+m-1`` of
    its current iteration, never past ``n_tries``); the first legal one, or the ``n_tries``-th
    illegal one, completes the iteration. Chains therefore progress independently: under
    ``vmap`` a turn costs one batched evaluation, instead of as many as the chunk's unluckiest
    chain needs (``"lazy"``: ~6 rounds per iteration for 256 chains). The loop ends when every
    chain has run ``n_steps`` iterations, i.e. it runs as many turns as the chain that needs
    the most. Try ``j`` uses the key of ``"lazy"``'s try ``j``, so every ``tries_per_turn``
    draws the same neighbours and gives the same results (up to float32 rounding where the
    energy is evaluated in a batch); a larger one evaluates more states per turn (those past
    the first legal one are wasted) in fewer turns. The budget is :func:`run`'s.
    """
    m = int(tries_per_turn)
    max_draws = _max_draws(max_draws, n_steps, n_tries)
    if not 1 <= m <= n_tries:
        raise ValueError(f"tries_per_turn must be in 1..n_tries ({n_tries}), got {m}")
    key_init, key_steps = jax.random.split(key)
    state = init(key_init, space, params, init_mode, energy_fn)
    threshold = jnp.asarray(threshold, jnp.float32)
    n_blocks = n_steps // record_every if record_every > 0 else 0
    trace0 = jnp.full((n_blocks,), jnp.inf, jnp.float32)

    def cond(carry):
        return ~finished(carry[0], n_steps, max_draws)

    def body(carry):
        state, j, trace = carry
        key_nbr, key_accept = jax.random.split(jax.random.fold_in(key_steps, state.step))
        log_ty, log_th = log_temperatures(params, state.k)
        if m == 1:
            x_try = neighbour(jax.random.fold_in(key_nbr, j), state.x, space, log_ty)
            e_try, ok = _evaluate(energy_fn, x_try)
            draws = j + 1
        else:
            js = j + jnp.arange(m, dtype=jnp.int32)
            xs = jax.vmap(
                lambda i: neighbour(jax.random.fold_in(key_nbr, i), state.x, space, log_ty)
            )(js)
            es, oks = jax.vmap(functools.partial(_evaluate, energy_fn))(xs)
            oks = oks & (js < n_tries)  # the last turn of an iteration may overshoot n_tries
            first = jnp.argmax(oks)
            x_try, e_try, ok = xs[first], es[first], oks[first]
            draws = jnp.where(ok, j + first + 1, jnp.minimum(j + m, n_tries))
        done = ok | (j + m >= n_tries)
        nxt = _finish_iteration(
            state,
            ok,
            x_try,
            jnp.where(ok, e_try, 0.0),
            key_accept,
            log_th,
            params,
            threshold,
            draws,
        )
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), nxt, state)
        trace = _record(trace, state, done & ok, record_every)
        return state, jnp.where(done, 0, j + m), trace

    state, _, trace = jax.lax.while_loop(cond, body, (state, jnp.zeros((), jnp.int32), trace0))
    return state, trace


def run(
    key: jax.Array,
    energy_fn,
    space: SearchSpace,
    params: AnnealParams,
    threshold: jax.Array,
    *,
    n_steps: int,
    n_tries: int = 11,
    init_mode: str = "default",
    record_every: int = 0,
    tries: str = "lazy",
    max_draws: int | None = None,
) -> tuple[AnnealState, jax.Array]:
    """Run ONE chain on GraspIt's budget: ``n_steps`` legal iterations (GraspIt's counter
    advances only on those), or ``max_draws`` neighbours drawn if that comes first
    (:func:`finished`; default :func:`default_max_draws`). A ``lax.while_loop``: the number of
    iterations depends on how many fail.

    Iteration ``t`` (0-based, failed ones included) uses the key ``fold_in(key_steps, t)``
    (pre-splitting keys per chain would cost 8 bytes per iteration per chain). The
    temperatures are a function of the counter ``k`` (:func:`log_temperatures`), not of ``t``,
    because ``k`` stalls on failed iterations.

    Returns:
      ``(final state, trace)``; ``trace (n_steps // record_every,)`` holds the best energy after
      every ``record_every`` legal iterations (``(0,)`` when ``record_every == 0``; +inf where
      the chain hit its draw cap first).
    """
    max_draws = _max_draws(max_draws, n_steps, n_tries)
    key_init, key_steps = jax.random.split(key)
    state = init(key_init, space, params, init_mode, energy_fn)
    threshold = jnp.asarray(threshold, jnp.float32)
    n_blocks = n_steps // record_every if record_every > 0 else 0
    trace0 = jnp.full((n_blocks,), jnp.inf, jnp.float32)

    def cond(carry):
        return ~finished(carry[0], n_steps, max_draws)

    def body(carry):
        state, trace = carry
        k = jax.random.fold_in(key_steps, state.step)
        nxt = step(k, state, energy_fn, space, params, threshold, n_tries, tries)
        return nxt, _record(trace, nxt, nxt.n_legal > state.n_legal, record_every)

    return jax.lax.while_loop(cond, body, (state, trace0))


# ----------------------------------------------------------------------------- many chains


class PlanResult(NamedTuple):
    """Per-chain results of :func:`plan`, leading axis C = n_chains.

    best_x (C, n), best_energy (C,) (+inf if no legal state was found), final_x (C, n),
    final_energy (C,), accept_rate (C,) = accepted / legal iterations, legal_rate (C,) =
    legal / all iterations, steps_to_threshold (C,) int32 (the legal iteration, 1-based, after
    which best_energy first fell below threshold; ``n_steps``, the budget, where it never
    did), reached_threshold (C,) bool, k_final (C,) int32 GraspIt counter at the end (K0 +
    n_legal), trace (C, n_steps // record_every) best energy every record_every legal
    iterations, n_draws (C,) int32 neighbours drawn (:class:`AnnealState`; with
    ``tries="async"`` and one try per turn the planning loop of a chunk runs as many turns as
    the largest ``n_draws`` in it), n_legal (C,) int32 legal iterations (``n_steps`` unless the
    draw cap ended the chain), n_iterations (C,) int32 iterations run, failed ones included.
    """

    best_x: jax.Array
    best_energy: jax.Array
    final_x: jax.Array
    final_energy: jax.Array
    accept_rate: jax.Array
    legal_rate: jax.Array
    steps_to_threshold: jax.Array
    reached_threshold: jax.Array
    k_final: jax.Array
    trace: jax.Array
    n_draws: jax.Array
    n_legal: jax.Array
    n_iterations: jax.Array


_ARRAY = object()  # placeholder for an array leaf in the static half of energy_fn


def _partition(fn):
    """Split a (possibly pytree, e.g. ``jax.tree_util.Partial``) callable into arrays + static."""
    leaves, treedef = jax.tree_util.tree_flatten(fn)
    is_arr = [isinstance(leaf, jax.Array | np.ndarray) for leaf in leaves]
    dynamic = [leaf for leaf, a in zip(leaves, is_arr, strict=True) if a]
    static = tuple(_ARRAY if a else leaf for leaf, a in zip(leaves, is_arr, strict=True))
    return dynamic, (treedef, static)


def _combine(dynamic, static):
    treedef, leaves = static
    it = iter(dynamic)
    return jax.tree_util.tree_unflatten(treedef, [next(it) if s is _ARRAY else s for s in leaves])


_STATIC = (
    "fn_static",
    "n_steps",
    "n_tries",
    "init_mode",
    "record_every",
    "tries",
    "tries_per_turn",
    "max_draws",
)


def _plan_chunk_body(keys, fn_dynamic, space, params, threshold, *, fn_static, **static):
    energy_fn = _combine(fn_dynamic, fn_static)

    def chain(key, space, params, threshold):
        if static["tries"] == "async":
            kw = {k: v for k, v in static.items() if k != "tries"}
            return run_async(key, energy_fn, space, params, threshold, **kw)
        kw = {k: v for k, v in static.items() if k != "tries_per_turn"}
        return run(key, energy_fn, space, params, threshold, **kw)

    # the one place where the chain axis is added.
    state, trace = jax.vmap(chain, in_axes=(0, None, None, None))(keys, space, params, threshold)
    reached = state.steps_to_threshold >= 0
    return PlanResult(
        best_x=state.best_x,
        best_energy=state.best_energy,
        final_x=state.x,
        final_energy=state.energy,
        accept_rate=state.n_accept.astype(jnp.float32)
        / jnp.maximum(state.n_legal, 1).astype(jnp.float32),
        legal_rate=state.n_legal.astype(jnp.float32)
        / jnp.maximum(state.step, 1).astype(jnp.float32),
        steps_to_threshold=jnp.where(reached, state.steps_to_threshold, static["n_steps"]),
        reached_threshold=reached,
        k_final=state.k,
        trace=trace,
        n_draws=state.n_draws,
        n_legal=state.n_legal,
        n_iterations=state.step,
    )


_plan_chunk = jax.jit(_plan_chunk_body, static_argnames=_STATIC)


@functools.partial(jax.jit, static_argnames=_STATIC)
def _plan_chunk_objects(keys, fn_dynamic, space, params, threshold, **static):
    # The object axis: every array of the energy function (the stacked scenes) and the keys
    # carry a leading object axis; one program plans the chains of every object at once.
    body = functools.partial(_plan_chunk_body, **static)
    return jax.vmap(body, in_axes=(0, 0, None, None, None))(
        keys, fn_dynamic, space, params, threshold
    )


class _Prepared(NamedTuple):
    fn: Any  # the jitted chunk program
    args: tuple  # its array arguments after the keys
    static: dict  # its static arguments
    chunk_keys: Any  # (start, chunk) -> (placed keys of the chunk, real chains in it)
    chunk: int
    axis: int  # the chain axis of keys and results


def _prepare(
    key: jax.Array,
    energy_fn,
    space: SearchSpace,
    n_chains: int,
    n_steps: int,
    params: AnnealParams | None = None,
    chunk_size: int | str | None = None,
    threshold: float = 15.0,
    init: str = "default",
    record_every: int = 0,
    n_tries: int = 11,
    tries: str = "async",
    mesh: Any = None,
    axis: str = "chains",
    objects: bool = False,
    memory_budget: int | None = None,
    tries_per_turn: int = 1,
    max_draws: int | None = None,
) -> _Prepared:
    """Validation, keys, placement and the chunk choice of :func:`plan` (same arguments)."""
    if init not in INIT_MODES:
        raise ValueError(f"plan: init must be one of {INIT_MODES}, got {init!r}")
    if tries not in TRIES_MODES:
        raise ValueError(f"plan: tries must be one of {TRIES_MODES}, got {tries!r}")
    if n_chains < 1 or n_steps < 0 or n_tries < 1:
        raise ValueError(
            f"plan: need n_chains >= 1, n_steps >= 0, n_tries >= 1 (got "
            f"{n_chains}, {n_steps}, {n_tries})"
        )
    if max_draws is not None and not (isinstance(max_draws, int) and max_draws >= 0):
        raise ValueError(f"plan: max_draws must be None or an int >= 0, got {max_draws!r}")
    if not 1 <= tries_per_turn <= n_tries or (tries != "async" and tries_per_turn != 1):
        raise ValueError(
            f"plan: tries_per_turn must be in 1..n_tries ({n_tries}) and 1 unless "
            f"tries='async', got {tries_per_turn!r} (tries={tries!r})"
        )
    params = AnnealParams() if params is None else params
    if objects:
        chain_keys = jax.vmap(lambda k: jax.random.split(k, n_chains))(key)  # (O, C)
    else:
        chain_keys = jax.random.split(key, n_chains)
    if isinstance(chunk_size, str) and chunk_size != "auto":
        raise ValueError(f"plan: chunk_size must be an int, None or 'auto', got {chunk_size!r}")
    n_dev = 1 if mesh is None else int(mesh.shape[axis])
    fn_dynamic, fn_static = _partition(energy_fn)
    threshold = jnp.asarray(threshold, jnp.float32)
    if mesh is not None:
        from jax.sharding import NamedSharding, PartitionSpec

        replicated = NamedSharding(mesh, PartitionSpec())
        space, params, threshold, fn_dynamic = jax.device_put(
            (space, params, threshold, fn_dynamic), replicated
        )
        chain_sharding = NamedSharding(
            mesh, PartitionSpec(None, axis) if objects else PartitionSpec(axis)
        )
    static = dict(
        fn_static=fn_static,
        n_steps=int(n_steps),
        n_tries=int(n_tries),
        init_mode=init,
        record_every=int(record_every),
        tries=tries,
        tries_per_turn=int(tries_per_turn),
        max_draws=_max_draws(max_draws, n_steps, n_tries),
    )
    ax = 1 if objects else 0  # the chain axis
    fn = _plan_chunk_objects if objects else _plan_chunk

    def chunk_keys(start, chunk):
        keys = jax.lax.slice_in_dim(chain_keys, start, min(start + chunk, n_chains), axis=ax)
        n_real = keys.shape[ax]
        if n_real < chunk:  # pad with copies of the last key; padded chains are dropped
            last = jax.lax.slice_in_dim(keys, n_real - 1, n_real, axis=ax)
            pad = jnp.repeat(last, chunk - n_real, axis=ax)
            keys = jnp.concatenate([keys, pad], axis=ax)
        if mesh is not None and jax.process_count() > 1:
            # a key array cannot be device_put onto other processes' devices: place its raw
            # data (the same on every process, made from the same key) and re-wrap it.
            host = np.asarray(jax.random.key_data(keys))
            data = jax.make_array_from_callback(host.shape, chain_sharding, lambda i, h=host: h[i])
            keys = jax.random.wrap_key_data(data, impl=jax.random.key_impl(keys))
        elif mesh is not None:
            keys = jax.device_put(keys, chain_sharding)
        return keys, n_real

    if chunk_size == "auto":  # the largest chunk whose compiled program fits the budget
        from atr_jax import parallel

        if memory_budget is None:
            first = jax.local_devices()[0]
            if mesh is not None:  # the mesh's first device of this process
                me = jax.process_index()
                first = next(d for d in np.ravel(mesh.devices) if d.process_index == me)
            memory_budget = parallel.device_memory_budget(first)

        def bytes_at(c):
            keys = chunk_keys(0, c)[0]
            lowered = fn.lower(keys, fn_dynamic, space, params, threshold, **static)
            return parallel.program_bytes(lowered.compile())

        chunk = parallel.choose_chunk(bytes_at, n_chains, memory_budget, n_dev, what="plan")
    else:
        chunk = n_chains if chunk_size is None else max(1, min(int(chunk_size), n_chains))
        chunk = -(-chunk // n_dev) * n_dev  # a multiple of the mesh size
    return _Prepared(fn, (fn_dynamic, space, params, threshold), static, chunk_keys, chunk, ax)


def plan(
    key: jax.Array,
    energy_fn,
    space: SearchSpace,
    n_chains: int,
    n_steps: int,
    params: AnnealParams | None = None,
    chunk_size: int | str | None = None,
    threshold: float = 15.0,
    init: str = "default",
    record_every: int = 0,
    n_tries: int = 11,
    tries: str = "async",
    mesh: Any = None,
    axis: str = "chains",
    objects: bool = False,
    memory_budget: int | None = None,
    tries_per_turn: int = 1,
    max_draws: int | None = None,
) -> PlanResult:
    """Run ``n_chains`` independent GraspIt annealing chains of ``n_steps`` iterations each.

    Args:
      key: typed key; chain ``i`` uses ``jax.random.split(key, n_chains)[i]``, made before
        chunking, so results do not depend on ``chunk_size``, ``n_chains`` or the mesh.
      energy_fn: ``x (n,) -> (energy (), legal () bool)`` for one state, closing over the scene.
        Pass the same object across calls to reuse compilations; a ``jax.tree_util.Partial``
        has its array leaves traced (a new scene of the same shapes does not recompile).
      space: :class:`SearchSpace`; params: :class:`AnnealParams` (GraspIt's by default).
      n_steps: GraspIt's budget: legal iterations per chain (failed ones do not count, as
        GraspIt's counter does not advance on them); see :func:`graspit_steps` for the
        reading of GraspIt's "max steps".
      max_draws: cap on each chain's neighbour draws (None: :func:`default_max_draws`,
        ``n_tries * n_steps``); a chain stuck in illegal space ends there.
      chunk_size: chains per jitted call (None: all at once); the last chunk is padded, so one
        compilation serves every chunk. Memory is bounded by the chunk. ``"auto"``: the
        largest chunk whose compiled program (XLA's memory analysis, per device) fits
        ``memory_budget``; raises :class:`atr_jax.parallel.DoesNotFit` before running when
        one chain per device does not fit.
      threshold: energy under which a grasp counts as found (GRASPIT.md: 15.00).
      init: "default" (GraspIt's default state), "random" (uniform within limits per chain)
        or "random_legal" (uniform, the first legal of several draws).
      record_every: if > 0, record the best energy every ``record_every`` iterations.
      n_tries: neighbours drawn per iteration until one is legal (GraspIt: 11).
      tries: "async" (default: one neighbour per loop turn per chain, see :func:`run_async`),
        "lazy" (evaluate tries one by one, stop at the first legal) or "batched" (evaluate
        all ``n_tries`` at once); all give the same results. On the 2-core CPU,
        1024 chains: lazy is 9x faster when first draws are legal (then the annealer's own
        cost, 11 neighbours, dominates batched) and ties with batched on a costly energy
        with 30 % illegal draws (lazy then runs ~6-7 rounds, batched 11 in bigger batches).
      mesh: optional ``jax.sharding.Mesh``; chains are sharded along its ``axis``.
      memory_budget: device bytes for ``chunk_size="auto"`` (default:
        :func:`atr_jax.parallel.device_memory_budget` of the mesh's first device).
      objects: plan several objects in one program: ``key`` is then a ``(O,)`` batch of keys
        (object ``o``'s chains use ``split(key[o], n_chains)``, as a per-object call would) and
        every array leaf of ``energy_fn`` has a leading axis ``O`` (stacked same-shaped scenes).
        On a GPU this divides the number of sequential loop turns by ``O``.
      tries_per_turn: with ``tries="async"``, neighbours each chain evaluates per loop turn
        (1..``n_tries``; the same draws and results for every value, up to float32 rounding
        of the batched energy). Where a turn's cost hardly grows
        with the states it evaluates (a GPU with few chains), more tries per turn mean fewer
        turns: see ``benchmarks/turn_latency.py``.

    Returns:
      :class:`PlanResult` with leading axis ``n_chains``.
    """
    p = _prepare(**locals())  # the first statement: locals() are exactly the arguments
    outs = []
    ax = p.axis
    for start in range(0, n_chains, p.chunk):
        keys, n_real = p.chunk_keys(start, p.chunk)
        out = p.fn(keys, *p.args, **p.static)
        outs.append(
            jax.tree_util.tree_map(lambda a, n=n_real: jax.lax.slice_in_dim(a, 0, n, axis=ax), out)
        )
    res = outs[0]
    if len(outs) > 1:
        res = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a, axis=ax), *outs)
    if mesh is not None and jax.process_count() > 1:
        # a multi-process mesh: every process gets every chain's results (host-local arrays).
        from jax.experimental import multihost_utils

        res = jax.tree_util.tree_map(
            jnp.asarray, multihost_utils.process_allgather(res, tiled=True)
        )
    return res


def auto_tries_per_turn(mesh: Any = None, n_tries: int = 11) -> int:
    """The ``tries_per_turn`` that plans fastest on the devices of ``mesh`` (default: JAX's
    default devices): 1 on a CPU, where a loop turn costs in proportion to the states it
    evaluates, so extra tries past the first legal one are wasted work; ``n_tries`` elsewhere.

    On one H100 the paper's program (8 objects x 100 chains, 95,000 iterations) is latency-
    bound: a turn of 800 states costs 0.27 ms, one of 8,800 about 0.5 ms, while the loop with
    one try per turn runs 6.8 turns per iteration (its slowest chain's draws). Measured design
    planning: 179 s (1 try per turn), 78 s (4), 68 s (6), 71 s (8), 57 s (11);
    ``benchmarks/RESULTS.md``.
    """
    dev = jax.devices()[0] if mesh is None else np.ravel(mesh.devices)[0]
    return 1 if dev.platform == "cpu" else int(n_tries)


def plan_chunk_size(*args, **kwargs) -> int:
    """The chunk :func:`plan` would use with the same arguments, without running anything
    (``chunk_size="auto"`` compiles the program to measure it; the compilation is cached).
    Raises :class:`atr_jax.parallel.DoesNotFit` where :func:`plan` would."""
    return _prepare(*args, **kwargs).chunk


__all__ = [
    "N_STATE",
    "POSE_NAMES",
    "AnnealParams",
    "AnnealState",
    "PlanResult",
    "auto_tries_per_turn",
    "default_max_draws",
    "finished",
    "SearchSpace",
    "axis_angle_matrix",
    "graspit_steps",
    "ingber_y",
    "init",
    "initial_state",
    "joints",
    "log_temperatures",
    "neighbour",
    "plan",
    "plan_chunk_size",
    "run",
    "search_space",
    "step",
    "wrist_pose",
]
