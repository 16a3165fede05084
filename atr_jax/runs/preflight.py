"""Whether a run's hand and objects can be planned with, before planning: ``atr-jax check``.

Planning needs legal states: no self-collision (the hand's own test, the self-collision matrix
of an MJCF hand, :mod:`atr_jax.model.self_collision`, refused at import when no sampled posture is
legal) and no penetration of the object or its obstacles. :func:`object_placements` draws
random states of the planner's own search space (wrist pose in GraspIt's box about the object,
joints uniform in the design's limits, the run's posture space) and counts the legal ones with
the planner's own legality test on the object's compiled scene. An object with none (a mesh in
the wrong units that fills the box, obstacles that enclose it) cannot be planned;
:func:`check` says so before a long run would find out.

:func:`refusals` holds the cheap checks that ``atr-jax run`` applies too, before its set-up:
fewer than :data:`MIN_CONTACTS` contact sites (a force-closure grasp of hard-finger point
contacts with friction needs three non-collinear contacts: the wrenches of two span no torque
about the line through them), no closing velocity, or an object far larger or smaller than
the hand (its largest side against the hand's at the initial posture: beyond
:data:`SIZE_REFUSE` a refusal, beyond :data:`SIZE_WARN` a warning).
"""

from __future__ import annotations

import math
from pathlib import Path

import jax
import mujoco
import numpy as np

from atr_jax.atr.config import RunConfig
from atr_jax.grasp import evaluate
from atr_jax.model import hand_model, objects
from atr_jax.model import scene as scene_lib
from atr_jax.planning import anneal

DEFAULT_PLACEMENTS = 256
MIN_CONTACTS = 3  # contact sites a force-closure grasp needs (point contacts with friction)
SIZE_WARN = (0.1, 5.0)  # object's largest side / the hand's: outside, a warning
SIZE_REFUSE = (0.02, 20.0)  # outside, a refusal


def hand_facts(hand: hand_model.HandModel) -> dict:
    """What a run uses of ``hand``: per DOF its kind, range and initial value (degrees for a
    hinge, millimetres for a slide) and closing velocity; the contact sites and their bodies;
    the hand's largest side (m) at its initial posture (the bounding box of its geoms)."""
    model = hand.spec(free_wrist=False).compile()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("init").id)
    mujoco.mj_forward(model, data)
    dofs = []
    d = hand.design
    for k, name in enumerate(d.names):
        j = model.joint(name)
        slide = int(model.jnt_type[j.id]) == mujoco.mjtJoint.mjJNT_SLIDE
        f = 1e3 if slide else 180.0 / math.pi
        dofs.append(
            {
                "name": name,
                "kind": "slide" if slide else "hinge",
                "unit": "mm" if slide else "deg",
                "lower": float(d.lower[k]) * f,
                "upper": float(d.upper[k]) * f,
                "init": float(d.init[k]) * f,
                "close_velocity": float(hand.close_velocity[k]),
            }
        )
    names = (
        hand.sites if hand.sites is not None else [model.site(i).name for i in range(model.nsite)]
    )
    sites = [[n, model.body(int(model.site_bodyid[model.site(n).id])).name] for n in names]
    real = model.geom_rbound > 0  # planes have none
    lo = (data.geom_xpos - model.geom_rbound[:, None])[real].min(axis=0)
    hi = (data.geom_xpos + model.geom_rbound[:, None])[real].max(axis=0)
    return {"dofs": dofs, "sites": sites, "size_m": float(np.max(hi - lo))}


