"""One object, one design: plan -> best preshapes -> autograsp -> epsilon -> prune -> rank
(paper Sec. IV-A/IV-B).

:func:`evaluate_object` runs ``n_chains`` annealing chains (each chain's best legal state is one
*planned grasp*, GraspIt's "100 grasps per object"), closes every preshape with autograsp,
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

from atr_jax import anneal, autograsp, energy, quality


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


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Static sizes of one evaluation.

    Attributes:
      n_chains: planned grasps per object (paper: 100).
      n_steps: annealing iterations per chain (paper preset: 95,000 = GraspIt's 125,000-step
        counter, which starts at K0 = 30,000; see :func:`atr_jax.anneal.graspit_steps`).
      top_k: kept grasps per object (paper: 10).
      chunk_size: chains (and grasps) per jitted call (bounded memory): an int, None = all at
        once, or "auto" = the largest that fits ``memory_budget`` (XLA's memory analysis of
        the compiled programs; :class:`atr_jax.parallel.DoesNotFit` before anything runs when
        even one chain per device does not fit).
      memory_budget: device bytes for ``chunk_size="auto"`` (None: 90 % of the free memory).
      threshold: "satisfactory" contact energy (paper: 15.0).
      init: the chains' initial state: "random_legal" (uniform, first legal of 32 draws),
        "random" or "default" (GraspIt's).
      solution: which joint values a kept grasp contributes to the utility index: "grasp"
        (after autograsp, default) or "preshape" (the planned state).
      tries_per_turn: neighbours each chain evaluates per planning loop turn (same results for
        every value); None or 0 = :func:`atr_jax.anneal.auto_tries_per_turn` of the device.
    """

    n_chains: int = 64
    n_steps: int = 5000
    top_k: int = 10
    chunk_size: int | str | None = None
    memory_budget: int | None = None
    threshold: float = 15.0
    init: str = "random_legal"
    solution: str = "grasp"
    tries_per_turn: int | None = None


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
    n_draws (N,) int neighbours each chain drew, n_legal (N,) int its legal iterations (the
    budget unless the draw cap ended it), n_iterations (N,) int its iterations, failed ones
    included (:class:`atr_jax.anneal.PlanResult`);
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
    return grasps, quality.epsilon(w, m)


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
    from atr_jax import parallel

    budget = parallel.device_memory_budget() if memory_budget is None else memory_budget

    def bytes_at(c):
        lowered = grasp_and_score.lower(scene, _pad_rows(x, 0, c), lower, upper, params)
        return parallel.program_bytes(lowered.compile())

    return parallel.choose_chunk(bytes_at, n, budget, what="autograsp")


def grasp_in_chunks(scene, x, lower, upper, params, chunk_size=None, memory_budget=None):
    """:func:`grasp_and_score` over ``x (N, 30)`` in chunks of ``chunk_size`` rows (None: all;
    "auto": the largest chunk whose compiled program fits ``memory_budget`` bytes, default
    90 % of the free device memory). The last chunk is padded, so one compilation serves all."""
    n = x.shape[0]
    chunk = _grasp_chunk(scene, x, lower, upper, params, chunk_size, memory_budget)
    if chunk >= n:
        return grasp_and_score(scene, x, lower, upper, params)
    outs = [
        grasp_and_score(scene, _pad_rows(x, s, chunk), lower, upper, params)
        for s in range(0, n, chunk)
    ]
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a)[:n], *outs)


def _objects_energy_fn(scenes, lower, upper) -> jax.tree_util.Partial:
    """:func:`energy_fn` over stacked same-shaped scenes (a leading object axis everywhere)."""
    from atr_jax import scene as scene_lib

    n_obj = len(scenes)
    return energy_fn(
        scene_lib.stack_scenes(scenes),
        jnp.broadcast_to(lower, (n_obj, lower.shape[0])),
        jnp.broadcast_to(upper, (n_obj, upper.shape[0])),
    )


def check_memory(scenes, lower, upper, config: EvalConfig, mesh=None, batch_objects=False):
    """Resolve ``config.chunk_size="auto"`` to ints before a run starts (compiling the planner
    and the grasp program; the compilations are cached for the run). Returns ``config`` with
    ``chunk_size`` an int (or unchanged when it is not "auto"). Raises
    :class:`atr_jax.parallel.DoesNotFit` when the run cannot fit the device."""
    if config.chunk_size != "auto":
        return config
    key = jax.random.key(0)
    if batch_objects:
        fn = _objects_energy_fn(scenes, lower, upper)
        key = jax.random.split(key, len(scenes))
    else:
        fn = energy_fn(scenes[0], lower, upper)
    chunk = anneal.plan_chunk_size(
        key, fn, **_plan_kwargs(config, lower, upper, None, mesh), objects=batch_objects
    )
    x = jnp.zeros((config.n_chains, anneal.N_STATE), jnp.float32)
    grasp_chunk = _grasp_chunk(
        scenes[0], x, lower, upper, autograsp.AutograspParams(), "auto", config.memory_budget
    )
    return dataclasses.replace(config, chunk_size=min(chunk, grasp_chunk))


