"""One object, one design: plan, autograsp, epsilon, prune and rank its grasps.

One object, one design: plan -> best preshapes -> autograsp -> epsilon -> prune -> rank
(paper Sec. IV-A/IV-B).

:func:`evaluate` (the one core; :func:`evaluate_object` is its one-object case) runs, per
entry (an object's scene with a design's limits), ``n_chains`` annealing chains (each chain's
best legal state is one *planned grasp*, GraspIt's "100 grasps per object"), closes every
preshape with autograsp,
scores it with Ferrari-Canny epsilon, drops the grasps without force closure (epsilon <= 0),
ranks the rest by contact energy then epsilon, and keeps the top ``top_k`` (paper: 10).
Every planned grasp's energy is returned too (the stopping rule counts them before pruning).

The planner and the grasp kernels take the scene and the design's limits as traced arguments,
so one compilation serves every object (same-shaped scenes) and every design.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.grasp import autograsp, quality
from atr_jax.planning import anneal, energy, planner, refine


def state_energy(scene, lower, upper, x):
    """The annealer's objective for one state ``x (30,)``: ``(energy, legal)``. The
    translation is relative to the object's centre of mass."""
    pos, rot = anneal.wrist_pose(x)
    return energy.energy_and_legality(scene, pos + scene.com, rot, anneal.joints(x), lower, upper)


def exact_state_energy(scene, x):
    """Contact energy of ``x (30,)`` on the object's exact field (re-scoring; no legality)."""
    pos, rot = anneal.wrist_pose(x)
    pts = energy.hand_points(scene, pos + scene.com, rot, anneal.joints(x))
    return energy.exact_contact_energy(scene.exact_field, pts.site_pos, pts.site_normal)


_exact_energies = jax.jit(jax.vmap(exact_state_energy, in_axes=(None, 0)))


def energy_fn(scene, lower, upper) -> jax.tree_util.Partial:
    """``x -> (energy, legal)`` as a :class:`jax.tree_util.Partial`, so its arrays are traced
    and a new scene or design of the same shapes reuses the compiled planner."""
    return jax.tree_util.Partial(state_energy, scene, lower, upper)


