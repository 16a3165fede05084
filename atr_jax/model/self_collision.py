"""The self-collision matrix of a hand: every body pair classified on sampled postures by MuJoCo.

As MoveIt's setup assistant does, :func:`build` samples postures (uniform in the joint
ranges, seeded) and asks MuJoCo (``mj_kinematics`` + ``mj_collision``, penetration ``dist <
0``) which body pairs of the palm's subtree touch. Each pair of bodies with collision geoms gets
one entry:

* **Pairs MuJoCo never tests** (the entry's ``reason``, ``tested = False``): one rigid body
  (both welded to one jointed body), parent and child after welding (MuJoCo's parent filter,
  unless ``<option><flag filterparent="disable"/>``), an ``<exclude>``, or no geom pair whose
  ``contype``/``conaffinity`` match (``contype1 & conaffinity2 || contype2 & conaffinity1``).
  An explicit ``<contact><pair>`` makes its geoms' bodies a tested pair whatever the filters.
  The palm is treated as free (the wrist pose moves it), so a palm welded to the world in the
  file is still filtered against its children, as MuJoCo filters a free palm.
* **Always in contact** (in contact in at least :data:`ALWAYS` of the samples): dropped from the
  legality test (``reason = "always in contact"``), with a warning giving the ``<exclude>``
  line that says so in the file.
* **Never in contact** on the samples and **sometimes in contact**: tested (kept, since a few
  thousand samples do not prove a pair can never touch).
* ``hand.drop_pairs`` drops pairs (``reason = "hand.drop_pairs"``); ``hand.keep_pairs`` tests
  pairs that would be dropped as always in contact (``reason = "hand.keep_pairs"``).

:func:`refuse` then rejects a hand that cannot run, as a ``ValueError`` naming the test and
the pair: no sampled posture free of tested contacts ("no legal posture"), or a tested pair in
contact at the initial posture.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
import warnings

import mujoco
import numpy as np

ALWAYS = 0.95  # a pair in contact in at least this fraction of the samples is always in contact
DEFAULT_SAMPLES = 2000  # sampled postures
TESTED_REASONS = ("", "hand.keep_pairs")  # the reasons of tested entries


@dataclasses.dataclass(frozen=True)
class Matrix:
    """A hand's self-collision matrix (see the module docstring); one entry per body pair.

    Attributes:
      pairs: ``(K,)`` body-name pairs in MuJoCo body order.
      fraction: ``(K,)`` the fraction of sampled postures with the pair in contact (``nan``
        for a pair MuJoCo never tests).
      at_init: ``(K,)`` in contact at the initial posture.
      reason: ``(K,)`` why the pair is not tested (``""``: tested; ``"hand.keep_pairs"``:
        tested although always in contact).
      n_samples, seed: the sampled postures and their seed.
      n_legal: samples with no tested pair in contact.
    """

    pairs: tuple[tuple[str, str], ...]
    fraction: tuple[float, ...]
    at_init: tuple[bool, ...]
    reason: tuple[str, ...]
    n_samples: int
    seed: int
    n_legal: int

    @property
    def tested(self) -> tuple[tuple[str, str], ...]:
        """The pairs of the legality test."""
        return tuple(p for p, r in zip(self.pairs, self.reason, strict=True) if r in TESTED_REASONS)

    def contact(self, k: int) -> str:
        """``"never"``, ``"sometimes"``, ``"always"`` or ``"-"`` (not tested by MuJoCo)."""
        f = self.fraction[k]
        if math.isnan(f):
            return "-"
        return "never" if f == 0 else "always" if f >= ALWAYS else "sometimes"

    def to_dict(self) -> dict:
        """JSON form (the report's ``hand.self_collision``)."""
        return {
            "n_samples": self.n_samples,
            "seed": self.seed,
            "always_fraction": ALWAYS,
            "n_legal": self.n_legal,
            "pairs": [
                {
                    "bodies": list(p),
                    "contact": self.contact(k),
                    "fraction": None if math.isnan(self.fraction[k]) else self.fraction[k],
                    "at_init": self.at_init[k],
                    "tested": self.reason[k] in TESTED_REASONS,
                    "reason": self.reason[k],
                }
                for k, p in enumerate(self.pairs)
            ],
        }


def geoms_collide(model: mujoco.MjModel, g1: int, g2: int) -> bool:
    """MuJoCo's ``contype``/``conaffinity`` test for geoms ``g1`` and ``g2``, or an explicit
    ``<pair>`` of the two."""
    ct, ca = model.geom_contype, model.geom_conaffinity
    if (ct[g1] & ca[g2]) or (ct[g2] & ca[g1]):
        return True
    return _explicit(model, g1, g2)


def _explicit(model, g1: int, g2: int) -> bool:
    return any(
        {int(a), int(b)} == {g1, g2}
        for a, b in zip(model.pair_geom1, model.pair_geom2, strict=True)
    )


def _filters(model, bodies: list[int], root: int) -> dict[tuple[int, int], str]:
    """``{(a, b): reason}`` over body pairs with collision geoms: ``""`` where MuJoCo tests
    the pair (the palm free), else why not."""
    weld = {}
    for b in bodies:  # a body without a joint moves with its parent
        weld[b] = b if b == root or model.body_jntnum[b] > 0 else weld[int(model.body_parentid[b])]
    parent = {w: (weld[int(model.body_parentid[w])] if w != root else -1) for w in weld.values()}
    excluded = set()
    for sig in np.asarray(model.exclude_signature).ravel():
        b1, b2 = int(sig) >> 16, int(sig) & 0xFFFF
        excluded |= {(b1, b2), (b2, b1)}
    filter_parent = not model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT
    geoms = {b: [] for b in bodies}
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        if b in geoms and (model.geom_contype[g] | model.geom_conaffinity[g]):
            geoms[b].append(g)
    with_geoms = [b for b in bodies if geoms[b]]
    out = {}
    for i, a in enumerate(with_geoms):
        for b in with_geoms[i + 1 :]:
            explicit = any(_explicit(model, g, h) for g in geoms[a] for h in geoms[b])
            wa, wb = weld[a], weld[b]
            if explicit:
                reason = ""
            elif wa == wb:
                reason = "one rigid body"
            elif filter_parent and (parent[wa] == wb or parent[wb] == wa):
                reason = "parent and child"
            elif (a, b) in excluded:
                reason = "<exclude>"
            elif not any(geoms_collide(model, g, h) for g in geoms[a] for h in geoms[b]):
                reason = "contype/conaffinity"
            else:
                reason = ""
            out[(a, b)] = reason
    return out


def _contacts(model, data, qpos: np.ndarray, index: dict[tuple[int, int], int]) -> np.ndarray:
    """Indices (into ``index``'s pairs) of the body pairs in contact at ``qpos``."""
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    mujoco.mj_collision(model, data)
    n = data.ncon
    hit = set()
    if n:
        bodies = model.geom_bodyid[data.contact.geom[:n]]
        for (a, b), dist in zip(bodies, data.contact.dist[:n], strict=True):
            k = index.get((min(a, b), max(a, b)))
            if k is not None and dist < 0:
                hit.add(k)
    return np.asarray(sorted(hit), np.int64)


def _matches(globs, names) -> bool:
    a, b = names
    ga, gb = globs
    fm = fnmatch.fnmatchcase
    return (fm(a, ga) and fm(b, gb)) or (fm(a, gb) and fm(b, ga))


def _overrides(names: list[tuple[str, str]], drop, keep) -> tuple[set[int], set[int]]:
    """Pair indices matched by ``hand.drop_pairs`` and ``hand.keep_pairs``."""
    out = []
    for field, globs in (("drop_pairs", drop), ("keep_pairs", keep)):
        hit = set()
        for g in globs:
            mine = {k for k, p in enumerate(names) if _matches(g, p)}
            if not mine:
                raise ValueError(f"hand.{field}: {list(g)} matches no pair of bodies with geoms")
            hit |= mine
        out.append(hit)
    both = out[0] & out[1]
    if both:
        pair = names[min(both)]
        raise ValueError(f"hand.keep_pairs: {list(pair)} is in hand.drop_pairs too")
    return out[0], out[1]


def build(
    model: mujoco.MjModel,
    bodies: list[int],
    qpos_adr: np.ndarray,
    ranges: tuple[np.ndarray, np.ndarray],
    init_qpos: np.ndarray,
    *,
    samples: tuple[int, int] = (DEFAULT_SAMPLES, 0),
    overrides: tuple = ((), ()),
) -> Matrix:
    """The self-collision matrix (see the module docstring).

    Args:
      model: the compiled hand model.
      bodies: the palm's subtree (MuJoCo body ids, the palm first).
      qpos_adr: ``(n,)`` qpos addresses of the hand's joints.
      ranges: ``(lower (n,), upper (n,))`` joint ranges (radians / metres).
      init_qpos: ``(nq,)`` the initial posture (the other joints' values too).
      samples: ``(n_samples, seed)``.
      overrides: ``(drop_pairs, keep_pairs)``, each ``((glob, glob), ...)`` over body names.
    """
    n_samples, seed = samples
    filters = _filters(model, bodies, bodies[0])
    keys = list(filters)
    names = [(model.body(a).name, model.body(b).name) for a, b in keys]
    drop, keep = _overrides(names, *overrides)
    index = {p: k for k, p in enumerate(keys) if not filters[p]}
    data = mujoco.MjData(model)
    init = np.zeros(len(keys), bool)
    init[_contacts(model, data, init_qpos, index)] = True
    counts = np.zeros(len(keys), np.int64)
    hits = []
    lo, hi = (np.asarray(r, np.float64) for r in ranges)
    q = np.random.default_rng(seed).uniform(lo, hi, (n_samples, len(lo)))
    qpos = np.array(init_qpos, np.float64)
    for row in q:
        qpos[qpos_adr] = row
        hits.append(_contacts(model, data, qpos, index))
        counts[hits[-1]] += 1
    frac = counts / max(n_samples, 1)
    reason = []
    for k, p in enumerate(keys):
        if filters[p]:
            reason.append(filters[p])
        elif k in drop:
            reason.append("hand.drop_pairs")
        elif frac[k] >= ALWAYS:
            reason.append("hand.keep_pairs" if k in keep else "always in contact")
        else:
            reason.append("")
    tested = np.array([r in TESTED_REASONS for r in reason], bool)
    n_legal = sum(1 for h in hits if not tested[h].any())
    return Matrix(
        pairs=tuple(names),
        fraction=tuple(float("nan") if filters[p] else float(frac[k]) for k, p in enumerate(keys)),
        at_init=tuple(bool(x) for x in init),
        reason=tuple(reason),
        n_samples=int(n_samples),
        seed=int(seed),
        n_legal=int(n_legal),
    )


def exclude_line(pair: tuple[str, str]) -> str:
    """The MJCF line that excludes ``pair`` from collisions."""
    return f'<exclude body1="{pair[0]}" body2="{pair[1]}"/>'


def warn_dropped(matrix: Matrix, path: str) -> None:
    """One warning per pair dropped as always in contact, with its ``<exclude>`` line."""
    for k, pair in enumerate(matrix.pairs):
        if matrix.reason[k] == "always in contact":
            warnings.warn(
                f"{path}: bodies {pair[0]!r} and {pair[1]!r} are in contact in "
                f"{matrix.fraction[k]:.0%} of {matrix.n_samples} random postures; not tested "
                f"for self-collision (to say so in the file: {exclude_line(pair)})",
                stacklevel=3,
            )


def refuse(matrix: Matrix, init_field: str, init_what: str) -> None:
    """Raise ``ValueError`` for a hand that cannot run: no legal sampled posture (naming the
    tested pair in contact most often), or a tested pair in contact at the initial posture
    (``init_field``: the config field holding it; ``init_what``: its words for it)."""
    tested = [k for k, r in enumerate(matrix.reason) if r in TESTED_REASONS]
    if matrix.n_samples and matrix.n_legal == 0 and tested:
        worst = max(tested, key=lambda k: matrix.fraction[k])
        a, b = matrix.pairs[worst]
        raise ValueError(
            f"hand.mjcf: no legal posture: self-collision in all {matrix.n_samples} random "
            f"postures (worst pair: {a!r} and {b!r}, in contact in "
            f"{matrix.fraction[worst]:.0%} of them)"
        )
    for k in tested:
        if matrix.at_init[k]:
            a, b = matrix.pairs[k]
            raise ValueError(
                f"{init_field}: bodies {a!r} and {b!r} collide at the initial posture "
                f"({init_what}) but in only {matrix.fraction[k]:.0%} of {matrix.n_samples} "
                f"random postures: change the initial posture, or drop the pair "
                f"(hand.drop_pairs, or {exclude_line((a, b))} in the file)"
            )


__all__ = [
    "ALWAYS",
    "DEFAULT_SAMPLES",
    "Matrix",
    "build",
    "exclude_line",
    "geoms_collide",
    "refuse",
    "warn_dropped",
]
