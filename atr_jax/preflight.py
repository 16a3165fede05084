"""Whether a run's hand and objects can be planned with, before planning: ``atr-jax check``.

Planning needs legal states: no self-collision (the hand's own test, the self-collision matrix
of an MJCF hand, :mod:`atr_jax.self_collision`, refused at import when no sampled posture is
legal) and no penetration of the object or its obstacles. :func:`object_placements` draws
random states of the planner's own search space (wrist pose in GraspIt's box about the object,
joints uniform in the design's limits, the run's posture space) and counts the legal ones with
the planner's own legality test on the object's compiled scene. An object with none (a mesh in
the wrong units that fills the box, obstacles that enclose it) cannot be planned;
:func:`check` says so before a long run would find out.
"""

from __future__ import annotations

import jax
import numpy as np

from atr_jax import anneal, evaluate, hand_model, objects
from atr_jax import scene as scene_lib
from atr_jax.config import RunConfig

DEFAULT_PLACEMENTS = 256


def object_placements(scene, design, posture: str = "dof", n: int = DEFAULT_PLACEMENTS, seed=0):
    """``(n_legal, best_energy)`` of ``n`` random states of the search space about ``scene``'s
    object (``best_energy``: the lowest contact energy among the legal ones, ``None`` when none
    is legal)."""
    space = anneal.search_space(design, posture=posture)
    keys = jax.random.split(jax.random.key(seed), n)
    xs = jax.vmap(lambda k: space.configuration(anneal.initial_state(k, space, "random")))(keys)
    fn = evaluate.energy_fn(scene, design.lower, design.upper)
    energy, legal = jax.jit(jax.vmap(lambda f, x: f(x), in_axes=(None, 0)))(fn, xs)
    energy, legal = np.asarray(energy, np.float64), np.asarray(legal, bool)
    return int(legal.sum()), (float(energy[legal].min()) if legal.any() else None)


def check(config: RunConfig, n: int = DEFAULT_PLACEMENTS, seed: int = 0) -> dict:
    """The hand (its description, with the self-collision matrix of an MJCF hand) and, per
    object, the legal share of ``n`` random placements: ``{"hand", "objects": {name: {"n",
    "n_legal", "best_energy"}}, "failing": [names with no legal placement]}``."""
    config = config.validate()
    objects.check_entries(config.objects)
    hand = hand_model.load(config.hand)
    out = {"hand": hand.describe(), "objects": {}, "failing": []}
    for entry, name in zip(config.objects, config.object_names, strict=True):
        obj = objects.load_entry(entry, friction=config.friction or None)
        scene = scene_lib.compile_scene(hand.design, obj, hand).scene
        n_legal, best = object_placements(scene, hand.design, config.posture, n, seed)
        out["objects"][name] = {"n": n, "n_legal": n_legal, "best_energy": best}
        if n_legal == 0:
            out["failing"].append(name)
    return out


def markdown(result: dict) -> str:
    """The check as text: the hand, its self-collision matrix summary, the placements table."""
    h = result["hand"]
    lines = [f"hand: {h.get('name')} ({len(h['dof_names'])} DOFs)"]
    sc = h.get("self_collision")
    if sc:
        pairs = sc["pairs"]
        tested = [p for p in pairs if p["tested"]]
        dropped = [p for p in pairs if not p["tested"]]
        lines.append(
            f"self-collision matrix: {len(pairs)} body pairs, {len(tested)} tested, "
            f"{len(dropped)} not; {sc['n_legal']} of {sc['n_samples']} random postures legal"
        )
        for p in dropped:
            lines.append(f"  not tested: {p['bodies'][0]} - {p['bodies'][1]} ({p['reason']})")
    else:
        lines.append("self-collision: the built-in hand's test (links of different fingers)")
    lines += ["", "| object | legal random placements | lowest energy |", "|---|---|---|"]
    for name, o in result["objects"].items():
        best = "-" if o["best_energy"] is None else f"{o['best_energy']:.1f}"
        lines.append(f"| {name} | {o['n_legal']} / {o['n']} | {best} |")
    return "\n".join(lines)


__all__ = ["DEFAULT_PLACEMENTS", "check", "markdown", "object_placements"]