def objective_for(fn: jax.tree_util.Partial, settings: planner.PlanSettings):
    """The gradient searches' objective over the same scene and limits as the energy function
    ``fn`` (:func:`energy_fn`): :func:`atr_jax.planning.refine.objective_fn`, or None for
    ``search="anneal"``."""
    return None if settings.search == "anneal" else refine.objective_fn(*fn.args)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Settings of one evaluation: the planner's, and what the grasp stage adds to them.

    It exists because the stages after planning have settings of their own (``top_k``,
    ``solution``); everything about the chains is the held :class:`PlanSettings`, stated once.

    Attributes:
      plan: :class:`atr_jax.planning.planner.PlanSettings` of the planning stage (``n_chains`` planned
        grasps per object, paper: 100). Its ``chunk_size`` and ``memory_budget`` also bound
        the grasp stage: grasps per jitted call (``"auto"``: the largest chunk whose compiled
        program fits, see :func:`check_memory`).
      top_k: kept grasps per object (paper: 10).
      solution: which joint values a kept grasp contributes to the utility index: "grasp"
        (after autograsp, default) or "preshape" (the planned state).
    """

    plan: planner.PlanSettings
    top_k: int = 10
    solution: str = "grasp"

    def __post_init__(self):
        if not isinstance(self.plan, planner.PlanSettings):
            raise ValueError(f"EvalConfig.plan: must be a PlanSettings, got {self.plan!r}")
        if not (isinstance(self.top_k, int) and 1 <= self.top_k <= self.plan.n_chains):
            raise ValueError(
                f"EvalConfig.top_k: must be an int in 1..n_chains ({self.plan.n_chains}), "
                f"got {self.top_k!r}"
            )
        if self.solution not in ("grasp", "preshape"):
            raise ValueError(
                f"EvalConfig.solution: must be 'grasp' or 'preshape', got {self.solution!r}"
            )

    def replace(self, **changes) -> EvalConfig:
        return dataclasses.replace(self, **changes)


class ObjectResult(NamedTuple):
    """Results for one object (numpy arrays, host side).

    energies (N,): every planned grasp's contact energy on the exact field (inf if the chain
    found no legal state); planner_energies (N,): the same on the planner's grid;
    steps_to_threshold (N,) int legal iteration at which the chain's best energy first fell
    below the threshold (the budget where it never did), reached_threshold (N,) bool;
    epsilon (N,); force_closure (N,) bool;
    kept_q (top_k, 24) joint values of the kept grasps, kept_mask (top_k,) valid rows,
    kept_index (top_k,) indices into the N planned grasps (-1: empty slot);
    preshape_x (N, 30) planned states; grasp_q (N, 24) closed joint values;
    grasp_wrist (N, 3, 4) closed wrist poses [rot | pos]; n_contacts (N,) int;
    contact_pos (N, S, 3) contact points on the object, contact_normal (N, S, 3) inward
    object normals, contact_valid (N, S) bool, object frame (S slots: the hand's links, then
    the palm sectors; :class:`atr_jax.grasp.autograsp.Grasp`);
    n_draws (N,) int neighbours each chain drew, n_legal (N,) int its legal iterations (the
    budget unless the draw cap ended it), n_iterations (N,) int its iterations, failed ones
    included (:class:`atr_jax.planning.planner.PlanResult`);
    timings: seconds per stage.
    """

    energies: np.ndarray
    planner_energies: np.ndarray
    steps_to_threshold: np.ndarray
    reached_threshold: np.ndarray
    epsilon: np.ndarray
    force_closure: np.ndarray
    kept_q: np.ndarray
    kept_mask: np.ndarray
    kept_index: np.ndarray
    preshape_x: np.ndarray
    grasp_q: np.ndarray
    grasp_wrist: np.ndarray
    n_contacts: np.ndarray
    contact_pos: np.ndarray
    contact_normal: np.ndarray
    contact_valid: np.ndarray
    n_draws: np.ndarray
    n_legal: np.ndarray
    n_iterations: np.ndarray
    timings: dict


@functools.partial(jax.jit, static_argnames=("n_edges",))
def grasp_and_score(scene, x, lower, upper, params: autograsp.AutograspParams, n_edges: int = 8):
    """Autograsp + epsilon for planned states ``x (N, 30)`` -> ``(Grasp, epsilon (N,))``."""

    def one(xi):
        pos, rot = anneal.wrist_pose(xi)
        g = autograsp.autograsp(
            scene, pos + scene.com, rot, anneal.joints(xi), lower, upper, params
        )
        w, m = quality.grasp_wrenches(
            g.contact_pos,
            g.contact_normal,
            g.contact_valid,
            scene.friction,
            scene.com,
            scene.max_radius,
            n_edges=n_edges,
        )
        return g, w, m

    grasps, w, m = jax.vmap(one)(x)
    return grasps, epsilons(w, m)


# ----------------------------------------------------------------------------- epsilon batches
# The grasp edge of quality.epsilon (one grasp): inside a caller's jit it traces at the caller's
# shapes. Eager calls pad the wrench count to the next bucket (powers of two and 1.5 x powers of
# two, at most 33 % padding) and the batch to the next power of two (a larger batch runs in
# chunks of _MAX_BATCH), so a sweep over shapes compiles a few programs, not one per shape. At
# most _MAX_LIVE_PROGRAMS compiled variants are kept alive: each maps hundreds of memory
# regions (CPU) and Linux allows 65,530 per process (README, "Bounded compilations").
_MIN_K = 8
_MAX_BATCH = 8192
_MAX_LIVE_PROGRAMS = 8
_live_keys: set = set()
_n_compiles = 0  # distinct (shape bucket, dtype, static options) compiled so far


def bucket_k(k: int) -> int:
    """The padded wrench count for ``k`` wrenches: the smallest of 8, 12, 16, 24, 32, 48, ...
    (``2^i`` and ``3 * 2^(i-1)``) that is ``>= k``."""
    b = _MIN_K
    while b < k:
        b = b * 3 // 2 if (b & (b - 1)) == 0 else b // 3 * 4
    return b


def bucket_batch(n: int) -> int:
    """The padded batch for ``n`` sets: the next power of two, at most ``_MAX_BATCH``."""
    return min(1 << max(n - 1, 0).bit_length(), _MAX_BATCH)


def _epsilons(w, m, chunk, options):
    one = functools.partial(quality.epsilon, **dict(options))
    if chunk is None:
        return jax.vmap(one)(w, m)  # the one batch edge of epsilon
    return jax.lax.map(lambda a: one(*a), (w, m), batch_size=chunk)


_epsilons_jit = jax.jit(_epsilons, static_argnames=("chunk", "options"))


def epsilon_compilations() -> dict:
    """Compilation bookkeeping of eager :func:`epsilons` calls: ``compiled`` (distinct variants
    compiled in this process), ``live`` (kept alive now, at most ``max_live``)."""
    return dict(compiled=_n_compiles, live=_epsilons_jit._cache_size(), max_live=_MAX_LIVE_PROGRAMS)


def _bucketed(w, m, chunk, options):
    """Eager path: pad ``w (N, K, 6)``, ``m (N, K)`` to the buckets, bound the live programs."""
    global _n_compiles
    n, k = w.shape[0], w.shape[1]
    kb, nb = bucket_k(k), bucket_batch(n)
    if kb > k:
        w = jnp.concatenate([w, jnp.zeros((n, kb - k, 6), w.dtype)], axis=1)
        m = jnp.concatenate([m, jnp.zeros((n, kb - k), bool)], axis=1)
    key = (nb, kb, jnp.dtype(w.dtype).name, chunk, options)
    if key not in _live_keys:
        if len(_live_keys) >= _MAX_LIVE_PROGRAMS:
            _epsilons_jit.clear_cache()  # frees the programs' code and memory maps
            _live_keys.clear()
        _live_keys.add(key)
        _n_compiles += 1
    outs = []
    for s in range(0, max(n, 1), nb):
        ws, ms = w[s : s + nb], m[s : s + nb]
        c = ws.shape[0]
        if c < nb:
            ws = jnp.concatenate([ws, jnp.zeros((nb - c, kb, 6), w.dtype)])
            ms = jnp.concatenate([ms, jnp.zeros((nb - c, kb), bool)])
        outs.append(_epsilons_jit(ws, ms, chunk, options)[:c])
    return outs[0] if len(outs) == 1 else jnp.concatenate(outs)


def epsilons(wrenches: jax.Array, mask: jax.Array, chunk: int | None = None, **options):
    """:func:`atr_jax.grasp.quality.epsilon` of every grasp of a batch: ``wrenches (N, K, 6)``,
    ``mask (N, K)`` -> ``(N,)``. The one place where epsilon gets its batch axis.

    Inside ``jax.jit`` / ``vmap`` it traces into the caller's program at the given shapes.
    Called eagerly it is jitted with the wrench count padded to a bucket (:func:`bucket_k`) and
    the batch to a power of two (chunks of 8,192 beyond), using the mask, so a long-lived
    process compiles a bounded number of programs, and keeps at most 8 of them alive (see
    :func:`epsilon_compilations`).

    Args:
      chunk: static; if set, the batch is processed ``chunk`` grasps at a time (``lax.map``),
        which keeps the working set in cache on CPU.
      **options: static options of :func:`atr_jax.grasp.quality.epsilon` (``n_starts``, ...).
    """
    w, m = jnp.asarray(wrenches), jnp.asarray(mask).astype(bool)
    if w.ndim != 3 or w.shape[-1] != 6:
        raise ValueError(f"epsilons: wrenches must have shape (N, K, 6), got {w.shape}")
    if m.shape != w.shape[:-1]:
        raise ValueError(f"epsilons: mask must have shape {w.shape[:-1]}, got {m.shape}")
    options = tuple(sorted(options.items()))
    if isinstance(w, jax.core.Tracer) or isinstance(m, jax.core.Tracer):
        return _epsilons(w, m, chunk, options)  # the caller's jit owns the compilation
    return _bucketed(w, m, chunk, options)


def _pad_rows(x, start: int, c: int):
    """Rows ``start .. start + c`` of ``x``, padded with copies of the last row."""
    xs = x[start : start + c]
    if xs.shape[0] < c:
        xs = jnp.concatenate([xs, jnp.repeat(xs[-1:], c - xs.shape[0], axis=0)])
    return xs


def _grasp_chunk(scene, x, lower, upper, params, chunk_size, memory_budget) -> int:
    """Rows per :func:`grasp_and_score` call for ``x (N, 30)`` (see :func:`grasp_in_chunks`)."""
    n = x.shape[0]
    if chunk_size != "auto":
        return n if chunk_size is None else max(1, min(int(chunk_size), n))
    from atr_jax.util import parallel

    budget = parallel.device_memory_budget() if memory_budget is None else memory_budget

    def bytes_at(c):
        lowered = grasp_and_score.lower(scene, _pad_rows(x, 0, c), lower, upper, params)
        return parallel.program_bytes(lowered.compile())

    return parallel.choose_chunk(bytes_at, n, budget, what="autograsp")


def grasp_in_chunks(scene, x, lower, upper, params, chunk_size=None, memory_budget=None):
    """:func:`grasp_and_score` over ``x (N, 30)`` in chunks of ``chunk_size`` rows (None: all;
    "auto": the largest chunk whose compiled program fits ``memory_budget`` bytes, default
    90 % of the free device memory). The last chunk is padded, so one compilation serves all;
    over many shapes the compiled programs kept alive are bounded
    (:func:`atr_jax.util.parallel.bound_programs`)."""
    from atr_jax.util import parallel

    parallel.bound_programs(grasp_and_score)
    n = x.shape[0]
    chunk = _grasp_chunk(scene, x, lower, upper, params, chunk_size, memory_budget)
    if chunk >= n:
        return grasp_and_score(scene, x, lower, upper, params)
    outs = [
        grasp_and_score(scene, _pad_rows(x, s, chunk), lower, upper, params)
        for s in range(0, n, chunk)
    ]
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a)[:n], *outs)


class _Program(NamedTuple):
    """What :func:`atr_jax.planning.planner.plan` is called with for one evaluation's entries."""

    key: jax.Array  # one key (a lone object) or ``(E,)`` keys (E entries in one program)
    fn: jax.tree_util.Partial  # the energy over the scene(s) and limits (:func:`energy_fn`)
    space: anneal.SearchSpace  # shared, or every field ``(E, n)`` (per-entry limits)
    thresholds: jax.Array | None  # ``(E,)`` per-entry thresholds, or None (the settings')


