"""GraspIt's simulated-annealing grasp planner as a vectorised JAX kernel (GRASPIT.md Sec. 2).

Ingber's "very fast simulated re-annealing" exactly as GraspIt's ``SimAnn`` runs it, for one
chain (:mod:`atr_jax.planning.planner` runs thousands at once):

* state: wrist pose in GraspIt's axis-angle space relative to the object frame
  ``(Tx, Ty, Tz, theta, phi, alpha)`` followed by one posture variable per DOF: the joint
  angle (GraspIt's ``POSE_DOF``) or an identity eigengrasp's amplitude (``POSE_EIGEN``), see
  :func:`search_space`;
* cooling ``T(c, d, k) = T0 exp(-c k^(1/d))`` with a per-chain counter ``k`` that starts at
  ``K0`` and advances only on iterations that found a legal neighbour;
* Ingber neighbour on every free variable at once, out-of-limit values redrawn (circular
  variables wrap), up to ``n_tries`` (11) neighbours per iteration until one is legal;
* Metropolis acceptance on ``ERR_ADJ``-scaled energies, in log space;
* GraspIt's budget: a chain runs until its counter has advanced ``n_steps`` times, i.e. until
  ``n_steps`` *legal* iterations (a failed iteration, all tries illegal, does not count), or
  until it has drawn ``max_draws`` neighbours (default ``n_tries * n_steps``, the most that
  ``n_steps`` iterations can draw), so a chain stuck in illegal space still ends.

The energy is generic: ``energy_fn(q) -> (energy (), legal () bool)`` for ONE configuration
``q (n,)`` (wrist pose and joint angles), called on :meth:`SearchSpace.configuration` of the
state. A non-finite energy counts as illegal, so it is never accepted and never becomes best.

API (pure, key first), for ONE chain: :func:`init` -> :class:`AnnealState`, :func:`step` (one
loop turn: the chain's next ``tries_per_turn`` neighbours), :func:`run` (the loop until the
budget is used), all under one static :class:`ChainSettings`. :mod:`atr_jax.planning.planner` adds the
chain axis (many chains, chunks, devices).

Example::

    space = search_space(paper_hand())
    state, trace = run(jax.random.key(0), energy_fn, space, AnnealParams(), 15.0,
                       ChainSettings(n_steps=graspit_steps()))
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.model import kinematics
from atr_jax.model.hand import HandDesign

N_POSE = 6
POSE_NAMES: tuple[str, ...] = ("Tx", "Ty", "Tz", "theta", "phi", "alpha")
INIT_MODES = ("default", "random", "random_legal")
N_INIT_DRAWS = 32  # candidates drawn by init="random_legal"
K0 = 30_000  # GraspIt's initial step counter (ANNEAL_DEFAULT); its "max steps" count from it


def _f32(x) -> jax.Array:
    return jnp.asarray(x, dtype=jnp.float32)


# ----------------------------------------------------------------------------- state space


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """GraspIt ``SearchVariable`` table, all ``(n,)`` arrays (``n = 30`` for the paper hand).

    The annealer moves the variables; the energy is evaluated on the *configuration* they map
    to, :meth:`configuration` ``(x) = clip(offset + x, clamp_lower, clamp_upper)``: the wrist
    pose and the joint angles. In GraspIt's per-DOF posture space (``POSE_DOF``) that map is
    the identity (``offset = 0``, clamps = the limits); in its identity-eigengrasp space
    (``POSE_EIGEN``) a joint's variable is an amplitude about the DOF's mid-range, clamped to
    the joint limits (:func:`search_space`).

    Attributes:
      lower, upper: variable limits; ``lower == upper`` means locked (never perturbed).
      max_jump: GraspIt ``maxJump``: a neighbour moves a variable by ``y * max_jump``, |y| <= 1.
      circular: bool; circular variables wrap around instead of being redrawn.
      default: GraspIt's initial value of every variable.
      offset: the configuration of variable value 0 (GraspIt's eigengrasp origin).
      clamp_lower, clamp_upper: the configuration's limits (``checkSetDOFVals``' clamp).
    """

    lower: jax.Array
    upper: jax.Array
    max_jump: jax.Array
    circular: jax.Array
    default: jax.Array
    offset: jax.Array
    clamp_lower: jax.Array
    clamp_upper: jax.Array

    @property
    def free(self) -> jax.Array:
        """``(n,)`` bool: variables that the neighbour function perturbs."""
        return self.upper > self.lower

    def configuration(self, x: jax.Array) -> jax.Array:
        """The configuration ``(n,)`` (wrist pose, joint angles) of a state ``x (n,)``."""
        return jnp.clip(self.offset + x, self.clamp_lower, self.clamp_upper)

    def replace(self, **changes) -> SearchSpace:
        return dataclasses.replace(self, **changes)

    def validate(self) -> SearchSpace:
        """Check shapes and values eagerly (outside jit); raise ``ValueError`` naming the field."""
        lo = np.asarray(self.lower, np.float64)
        n = lo.shape[0] if lo.ndim == 1 else -1
        for field in _SPACE_FIELDS:
            value = np.asarray(getattr(self, field), np.float64)
            if value.ndim != 1 or value.shape[0] != n:
                raise ValueError(f"SearchSpace.{field}: expected shape ({n},), got {value.shape}")
            bad = ~np.isfinite(value)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"SearchSpace.{field}[{i}]: not finite ({value[i]})")
        hi, mj, x0, c_lo, c_hi = (
            np.asarray(getattr(self, f), np.float64)
            for f in ("upper", "max_jump", "default", "clamp_lower", "clamp_upper")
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
            if c_lo[i] > c_hi[i]:
                raise ValueError(f"SearchSpace.clamp_lower[{i}]: {c_lo[i]} > clamp_upper {c_hi[i]}")
        return self


_SPACE_FIELDS = tuple(f.name for f in dataclasses.fields(SearchSpace))
POSTURES = ("dof", "graspit_eigen")
EIGEN_AMPLITUDE = 4.0  # GraspIt's eigengrasp amplitude limits when none are given: [-4, 4]


def search_space(
    design: HandDesign, translation_scale: float = 1.0, posture: str = "dof"
) -> SearchSpace:
    """GraspIt's axis-angle state space for a hand design (GRASPIT.md Sec. 2, "State space").

    Wrist pose (metres, radians), then one variable per DOF:
    Tx, Ty in (-0.25, 0.25), default 0, maxJump 0.15; Tz in (-0.25, 0.35), default 0.35,
    maxJump 0.15; theta in (0, pi), default 0, maxJump pi/5; phi in (-pi, pi) circular,
    default 0, maxJump pi/2; alpha in (0, pi), default pi/2, maxJump pi/2. The joints' variables
    depend on ``posture``:

    * ``"dof"`` (GraspIt's ``POSE_DOF``): the joint angle itself, within the design's limits,
      default = lower limit, maxJump = half the range (0 for a locked DOF).
    * ``"graspit_eigen"`` (``POSE_EIGEN`` with identity eigengrasps, what GraspIt's EGPlanner
      uses when the hand has no eigengrasp file): an amplitude in [-4, 4], maxJump
      (4 - -4) / 4 = 2, whose DOF value is the DOF's mid-range plus the amplitude, clamped to
      its limits; default amplitude = lower - mid (the DOF at its lower limit, as in ``"dof"``).
      A locked DOF (zero range) has amplitude 0, not free.

    Args:
      design: joint limits (24,).
      translation_scale: multiplies the translation limits, defaults and jumps (GraspIt's
        mm ranges are for human-scale objects; 1.0 = GraspIt's 250/350/150 mm).
      posture: ``"dof"`` or ``"graspit_eigen"`` (:data:`POSTURES`).

    Returns:
      a validated :class:`SearchSpace` with ``n = 30`` float32 variables.
    """
    if posture not in POSTURES:
        raise ValueError(f"search_space: posture must be one of {POSTURES}, got {posture!r}")
    s = float(translation_scale)
    pi = math.pi
    pose_lo = _f32([-0.25 * s, -0.25 * s, -0.25 * s, 0.0, -pi, 0.0])
    pose_hi = _f32([0.25 * s, 0.25 * s, 0.35 * s, pi, pi, pi])
    pose_mj = [0.15 * s, 0.15 * s, 0.15 * s, pi / 5, pi / 2, pi / 2]
    pose_x0 = [0.0, 0.0, 0.35 * s, 0.0, 0.0, pi / 2]
    lo_j = _f32(design.lower)
    hi_j = jnp.maximum(_f32(design.upper), lo_j)  # a locked DOF: upper == lower
    if posture == "dof":
        var_lo, var_hi, mj_j, x0_j = lo_j, hi_j, 0.5 * (hi_j - lo_j), lo_j
        offset_j = jnp.zeros_like(lo_j)
    else:
        free = hi_j > lo_j
        amp = jnp.where(free, EIGEN_AMPLITUDE, 0.0).astype(jnp.float32)
        offset_j = jnp.where(free, 0.5 * (lo_j + hi_j), lo_j)
        var_lo, var_hi, mj_j = jnp.where(free, -amp, 0.0), amp, 0.5 * amp  # maxJump: range / 4
        x0_j = jnp.where(free, jnp.clip(lo_j - offset_j, -amp, amp), 0.0)
    space = SearchSpace(
        lower=jnp.concatenate([pose_lo, var_lo]),
        upper=jnp.concatenate([pose_hi, var_hi]),
        max_jump=jnp.concatenate([_f32(pose_mj), mj_j]),
        circular=jnp.concatenate(
            [jnp.asarray([False, False, False, False, True, False]), jnp.zeros(lo_j.shape, bool)]
        ),
        default=jnp.concatenate([_f32(pose_x0), x0_j]),
        offset=jnp.concatenate([jnp.zeros(N_POSE, jnp.float32), offset_j]),
        clamp_lower=jnp.concatenate([pose_lo, lo_j]),
        clamp_upper=jnp.concatenate([pose_hi, hi_j]),
    )
    return space.validate()


def wrist_pose(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Wrist pose of a state ``x (30,)`` in the object frame: ``(pos (3,), rot (3, 3))``.

    GraspIt's rotation variables: the rotation by ``alpha`` about the unit axis of polar angle
    ``theta`` and azimuth ``phi``, ``(sin th cos ph, sin th sin ph, cos th)``."""
    theta, phi, alpha = x[3], x[4], x[5]
    st = jnp.sin(theta)
    axis = jnp.stack([st * jnp.cos(phi), st * jnp.sin(phi), jnp.cos(theta)])
    return x[:3], kinematics.axis_angle_matrix(axis, alpha)


def joints(x: jax.Array) -> jax.Array:
    """Joint angles of a configuration ``x (30,)`` (:meth:`SearchSpace.configuration`): ``(24,)``."""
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
      k0: initial step counter :data:`K0` (30000, int32).
      y_c, y_dims: neighbour cooling constants YC (7), YDIMS (8).
      h_c, h_dims: acceptance cooling constants HC (7), HDIMS (8).
      nbr_adj: NBR_ADJ (1), multiplies the neighbour temperature.
      err_adj: ERR_ADJ (1e-6), scales energies before the Metropolis test.
    """

    t0: jax.Array = _param(1e6)
    k0: jax.Array = _param(K0, jnp.int32)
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


def graspit_steps(max_steps: int = 125_000, reading: str = "graspit", k0: int = K0) -> int:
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
    ``"random"`` draws the *configuration* uniformly within its clamp limits and takes the
    variables that map to it (``configuration - offset``, within the variables' limits): the
    variables themselves where the map is the identity, and in the eigengrasp space joint
    values uniform within the joint limits (amplitudes uniform in [-4, 4] would leave most DOFs
    clamped at a limit).
    """
    if init == "default":
        return jnp.where(space.free, space.default, space.lower)
    if init == "random":
        u = jax.random.uniform(key, space.lower.shape, dtype=jnp.float32)
        q = space.clamp_lower + u * (space.clamp_upper - space.clamp_lower)
        x = q - space.offset
        return jnp.where(space.free, jnp.clip(x, space.lower, space.upper), space.lower)
    raise ValueError(f"init must be one of {INIT_MODES}, got {init!r}")


# ----------------------------------------------------------------------------- settings


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclasses.dataclass(frozen=True)
class ChainSettings:
    """Static settings of one chain (hashable: a jit static argument; validated on creation).

    Attributes:
      n_steps: GraspIt's budget: legal iterations per chain (failed ones do not count, as
        GraspIt's counter does not advance on them); see :func:`graspit_steps` for the reading
        of GraspIt's "max steps".
      n_tries: neighbours drawn per iteration until one is legal (GraspIt: 11).
      init: the initial state: "default" (GraspIt's), "random" (uniform within the limits) or
        "random_legal" (uniform, the first legal of :data:`N_INIT_DRAWS` draws).
      record_every: if > 0, record the best energy every ``record_every`` legal iterations.
      tries_per_turn: neighbours evaluated per loop turn, 1..``n_tries``; every value draws the
        same neighbours and gives the same results (up to float32 rounding of a batched
        energy). It trades turns for states per turn: 1 evaluates no state past the first legal
        one (best where a turn costs in proportion to its states, a CPU); ``n_tries`` completes
        an iteration per turn (best where a turn's cost hardly grows with its states, a GPU
        with few chains: :func:`atr_jax.planning.planner.auto_tries_per_turn`).
      max_draws: cap on the chain's neighbour draws (None: :func:`default_max_draws`); a chain
        stuck in illegal space ends there.
    """

    n_steps: int
    n_tries: int = 11
    init: str = "default"
    record_every: int = 0
    tries_per_turn: int = 1
    max_draws: int | None = None

    def __post_init__(self):
        for name in ("n_steps", "n_tries", "record_every", "tries_per_turn"):
            if not _is_int(getattr(self, name)):
                raise ValueError(
                    f"ChainSettings.{name}: expected an int, got {getattr(self, name)!r}"
                )
        checks = (
            ("n_steps", self.n_steps >= 0, ">= 0"),
            ("n_tries", self.n_tries >= 1, ">= 1"),
            ("init", self.init in INIT_MODES, f"one of {INIT_MODES}"),
            ("record_every", self.record_every >= 0, ">= 0"),
            (
                "tries_per_turn",
                1 <= self.tries_per_turn <= self.n_tries,
                f"in 1..n_tries ({self.n_tries})",
            ),
            (
                "max_draws",
                self.max_draws is None or (_is_int(self.max_draws) and self.max_draws >= 0),
                "None or an int >= 0",
            ),
        )
        for name, ok, want in checks:
            if not ok:
                raise ValueError(
                    f"ChainSettings.{name}: must be {want}, got {getattr(self, name)!r}"
                )

    @property
    def draw_cap(self) -> int:
        """The chain's cap on neighbour draws: ``max_draws``, or :func:`default_max_draws`."""
        if self.max_draws is None:
            return default_max_draws(self.n_steps, self.n_tries)
        return self.max_draws

    def replace(self, **changes) -> ChainSettings:
        return dataclasses.replace(self, **changes)


def default_max_draws(n_steps: int, n_tries: int = 11) -> int:
    """The default cap on a chain's neighbour draws: ``n_tries * n_steps``, what ``n_steps``
    iterations that all fail would draw. A chain with GraspIt's usual share of failed iterations
    (about a fifth near the object) reaches its ``n_steps`` legal iterations long before."""
    return int(n_tries) * int(n_steps)


# ----------------------------------------------------------------------------- one chain


class AnnealState(NamedTuple):
    """State of ONE chain (add a leading chain axis under vmap).

    Attributes:
      x: current state (n,), the search variables (:meth:`SearchSpace.configuration` maps it
        to the wrist pose and joints); energy: its energy (+inf before the first accepted
        neighbour, GraspIt uses 1e8; both make the first legal neighbour always accepted).
      k: GraspIt step counter (int32), K0 + number of legal iterations.
      best_x, best_energy: lowest-energy accepted state (+inf if none).
      n_legal, n_accept: iterations that found a legal neighbour / accepted it.
      step: iterations run (legal or not).
      steps_to_threshold: the legal iteration (``n_legal``, 1-based) after which best_energy
        first fell below ``threshold``; -1 while it has not.
      n_draws: neighbours drawn over the completed iterations: per iteration, tries up to and
        including the first legal one (``n_tries`` if none), whatever ``tries_per_turn``. With
        one try per turn it is also the chain's loop turns and energy evaluations (the initial
        state's evaluations are not counted).
      tries: neighbours already drawn in the current, unfinished iteration (0 between
        iterations; only a turn of fewer than ``n_tries`` tries leaves it unfinished).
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
    tries: jax.Array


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
        _, legal = jax.vmap(lambda c: _evaluate(energy_fn, space, c))(cands)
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
        tries=zero,
    )


def _evaluate(energy_fn, space: SearchSpace, x):
    energy, legal = energy_fn(space.configuration(x))
    energy = jnp.asarray(energy, jnp.float32)
    # a non-finite energy is treated as illegal: never accepted, never best.
    return energy, jnp.asarray(legal, bool) & jnp.isfinite(energy)


class _Draw(NamedTuple):
    """A turn's outcome: ``found`` a legal neighbour ``x`` of energy ``energy`` (0 if not), after
    ``draws`` tries of the iteration in all."""

    found: jax.Array
    x: jax.Array
    energy: jax.Array
    draws: jax.Array


def step(
    key: jax.Array,
    state: AnnealState,
    energy_fn,
    space: SearchSpace,
    params: AnnealParams,
    threshold: jax.Array,
    settings: ChainSettings,
) -> AnnealState:
    """One loop turn of one chain: the next ``settings.tries_per_turn`` tries of its current
    iteration (GraspIt's ``SimAnn::iterate``, tries ``state.tries ..``, never past ``n_tries``).

    Try ``j`` of an iteration draws its neighbour at ``Ty(k)`` with ``fold_in(key_nbr, j)``,
    ``key_nbr, key_accept = split(key)``, so an iteration's draws do not depend on how its
    tries are split into turns. The first legal one completes the iteration: accept with
    ``log u < ERR_ADJ (E_cur - E_new) / Th(k)`` (always if ``E_new < E_cur``) and advance ``k``.
    The ``n_tries``-th illegal one completes it as a failed iteration (``k`` does not advance).
    Otherwise the turn only records its tries in ``state.tries``.

    Under ``vmap`` chains at different tries progress independently: a turn costs one batched
    evaluation of ``tries_per_turn`` states per chain, instead of as many sequential
    evaluations as the unluckiest chain of the batch needs. With ``tries_per_turn = n_tries``
    every turn is a whole iteration.

    Args:
      key: the key of the chain's current iteration; every turn of one iteration must get the
        same key (:func:`run` passes ``fold_in(key_steps, state.step)``).
    """
    m, n_tries = settings.tries_per_turn, settings.n_tries
    j = state.tries
    key_nbr, key_accept = jax.random.split(key)
    log_ty, log_th = log_temperatures(params, state.k)
    if m == 1:
        x_try = neighbour(jax.random.fold_in(key_nbr, j), state.x, space, log_ty)
        e_try, ok = _evaluate(energy_fn, space, x_try)
        draws = j + 1
    else:
        js = j + jnp.arange(m, dtype=jnp.int32)
        xs = jax.vmap(lambda i: neighbour(jax.random.fold_in(key_nbr, i), state.x, space, log_ty))(
            js
        )
        es, oks = jax.vmap(functools.partial(_evaluate, energy_fn, space))(xs)
        oks = oks & (js < n_tries)  # the last turn of an iteration may overshoot n_tries
        first = jnp.argmax(oks)
        x_try, e_try, ok = xs[first], es[first], oks[first]
        draws = jnp.where(ok, j + first + 1, jnp.minimum(j + m, n_tries))
    done = ok | (j + m >= n_tries)
    draw = _Draw(ok, x_try, jnp.where(ok, e_try, 0.0), draws)
    nxt = _finish_iteration(state, draw, key_accept, log_th, params, threshold)
    state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), nxt, state)
    return state._replace(tries=jnp.where(done, 0, j + m))


def _finish_iteration(state, draw: _Draw, key_accept, log_th, params, threshold):
    """Metropolis on the iteration's legal neighbour (if ``draw.found``) and the bookkeeping."""
    found, x_new, e_new = draw.found, draw.x, draw.energy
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
        n_draws=state.n_draws + draw.draws,
        tries=jnp.zeros_like(state.tries),
    )


def finished(state: AnnealState, settings: ChainSettings) -> jax.Array:
    """``()`` bool: the chain has used its budget (``n_steps`` legal iterations, GraspIt's
    counter advanced ``n_steps`` times) or its draw cap (:attr:`ChainSettings.draw_cap`).
    Checked between turns: an iteration that has started always completes, so ``n_draws`` may
    end up to ``n_tries - 1`` past the cap."""
    return (state.n_legal >= settings.n_steps) | (state.n_draws >= settings.draw_cap)


def _record(trace, state, found, record_every: int):
    """Write the best energy into ``trace`` after every ``record_every``-th legal iteration."""
    n_blocks = trace.shape[0]
    if not n_blocks:
        return trace
    at = state.n_legal // record_every - 1
    rec = found & (state.n_legal % record_every == 0) & (at < n_blocks)
    return jnp.where(rec, trace.at[jnp.clip(at, 0, n_blocks - 1)].set(state.best_energy), trace)


def run(
    key: jax.Array,
    energy_fn,
    space: SearchSpace,
    params: AnnealParams,
    threshold: jax.Array,
    settings: ChainSettings,
) -> tuple[AnnealState, jax.Array]:
    """Run ONE chain on GraspIt's budget: ``n_steps`` legal iterations (GraspIt's counter
    advances only on those), or its draw cap if that comes first (:func:`finished`). One
    ``lax.while_loop`` of :func:`step` turns: the number of turns depends on how many tries
    fail, and it is the only loop, so under ``vmap`` it runs as many turns as the chain that
    needs the most.

    Iteration ``t`` (0-based, failed ones included) uses the key ``fold_in(key_steps, t)``
    (pre-splitting keys per chain would cost 8 bytes per iteration per chain). The
    temperatures are a function of the counter ``k`` (:func:`log_temperatures`), not of ``t``,
    because ``k`` stalls on failed iterations.

    Returns:
      ``(final state, trace)``; ``trace (n_steps // record_every,)`` holds the best energy after
      every ``record_every`` legal iterations (``(0,)`` when ``record_every == 0``; +inf where
      the chain hit its draw cap first).
    """
    key_init, key_steps = jax.random.split(key)
    state = init(key_init, space, params, settings.init, energy_fn)
    threshold = jnp.asarray(threshold, jnp.float32)
    every = settings.record_every
    n_blocks = settings.n_steps // every if every > 0 else 0
    trace0 = jnp.full((n_blocks,), jnp.inf, jnp.float32)

    def cond(carry):
        return ~finished(carry[0], settings)

    def body(carry):
        state, trace = carry
        key_it = jax.random.fold_in(key_steps, state.step)
        nxt = step(key_it, state, energy_fn, space, params, threshold, settings)
        return nxt, _record(trace, nxt, nxt.n_legal > state.n_legal, every)

    return jax.lax.while_loop(cond, body, (state, trace0))


__all__ = [
    "K0",
    "POSE_NAMES",
    "POSTURES",
    "AnnealParams",
    "AnnealState",
    "ChainSettings",
    "SearchSpace",
    "default_max_draws",
    "finished",
    "graspit_steps",
    "ingber_y",
    "init",
    "initial_state",
    "joints",
    "log_temperatures",
    "neighbour",
    "run",
    "search_space",
    "step",
    "wrist_pose",
]