def rank(energies: np.ndarray, eps: np.ndarray, top_k: int) -> np.ndarray:
    """Indices ``(top_k,)`` of the best force-closure grasps: epsilon > 0, then lowest energy,
    then highest epsilon; -1 pads when fewer qualify."""
    ok = np.nonzero((eps > 0) & np.isfinite(energies))[0]
    order = ok[np.lexsort((-eps[ok], energies[ok]))][:top_k]
    return np.concatenate([order, -np.ones(top_k - len(order), np.int64)])


def evaluate_object(
    key: jax.Array,
    scene,
    lower: jax.Array,
    upper: jax.Array,
    config: EvalConfig = EvalConfig(),
    anneal_params: anneal.AnnealParams | None = None,
    grasp_params: autograsp.AutograspParams | None = None,
    mesh=None,
) -> ObjectResult:
    """Plan, grasp, score, prune and rank for one object (see the module docstring)."""
    t0 = time.perf_counter()
    plan = anneal.plan(
        key,
        energy_fn(scene, lower, upper),
        **_plan_kwargs(config, lower, upper, anneal_params, mesh),
    )
    jax.block_until_ready(plan.best_x)
    return _finish(scene, plan, lower, upper, config, grasp_params, time.perf_counter() - t0)


def _plan_kwargs(config: EvalConfig, lower, upper, anneal_params, mesh) -> dict:
    return dict(
        space=anneal.search_space(_LimitsView(lower, upper)),
        n_chains=config.n_chains,
        n_steps=config.n_steps,
        params=anneal_params,
        chunk_size=config.chunk_size,
        threshold=config.threshold,
        init=config.init,
        mesh=mesh,
        memory_budget=config.memory_budget,
        tries_per_turn=config.tries_per_turn or anneal.auto_tries_per_turn(mesh),
    )


def evaluate_objects(
    keys: list,
    scenes: list,
    lower: jax.Array,
    upper: jax.Array,
    config: EvalConfig = EvalConfig(),
    anneal_params: anneal.AnnealParams | None = None,
    grasp_params: autograsp.AutograspParams | None = None,
    mesh=None,
) -> list[ObjectResult]:
    """:func:`evaluate_object` for several same-shaped scenes, planned in ONE program (the
    object axis is vmapped: on a GPU one loop turn serves every object's chains). Object ``o``
    gets the same chains as ``evaluate_object(keys[o], scenes[o], ...)``. Each result's
    ``timings["plan"]`` is the shared planning time divided evenly between the objects."""
    n_obj = len(scenes)
    t0 = time.perf_counter()
    plan = anneal.plan(
        jnp.stack(keys),
        _objects_energy_fn(scenes, lower, upper),
        **_plan_kwargs(config, lower, upper, anneal_params, mesh),
        objects=True,
    )
    jax.block_until_ready(plan.best_x)
    share = (time.perf_counter() - t0) / n_obj
    return [
        _finish(
            sc,
            jax.tree_util.tree_map(lambda a, o=o: a[o], plan),
            lower,
            upper,
            config,
            grasp_params,
            share,
        )
        for o, sc in enumerate(scenes)
    ]


def _finish(
    scene, plan, lower, upper, config: EvalConfig, grasp_params, plan_seconds: float
) -> ObjectResult:
    """Autograsp, epsilon, exact re-scoring, pruning and ranking of one object's plan."""
    grasp_params = autograsp.AutograspParams() if grasp_params is None else grasp_params
    best_x = plan.best_x
    t1 = time.perf_counter()
    grasps, eps = grasp_in_chunks(
        scene, best_x, lower, upper, grasp_params, config.chunk_size, config.memory_budget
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
        n_draws=np.asarray(plan.n_draws),
        n_legal=np.asarray(plan.n_legal),
        n_iterations=np.asarray(plan.n_iterations),
        timings={"plan": plan_seconds, "grasp": t2 - t1, "rank": t3 - t2},
    )


class _LimitsView(NamedTuple):
    """Duck-typed design (``lower``/``upper``) for :func:`atr_jax.anneal.search_space`."""

    lower: jax.Array
    upper: jax.Array


__all__ = [
    "EvalConfig",
    "ObjectResult",
    "evaluate_object",
    "evaluate_objects",
    "energy_fn",
    "grasp_and_score",
    "rank",
    "state_energy",
]