def _program(keys, scenes, lower, upper, thresholds, settings, batched: bool) -> _Program:
    """The planning program of :func:`evaluate`'s entries: a lone object (``batched`` False:
    one scene, one key), E objects sharing the limits (``lower``/``upper`` ``(n,)``, no
    per-entry thresholds: the object-batched program), or E entries with their own limits
    ``(E, n)`` and thresholds (the entry-batched program)."""
    from atr_jax.model import scene as scene_lib

    if not batched:
        (key,), (scene,) = keys, scenes
        fn = energy_fn(scene, lower, upper)
        return _Program(key, fn, _space(lower, upper, settings.posture), None)
    key = jnp.stack(keys)
    stacked = scene_lib.stack_scenes(scenes)
    if not _is_per_entry(lower) and thresholds is None:
        n = len(scenes)
        fn = energy_fn(
            stacked,
            jnp.broadcast_to(lower, (n, lower.shape[0])),
            jnp.broadcast_to(upper, (n, upper.shape[0])),
        )
        return _Program(key, fn, _space(lower, upper, settings.posture), None)
    lowers, uppers = _entry_limits(lower, len(scenes)), _entry_limits(upper, len(scenes))
    fn = energy_fn(stacked, jnp.asarray(lowers), jnp.asarray(uppers))
    spaces = [_space(lo, hi, settings.posture) for lo, hi in zip(lowers, uppers, strict=True)]
    space = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *spaces)
    thr = None if thresholds is None else jnp.asarray(thresholds, jnp.float32)
    return _Program(key, fn, space, thr)