def refusals(config: RunConfig, hand=None) -> tuple[list[str], list[str], dict]:
    """The cheap checks of a run: ``(errors, warnings, facts)``, each error one line naming
    the field (a run would be meaningless), each warning one line (it may be); ``facts``:
    ``{"hand": hand_facts(...), "objects": {name: objects.entry_facts(...)}}``. ``hand``: the
    loaded hand (default: ``hand_model.load(config.hand)``, cached)."""
    hand = hand_model.load(config.hand) if hand is None else hand
    facts = {"hand": hand_facts(hand), "objects": {}}
    errors, warns = [], []
    where = "hand.contacts" if config.hand is not None else "hand"
    what = f"{config.hand.contacts!r} in {Path(config.hand.mjcf).name}" if config.hand else ""
    sites = facts["hand"]["sites"]
    if len(sites) < MIN_CONTACTS:
        listed = ", ".join(s for s, _ in sites) or "none"
        errors.append(
            f"{where}: {what} selects {len(sites)} contact site(s) ({listed}); a force-closure "
            f"grasp needs at least {MIN_CONTACTS} contacts: select more sites"
        )
    elif len({b for _, b in sites}) < 2:
        warns.append(
            f"{where}: every contact site is on body {sites[0][1]!r}: the contact energy pulls "
            "one link to the object"
        )
    if not any(d["close_velocity"] != 0 for d in facts["hand"]["dofs"]):
        errors.append("hand.close: no joint has a closing velocity (autograsp closes nothing)")
    span = facts["hand"]["size_m"]
    for i, entry in enumerate(config.objects):
        o = objects.entry_facts(entry)
        facts["objects"][o["name"]] = o
        ratio = max(o["extents"]) / span
        field = f"config.objects[{i}]" + ("" if isinstance(entry, str) else ".mesh")
        line = (
            f"{field}: object {o['name']!r} is {1e3 * max(o['extents']):.4g} mm across, "
            f"{ratio:.3g} x the hand's {1e3 * span:.4g} mm"
        )
        if not SIZE_REFUSE[0] <= ratio <= SIZE_REFUSE[1]:
            errors.append(f"{line} (its units or scale?)")
        elif not SIZE_WARN[0] <= ratio <= SIZE_WARN[1]:
            warns.append(line)
    return errors, warns, facts


def refuse(config: RunConfig, log=None) -> None:
    """:func:`refusals`: raise ``ValueError`` with the first error; pass each warning to
    ``log`` (default: none shown)."""
    errors, warns, _ = refusals(config)
    for w in warns:
        if log is not None:
            log(w)
    if errors:
        raise ValueError(errors[0])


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
    errors, warns, facts = refusals(config, hand)
    out = {"hand": hand.describe(), "facts": facts, "objects": {}, "failing": []}
    out.update(errors=errors, warnings=warns)
    if errors:  # no placements: the run would be meaningless anyway
        return out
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
    facts = result.get("facts")
    if facts:
        lines += facts_markdown(facts)
    for w in result.get("warnings", ()):
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def facts_markdown(facts: dict) -> list[str]:
    """The DOFs, contact sites and objects of :func:`refusals`' ``facts`` as text lines."""
    h = facts["hand"]
    lines = ["", f"hand size (largest side at the initial posture): {1e3 * h['size_m']:.1f} mm", ""]
    lines += ["| DOF | kind | range | initial | closing velocity |", "|---|---|---|---|---|"]
    for d in h["dofs"]:
        u = d["unit"]
        lines.append(
            f"| {d['name']} | {d['kind']} | {d['lower']:.1f} .. {d['upper']:.1f} {u} | "
            f"{d['init']:.1f} {u} | {d['close_velocity']:g} |"
        )
    bodies: dict[str, list[str]] = {}
    for site, body in h["sites"]:
        bodies.setdefault(body, []).append(site)
    lines += ["", f"contact sites: {len(h['sites'])} on {len(bodies)} bodies"]
    lines += [f"  {b}: {', '.join(s)}" for b, s in bodies.items()]
    lines += ["", "| object | size (mm) | mass (kg) |", "|---|---|---|"]
    for name, o in facts["objects"].items():
        size = " x ".join(f"{1e3 * e:.1f}" for e in o["extents"])
        lines.append(f"| {name} | {size} | {o['mass']:g} |")
    return lines


__all__ = [
    "DEFAULT_PLACEMENTS",
    "MIN_CONTACTS",
    "SIZE_REFUSE",
    "SIZE_WARN",
    "check",
    "facts_markdown",
    "hand_facts",
    "markdown",
    "object_placements",
    "refusals",
    "refuse",
]
