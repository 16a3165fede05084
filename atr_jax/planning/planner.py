"""Many annealing chains: the chain axis, chunks, devices and processes (GRASPIT.md Sec. 2).

:func:`plan` runs ``n_chains`` independent :func:`atr_jax.planning.anneal.run` chains, each from its own
key, and returns their :class:`PlanResult`. Everything it needs besides the energy, the search
space and the devices is one frozen :class:`PlanSettings`
(:meth:`atr_jax.atr.config.RunConfig.plan_settings` builds it from a run's config).

* The chain axis is added in one place (``jax.vmap`` with explicit ``in_axes``), and with
  several objects the object axis in one more (:func:`plan` with a ``(O,)`` batch of keys).
* Chains run in chunks of ``chunk_size`` per jitted call (bounded memory; the last chunk is
  padded, so one compilation serves every chunk); ``chunk_size="auto"`` takes the largest chunk
  whose compiled program fits the device (:func:`plan_chunk_size`).
* With a mesh the chains of a chunk are sharded along its ``"chains"`` axis; on a multi-process
  mesh every process gets every chain's results.

Per-chain keys are made before chunking, so a chain's result depends only on its key, not on
the chunk, the chain count, the mesh or ``tries_per_turn``.

Example::

    settings = PlanSettings(n_chains=1024, chain=anneal.ChainSettings(n_steps=5000))
    res = plan(jax.random.key(0), energy_fn, anneal.search_space(paper_hand()), settings)
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.planning import anneal, native, refine
from atr_jax.util import parallel

PLANNERS = ("xla", "fused")  # PlanSettings.planner; configs also take "auto"
SEARCHES = ("anneal", "anneal+refine", "refine")  # PlanSettings.search


@dataclasses.dataclass(frozen=True)
class PlanSettings:
    """Static settings of :func:`plan` (frozen and hashable; validated on creation).

    Attributes:
      n_chains: chains per object (each one planned grasp).
      chain: every chain's :class:`atr_jax.planning.anneal.ChainSettings` (budget, tries, init, trace).
      threshold: energy under which a grasp counts as found (GRASPIT.md: 15.00); each chain
        records the legal iteration at which its best energy first fell below it. Traced: a
        new threshold does not recompile.
      chunk_size: chains per jitted call: None (all at once), an int >= 1, or ``"auto"`` (the
        largest chunk whose compiled program fits ``memory_budget``; :func:`plan` raises
        :class:`atr_jax.util.parallel.DoesNotFit` before running when one chain per device does not
        fit). Memory is bounded by the chunk; results do not depend on it.
      memory_budget: device bytes for ``chunk_size="auto"`` (None:
        :func:`atr_jax.util.parallel.device_memory_budget` of the mesh's first device).
      planner: ``"xla"`` (:func:`atr_jax.planning.anneal.run`, a ``lax.while_loop`` of loop turns) or
        ``"fused"`` (:func:`atr_jax.planning.native.run`: each chain's whole loop in one native call,
        the energy function's scene evaluated by the native kernel; same keys, draws and
        decisions up to float rounding). :func:`resolve_planner` turns ``"auto"`` into one.
      posture: the posture space of the search space that :mod:`atr_jax.grasp.evaluate` builds for
        :func:`plan` (:func:`atr_jax.planning.anneal.search_space`): ``"dof"`` (GraspIt's
        ``POSE_DOF``) or ``"graspit_eigen"`` (``POSE_EIGEN``, identity eigengrasps).
        :func:`plan` itself runs the space it is given.
      search: what a chain does with its budget of ``chain.n_steps`` steps: ``"anneal"``
        (GraspIt's annealing, ``n_steps`` legal iterations), ``"anneal+refine"`` (annealing
        for ``n_steps - refine.n_steps`` legal iterations, then :func:`atr_jax.planning.refine.refine`
        of its best state for ``refine.n_steps`` gradient steps) or ``"refine"``
        (:func:`atr_jax.planning.refine.multistart`: ``n_steps // refine.n_steps`` gradient descents
        from random legal states). A gradient step counts as one step of the budget (it costs
        one energy-and-gradient evaluation). The refining searches need :func:`plan`'s
        ``objective_fn`` and run on the XLA planner's programs (with ``planner="fused"`` the
        annealing of ``"anneal+refine"`` is the native kernel's, the refinement XLA's).
      refine: the gradient steps' :class:`atr_jax.planning.refine.RefineSettings` (unused by
        ``"anneal"``).
    """

    n_chains: int
    chain: anneal.ChainSettings
    threshold: float = 15.0
    chunk_size: int | str | None = None
    memory_budget: int | None = None
    planner: str = "xla"
    posture: str = "dof"
    search: str = "anneal"
    refine: refine.RefineSettings = refine.RefineSettings()

    def __post_init__(self):
        def is_int(v):
            return isinstance(v, int) and not isinstance(v, bool)

        checks = (
            ("n_chains", is_int(self.n_chains) and self.n_chains >= 1, "an int >= 1"),
            ("chain", isinstance(self.chain, anneal.ChainSettings), "an anneal.ChainSettings"),
            (
                "threshold",
                isinstance(self.threshold, int | float)
                and not isinstance(self.threshold, bool)
                and not math.isnan(self.threshold),
                "a number",
            ),
            (
                "chunk_size",
                self.chunk_size is None
                or self.chunk_size == "auto"
                or (is_int(self.chunk_size) and self.chunk_size >= 1),
                "None, an int >= 1 or 'auto'",
            ),
            (
                "memory_budget",
                self.memory_budget is None
                or (is_int(self.memory_budget) and self.memory_budget > 0),
                "None or an int > 0 (bytes)",
            ),
            ("planner", self.planner in PLANNERS, f"one of {PLANNERS}"),
            ("posture", self.posture in anneal.POSTURES, f"one of {anneal.POSTURES}"),
            ("search", self.search in SEARCHES, f"one of {SEARCHES}"),
            (
                "refine",
                isinstance(self.refine, refine.RefineSettings),
                "a refine.RefineSettings",
            ),
        )
        for name, ok, want in checks:
            if not ok:
                raise ValueError(
                    f"PlanSettings.{name}: must be {want}, got {getattr(self, name)!r}"
                )
        if self.search != "anneal":
            n, r = self.chain.n_steps, self.refine.n_steps
            if (self.search == "anneal+refine" and r >= n) or r > n:
                raise ValueError(
                    f"PlanSettings.refine: {r} gradient steps do not fit the budget of {n} "
                    f"steps of search {self.search!r}"
                )
            if self.chain.record_every:
                raise ValueError(
                    f"PlanSettings.chain.record_every: the trace is recorded by search "
                    f"'anneal' only, got {self.chain.record_every!r} with {self.search!r}"
                )

    def replace(self, **changes) -> PlanSettings:
        return dataclasses.replace(self, **changes)


class PlanResult(NamedTuple):
    """Per-chain results of :func:`plan`, leading axis C = n_chains (``(O, C)`` for O objects).

    best_x (C, n) (the configuration: wrist pose and joint angles, whatever the posture space
    searched, :meth:`atr_jax.planning.anneal.SearchSpace.configuration`), best_energy (C,) (+inf if no
    legal state was found), final_x (C, n) (a configuration too),
    final_energy (C,), accept_rate (C,) = accepted / legal iterations, legal_rate (C,) =
    legal / all iterations, steps_to_threshold (C,) int32 (the legal iteration, 1-based, after
    which best_energy first fell below threshold; ``n_steps``, the budget, where it never
    did), reached_threshold (C,) bool, k_final (C,) int32 GraspIt counter at the end (K0 +
    n_legal), trace (C, n_steps // record_every) best energy every record_every legal
    iterations, n_draws (C,) int32 neighbours drawn (:class:`atr_jax.planning.anneal.AnnealState`; with
    one try per turn the planning loop of a chunk runs as many turns as the largest
    ``n_draws`` in it), n_legal (C,) int32 legal iterations (``n_steps`` unless the draw cap
    ended the chain), n_iterations (C,) int32 iterations run, failed ones included.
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


# ----------------------------------------------------------------------------- the programs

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


_STATIC = ("fn_static", "program")


class _Program(NamedTuple):
    """The static settings of a chunk program (hashable)."""

    chain: anneal.ChainSettings
    fused: bool
    search: str
    refine: refine.RefineSettings


def _plan_chunk_body(keys, fn_dynamic, space, params, threshold, *, fn_static, program):
    chain, fused, search, refine_settings = program
    fns = _combine(fn_dynamic, fn_static)
    energy_fn, objective_fn = fns if search != "anneal" else (fns, None)
    if search == "refine":
        return _multistart_chunk(
            keys, energy_fn, objective_fn, space, threshold, chain, refine_settings
        )
    run = native.run if fused else anneal.run
    if search == "anneal+refine":  # the budget's last refine_settings.n_steps steps refine
        chain = chain.replace(n_steps=chain.n_steps - refine_settings.n_steps)

    def one(key, space, params, threshold):
        return run(key, energy_fn, space, params, threshold, chain)

    # the one place where the chain axis is added.
    state, trace = jax.vmap(one, in_axes=(0, None, None, None))(keys, space, params, threshold)
    reached = state.steps_to_threshold >= 0
    res = PlanResult(
        best_x=jax.vmap(space.configuration)(state.best_x),
        best_energy=state.best_energy,
        final_x=jax.vmap(space.configuration)(state.x),
        final_energy=state.energy,
        accept_rate=state.n_accept.astype(jnp.float32)
        / jnp.maximum(state.n_legal, 1).astype(jnp.float32),
        legal_rate=state.n_legal.astype(jnp.float32)
        / jnp.maximum(state.step, 1).astype(jnp.float32),
        steps_to_threshold=jnp.where(reached, state.steps_to_threshold, chain.n_steps),
        reached_threshold=reached,
        k_final=state.k,
        trace=trace,
        n_draws=state.n_draws,
        n_legal=state.n_legal,
        n_iterations=state.step,
    )
    if search == "anneal+refine":
        res = _refine_chunk(res, energy_fn, objective_fn, space, threshold, chain, refine_settings)
    return res


def _refine_chunk(res: PlanResult, energy_fn, objective_fn, space, threshold, chain, settings):
    """The annealed chains of ``res`` refined (:func:`atr_jax.planning.refine.refine`): their best
    states and energies, and the threshold step where the refinement reached it first."""

    def one(x, e, threshold):
        return refine.refine(energy_fn, objective_fn, x, e, space, settings, threshold)

    d = jax.vmap(one, in_axes=(0, 0, None))(res.best_x, res.best_energy, threshold)
    late = ~res.reached_threshold & (d.steps_to_threshold >= 0)
    n = settings.n_steps
    budget = chain.n_steps + n  # the annealing's steps, then the refinement's
    steps = jnp.where(res.reached_threshold, res.steps_to_threshold, budget)
    return res._replace(
        best_x=d.best_x,
        best_energy=d.best_energy,
        steps_to_threshold=jnp.where(late, chain.n_steps + d.steps_to_threshold, steps),
        reached_threshold=res.reached_threshold | late,
        n_draws=res.n_draws + n + 1,  # the refinement's steps and its re-check
        n_legal=res.n_legal + n,
        n_iterations=res.n_iterations + n,
    )


def _multistart_chunk(keys, energy_fn, objective_fn, space, threshold, chain, settings):
    """:func:`atr_jax.planning.refine.multistart` for every chain of a chunk, as a :class:`PlanResult`."""

    def one(key, threshold):
        return refine.multistart(
            key, energy_fn, objective_fn, space, chain.n_steps, settings, threshold
        )

    d, n_eval = jax.vmap(one, in_axes=(0, None))(keys, threshold)
    reached = d.steps_to_threshold >= 0
    steps = refine.n_restarts(chain.n_steps, settings) * settings.n_steps
    count = jnp.full(keys.shape, steps, jnp.int32)
    ones = jnp.ones(keys.shape, jnp.float32)
    return PlanResult(
        best_x=d.best_x,
        best_energy=d.best_energy,
        final_x=d.best_x,
        final_energy=d.best_energy,
        accept_rate=ones,
        legal_rate=ones,
        steps_to_threshold=jnp.where(reached, d.steps_to_threshold, chain.n_steps),
        reached_threshold=reached,
        k_final=count + jnp.asarray(anneal.K0, jnp.int32),
        trace=jnp.zeros((*keys.shape, 0), jnp.float32),
        n_draws=n_eval,
        n_legal=count,
        n_iterations=count,
    )


_plan_chunk = jax.jit(_plan_chunk_body, static_argnames=_STATIC)


@functools.partial(jax.jit, static_argnames=_STATIC)
def _plan_chunk_objects(keys, fn_dynamic, space, params, threshold, *, fn_static, program):
    # The object axis: every array of the energy function (the stacked scenes) and the keys
    # carry a leading object axis; one program plans the chains of every object at once.
    body = functools.partial(_plan_chunk_body, fn_static=fn_static, program=program)
    return jax.vmap(body, in_axes=(0, 0, None, None, None))(
        keys, fn_dynamic, space, params, threshold
    )


@functools.partial(jax.jit, static_argnames=_STATIC)
def _plan_chunk_entries(keys, fn_dynamic, space, params, threshold, *, fn_static, program):
    # The entry axis: as the object axis, and each entry has its own search space (its
    # design's joint limits) and threshold, e.g. (replicate, object) pairs of a batched sweep.
    body = functools.partial(_plan_chunk_body, fn_static=fn_static, program=program)
    return jax.vmap(body, in_axes=(0, 0, 0, None, 0))(keys, fn_dynamic, space, params, threshold)


# ----------------------------------------------------------------------------- chunks, devices


class _Prepared(NamedTuple):
    fn: Any  # the jitted chunk program
    args: tuple  # its array arguments after the keys
    static: dict  # its static arguments
    chunk_keys: Any  # (start, chunk) -> (placed keys of the chunk, real chains in it)
    chunk: int
    axis: int  # the chain axis of keys and results


def _n_objects(key: jax.Array) -> int | None:
    """None for one typed key (one object), ``O`` for a ``(O,)`` batch of typed keys."""
    if not jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        raise ValueError(f"plan: key must be a typed key (jax.random.key), got dtype {key.dtype}")
    if key.ndim > 1:
        raise ValueError(f"plan: key must have shape () or (O,), got {key.shape}")
    return key.shape[0] if key.ndim == 1 else None


def _first_device(mesh):
    """This process's first device of ``mesh`` (default: its first local device)."""
    if mesh is None:
        return jax.local_devices()[0]
    me = jax.process_index()
    return next(d for d in np.ravel(mesh.devices) if d.process_index == me)


def _entry_threshold(key, space, settings: PlanSettings, thresholds):
    """The ``(O,)`` thresholds of the entry mode (per-entry spaces), else None."""
    n_obj = _n_objects(key)
    if n_obj is None or jnp.ndim(space.lower) != 2:
        if thresholds is not None:
            raise ValueError("plan: thresholds are per entry: they need (O,) keys and spaces")
        return None
    if space.lower.shape[0] != n_obj:
        raise ValueError(f"plan: {space.lower.shape[0]} search spaces for {n_obj} keys")
    t = settings.threshold if thresholds is None else thresholds
    return jnp.broadcast_to(jnp.asarray(t, jnp.float32), (n_obj,))


def _prepare(
    key,
    energy_fn,
    space,
    settings: PlanSettings,
    mesh,
    params=None,
    thresholds=None,
    objective_fn=None,
):
    """Keys, placement and the chunk choice of :func:`plan` (same arguments)."""
    if settings.search != "anneal":
        if objective_fn is None:
            raise ValueError(
                f"plan: search {settings.search!r} needs objective_fn (refine.objective_fn)"
            )
        energy_fn = (energy_fn, objective_fn)
    n_chains = settings.n_chains
    objects = _n_objects(key) is not None
    entry_threshold = _entry_threshold(key, space, settings, thresholds)
    params = anneal.AnnealParams() if params is None else params
    if objects:
        chain_keys = jax.vmap(lambda k: jax.random.split(k, n_chains))(key)  # (O, C)
    else:
        chain_keys = jax.random.split(key, n_chains)
    n_dev = 1 if mesh is None else int(mesh.shape[parallel.AXIS])
    fn_dynamic, fn_static = _partition(energy_fn)
    threshold = jnp.asarray(settings.threshold, jnp.float32)
    if entry_threshold is not None:
        threshold = entry_threshold
    if mesh is not None:
        from jax.sharding import NamedSharding, PartitionSpec

        replicated = NamedSharding(mesh, PartitionSpec())
        space, params, threshold, fn_dynamic = jax.device_put(
            (space, params, threshold, fn_dynamic), replicated
        )
        chain_sharding = NamedSharding(
            mesh, PartitionSpec(None, parallel.AXIS) if objects else PartitionSpec(parallel.AXIS)
        )
    program = _Program(
        settings.chain, settings.planner == "fused", settings.search, settings.refine
    )
    static = dict(fn_static=fn_static, program=program)
    ax = 1 if objects else 0  # the chain axis
    fn = _plan_chunk_objects if objects else _plan_chunk
    if entry_threshold is not None:
        fn = _plan_chunk_entries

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

    args = (fn_dynamic, space, params, threshold)
    if settings.chunk_size == "auto":  # the largest chunk whose compiled program fits the budget
        budget = settings.memory_budget
        if budget is None:
            budget = parallel.device_memory_budget(_first_device(mesh))

        def bytes_at(c):
            lowered = fn.lower(chunk_keys(0, c)[0], *args, **static)
            return parallel.program_bytes(lowered.compile())

        chunk = parallel.choose_chunk(bytes_at, n_chains, budget, n_dev, what="plan")
    else:
        chunk = n_chains if settings.chunk_size is None else min(settings.chunk_size, n_chains)
        chunk = -(-chunk // n_dev) * n_dev  # a multiple of the mesh size
    return _Prepared(fn, args, static, chunk_keys, chunk, ax)


def plan(
    key: jax.Array,
    energy_fn,
    space: anneal.SearchSpace,
    settings: PlanSettings,
    mesh: Any = None,
    *,
    params: anneal.AnnealParams | None = None,
    thresholds: jax.Array | None = None,
    objective_fn=None,
) -> PlanResult:
    """Run ``settings.n_chains`` independent GraspIt annealing chains (:func:`atr_jax.planning.anneal.run`),
    or the gradient searches of ``settings.search``.

    Args:
      key: a typed key, or a ``(O,)`` batch of them to plan O objects in ONE program (on a GPU
        that divides the sequential loop turns by O). Chain ``i`` (of object ``o``) uses
        ``jax.random.split(key[o], n_chains)[i]``, made before chunking, as a per-object call
        would. The key's shape alone says how many objects there are, so it cannot disagree
        with a separate flag.
      energy_fn: ``x (n,) -> (energy (), legal () bool)`` for one state, closing over the scene;
        with O objects every array leaf has a leading axis O (stacked same-shaped scenes).
        Pass the same object across calls to reuse compilations; a ``jax.tree_util.Partial``
        has its array leaves traced (a new scene of the same shapes does not recompile).
      space: :class:`atr_jax.planning.anneal.SearchSpace`.
      settings: :class:`PlanSettings`.
      mesh: optional ``jax.sharding.Mesh`` (:func:`atr_jax.util.parallel.chain_mesh`); the chains
        are sharded along its ``"chains"`` axis.
      params: :class:`atr_jax.planning.anneal.AnnealParams` (GraspIt's by default), traced.
      thresholds: with ``(O,)`` keys and a per-entry ``space`` (every field ``(O, n)``: each
        entry its own joint limits, e.g. the (replicate, object) pairs of a batched sweep),
        each entry's threshold ``(O,)`` (default: ``settings.threshold`` for all). Entry ``o``
        gets the chains of a one-object call with its key, space and threshold.
      objective_fn: for ``settings.search`` other than ``"anneal"``: the differentiable
        ``x -> (value, (energy, legal))`` that the gradient steps descend, closing over the same
        scene(s) as ``energy_fn`` (:func:`atr_jax.planning.refine.objective_fn`).

    Returns:
      :class:`PlanResult` with leading axis ``n_chains`` (``(O, n_chains)`` for O objects),
      the same on every process of a multi-process mesh.

    Called with many shapes in one process, it keeps a bounded number of compiled programs
    alive (:func:`atr_jax.util.parallel.bound_programs`).
    """
    parallel.bound_programs(_plan_chunk, _plan_chunk_objects, _plan_chunk_entries)
    p = _prepare(key, energy_fn, space, settings, mesh, params, thresholds, objective_fn)
    outs = []
    ax = p.axis
    for start in range(0, settings.n_chains, p.chunk):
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


def plan_chunk_size(
    key: jax.Array, energy_fn, space, settings: PlanSettings, mesh=None, objective_fn=None
) -> int:
    """The chunk :func:`plan` would use with the same arguments (the annealing parameters do
    not change it), without running anything (``chunk_size="auto"`` compiles the program to
    measure it; the compilation is cached). Raises :class:`atr_jax.util.parallel.DoesNotFit` where
    :func:`plan` would."""
    return _prepare(key, energy_fn, space, settings, mesh, objective_fn=objective_fn).chunk


def resolve_planner(planner: str = "auto", mesh: Any = None, hand: Any = None) -> str:
    """``"xla"`` or ``"fused"`` for a config's ``planner`` on the devices of ``mesh`` (default:
    JAX's). ``"auto"`` is ``"fused"`` on one device where the native kernel builds (measured
    5-7x faster than the XLA planner on a CPU and 3.8x on an H100: ``benchmarks/RESULTS.md``)
    and ``"xla"`` on a mesh of several devices, which shards only the XLA planner. ``"fused"``
    where the kernel cannot build raises :class:`atr_jax.planning.native.NativeUnavailable` with the
    reason. A hand (``hand``: a :class:`~atr_jax.model.mjcf_hand.HandSpec`, None for the paper
    hand) too big for the native kernel (:func:`atr_jax.planning.native.hand_too_big`) plans with
    ``"xla"`` under ``"auto"``, and ``"fused"`` is refused for it (``ValueError``)."""
    if planner not in (*PLANNERS, "auto"):
        raise ValueError(f"planner: must be one of {(*PLANNERS, 'auto')}, got {planner!r}")
    backend = (jax.devices()[0] if mesh is None else np.ravel(mesh.devices)[0]).platform
    sharded = mesh is not None and mesh.size > 1
    if planner == "fused" and sharded:
        raise ValueError(
            "planner: 'fused' does not shard its chains over a mesh of several devices (its "
            "custom call would run every chain on every device); use planner = 'xla' there"
        )
    if planner == "xla" or (planner == "auto" and sharded):
        return "xla"
    too_big = native.hand_too_big(hand)
    if too_big is not None:
        if planner == "fused":
            raise ValueError(f"planner: 'fused' {too_big}; use planner = 'xla' for this hand")
        return "xla"
    why = native.why_unavailable(backend)
    if planner == "fused" and why is not None:
        raise native.NativeUnavailable(why)
    return "fused" if why is None else "xla"


def auto_tries_per_turn(mesh: Any = None, n_tries: int = 11) -> int:
    """The ``tries_per_turn`` that plans fastest on the devices of ``mesh`` (default: JAX's
    default devices): 1 on a CPU, where a loop turn costs in proportion to the states it
    evaluates, so tries past the first legal one are wasted work; ``n_tries`` elsewhere, where
    the paper's program is latency-bound (a turn of 11x the states costs far less than 11
    turns) and one try per turn would run as many turns per iteration as the slowest chain
    has draws. Measurements: ``benchmarks/RESULTS.md`` (tries per loop turn)."""
    dev = jax.devices()[0] if mesh is None else np.ravel(mesh.devices)[0]
    return 1 if dev.platform == "cpu" else int(n_tries)


__all__ = [
    "SEARCHES",
    "PlanResult",
    "PlanSettings",
    "auto_tries_per_turn",
    "plan",
    "plan_chunk_size",
    "resolve_planner",
]