def _is_per_entry(limits) -> bool:
    """Whether joint limits are per entry (a list of E, or ``(E, n_dof)``) or shared."""
    return isinstance(limits, list | tuple) or np.ndim(limits) == 2


def _entry_limits(limits, n: int) -> list:
    """The E entries' ``(n_dof,)`` limits: per-entry ones as given, shared ones repeated."""
    return list(limits) if _is_per_entry(limits) else [limits] * n


def check_memory(scenes, lower, upper, config: EvalConfig, mesh=None, batch_objects=False):
    """Resolve ``config.plan.chunk_size="auto"`` to an int before a run starts (compiling the
    planner and the grasp program; the compilations are cached for the run). Returns ``config``
    with that chunk (or unchanged when it is not "auto"). Raises
    :class:`atr_jax.util.parallel.DoesNotFit` when the run cannot fit the device.

    The program is that of :func:`evaluate` over ``scenes`` (``batch_objects``: all in one
    program; else the first alone); ``lower``/``upper`` of shape ``(E, n_dof)`` are per-entry
    limits (one scene per entry)."""
    settings = config.plan
    if settings.chunk_size != "auto":
        return config
    batched = bool(batch_objects)
    if batched:
        n = len(scenes)
        keys = list(jax.random.split(jax.random.key(0), n))
        thresholds = [settings.threshold] * n if _is_per_entry(lower) else None
        p = _program(keys, scenes, lower, upper, thresholds, settings, True)
    else:
        p = _program([jax.random.key(0)], scenes[:1], lower, upper, None, settings, False)
    chunk = planner.plan_chunk_size(
        p.key, p.fn, p.space, settings, mesh, objective_fn=objective_for(p.fn, settings)
    )
    lower, upper = _entry_limits(lower, 1)[0], _entry_limits(upper, 1)[0]
    lower, upper = jnp.asarray(lower), jnp.asarray(upper)
    x = jnp.zeros((settings.n_chains, anneal.N_POSE + lower.shape[-1]), jnp.float32)
    grasp_chunk = _grasp_chunk(
        scenes[0], x, lower, upper, autograsp.AutograspParams(), "auto", settings.memory_budget
    )
    return config.replace(plan=settings.replace(chunk_size=min(chunk, grasp_chunk)))


def rank(energies: np.ndarray, eps: np.ndarray, top_k: int) -> np.ndarray:
    """Indices ``(top_k,)`` of the best force-closure grasps: epsilon > 0, then lowest energy,
    then highest epsilon; -1 pads when fewer qualify."""
    ok = np.nonzero((eps > 0) & np.isfinite(energies))[0]
    order = ok[np.lexsort((-eps[ok], energies[ok]))][:top_k]
    return np.concatenate([order, -np.ones(top_k - len(order), np.int64)])


def evaluate(
    keys: list,
    scenes: list,
    lower: jax.Array,
    upper: jax.Array,
    config: EvalConfig | list,
    mesh=None,
    *,
    anneal_params: anneal.AnnealParams | None = None,
    grasp_params: autograsp.AutograspParams | None = None,
) -> list[ObjectResult | None]:
    """Plan, grasp, score, prune and rank E *entries* (an entry: a key, a same-shaped scene,
    joint limits and an :class:`EvalConfig`; see the module docstring). The one evaluation
    core: :func:`evaluate_object` is its one-entry case.

    Args:
      keys, scenes: a list of E keys and E same-shaped scenes, planned in ONE program (a
        vmapped entry axis: on a GPU one loop turn serves every entry's chains); or one key
        (not a list) and a list of one scene, planned alone (a lone object's program).
      lower, upper: ``(n_dof,)`` joint limits shared by every entry, or ``(E, n_dof)`` (or a
        list of E ``(n_dof,)``): each entry its own (e.g. the (replicate, object) pairs of a
        batched sweep, each replicate with its own design).
      config: one :class:`EvalConfig` for every entry, or a list of E; these may differ only in
        ``plan.threshold`` and ``solution``. ``None`` masks an entry: it is planned (it keeps its
        slot, so the program's shapes and compilation stay) with the first config's threshold,
        its chains are not closed or scored, and its result is None.
      mesh: optional chain mesh (:func:`atr_jax.util.parallel.chain_mesh`).
      anneal_params, grasp_params: the annealer's and autograsp's parameters (defaults: the
        paper's).

    Entry ``e`` gets the chains of a one-entry call with its key, scene, limits and config
    (bit for bit with per-entry limits or thresholds; shared limits and one config use the
    object-batched program, whose energies may round in the last float32 bit). Each result's
    ``timings["plan"]`` is the shared planning time divided evenly between the entries.
    """
    batched = isinstance(keys, list | tuple)
    keys = list(keys) if batched else [keys]
    n = len(scenes)
    configs = list(config) if isinstance(config, list | tuple) else [config] * n
    if len(keys) != n or len(configs) != n:
        raise ValueError(f"evaluate: {len(keys)} keys and {len(configs)} configs for {n} scenes")
    if not batched and n != 1:
        raise ValueError(f"evaluate: one key plans one scene, got {n} scenes")
    live = [c for c in configs if c is not None]
    if not live:
        raise ValueError("evaluate: every entry is masked")
    base = live[0]
    for c in live:
        if c.plan.replace(threshold=base.plan.threshold) != base.plan:
            raise ValueError("evaluate: the entries' plan settings differ beyond threshold")
    thresholds = None
    if isinstance(config, list | tuple):
        thresholds = [base.plan.threshold if c is None else c.plan.threshold for c in configs]
    t0 = time.perf_counter()
    p = _program(keys, scenes, lower, upper, thresholds, base.plan, batched)
    res = planner.plan(
        p.key,
        p.fn,
        p.space,
        base.plan,
        mesh,
        params=anneal_params,
        thresholds=p.thresholds,
        objective_fn=objective_for(p.fn, base.plan),
    )
    jax.block_until_ready(res.best_x)
    share = (time.perf_counter() - t0) / n
    per_entry = _is_per_entry(lower)
    lowers = [jnp.asarray(lo) if per_entry else lo for lo in _entry_limits(lower, n)]
    uppers = [jnp.asarray(hi) if per_entry else hi for hi in _entry_limits(upper, n)]
    out = []
    for e, (sc, c) in enumerate(zip(scenes, configs, strict=True)):
        if c is None:
            out.append(None)
            continue
        plan_e = res if not batched else jax.tree_util.tree_map(lambda a, e=e: a[e], res)
        out.append(_finish(sc, plan_e, lowers[e], uppers[e], c, grasp_params, share))
    return out


def evaluate_object(
    key: jax.Array,
    scene,
    lower: jax.Array,
    upper: jax.Array,
    config: EvalConfig,
    mesh=None,
    *,
    anneal_params: anneal.AnnealParams | None = None,
    grasp_params: autograsp.AutograspParams | None = None,
) -> ObjectResult:
    """Plan, grasp, score, prune and rank for one object (see the module docstring):
    :func:`evaluate` of one entry, planned alone."""
    (res,) = evaluate(
        key,
        [scene],
        lower,
        upper,
        config,
        mesh,
        anneal_params=anneal_params,
        grasp_params=grasp_params,
    )
    return res


def _space(lower, upper, posture: str) -> anneal.SearchSpace:
    return anneal.search_space(_LimitsView(lower, upper), posture=posture)


def _finish(
    scene, plan, lower, upper, config: EvalConfig, grasp_params, plan_seconds: float
) -> ObjectResult:
    """Autograsp, epsilon, exact re-scoring, pruning and ranking of one object's plan."""
    grasp_params = autograsp.AutograspParams() if grasp_params is None else grasp_params
    best_x = plan.best_x
    t1 = time.perf_counter()
    grasps, eps = grasp_in_chunks(
        scene, best_x, lower, upper, grasp_params, config.plan.chunk_size, config.plan.memory_budget
    )
    eps = np.asarray(jax.block_until_ready(eps), np.float64)
    t2 = time.perf_counter()
    planner_energies = np.asarray(plan.best_energy, np.float64)
    found = np.isfinite(planner_energies)
    # Re-score the planned grasps on the exact field (the planner used the fast grid).
    energies = np.where(found, np.asarray(_exact_energies(scene, best_x), np.float64), np.inf)
    eps = np.where(found, eps, -1.0)  # a chain that never found a legal state has no grasp
    q_grasp = np.asarray(grasps.q, np.float64)
    q_source = q_grasp if config.solution == "grasp" else np.asarray(best_x[:, 6:], np.float64)
    kept = rank(energies, eps, config.top_k)
    mask = kept >= 0
    kept_q = np.where(mask[:, None], q_source[np.maximum(kept, 0)], 0.0)
    wrist = np.concatenate(
        [
            np.asarray(grasps.wrist_rot, np.float64),
            np.asarray(grasps.wrist_pos, np.float64)[:, :, None],
        ],
        axis=2,
    )
    t3 = time.perf_counter()
    return ObjectResult(
        energies=energies,
        planner_energies=planner_energies,
        steps_to_threshold=np.asarray(plan.steps_to_threshold),
        reached_threshold=np.asarray(plan.reached_threshold),
        epsilon=eps,
        force_closure=eps > 0,
        kept_q=kept_q,
        kept_mask=mask,
        kept_index=kept,
        preshape_x=np.asarray(best_x, np.float64),
        grasp_q=q_grasp,
        grasp_wrist=wrist,
        n_contacts=np.asarray(grasps.contact_valid).sum(axis=1),
        contact_pos=np.asarray(grasps.contact_pos, np.float64),
        contact_normal=np.asarray(grasps.contact_normal, np.float64),
        contact_valid=np.asarray(grasps.contact_valid, bool),
        n_draws=np.asarray(plan.n_draws),
        n_legal=np.asarray(plan.n_legal),
        n_iterations=np.asarray(plan.n_iterations),
        timings={"plan": plan_seconds, "grasp": t2 - t1, "rank": t3 - t2},
    )


class _LimitsView(NamedTuple):
    """Duck-typed design (``lower``/``upper``) for :func:`atr_jax.planning.anneal.search_space`."""

    lower: jax.Array
    upper: jax.Array


__all__ = [
    "EvalConfig",
    "ObjectResult",
    "bucket_batch",
    "bucket_k",
    "check_memory",
    "epsilon_compilations",
    "epsilons",
    "evaluate",
    "evaluate_object",
    "energy_fn",
    "grasp_and_score",
    "objective_for",
    "rank",
    "state_energy",
]
