"""Run configuration: a frozen dataclass with presets and strict TOML/JSON loading.

Every field is validated eagerly (before anything is traced); a bad value raises
``ValueError`` naming the field and the value, which the CLI turns into exit code 2.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import tomllib
from pathlib import Path
from typing import Any, NamedTuple, get_type_hints

import numpy as np

from atr_jax.model import mjcf_hand
from atr_jax.model.hand import N_DOF as PAPER_N_DOF
from atr_jax.model.mjcf_hand import HandSpec
from atr_jax.model.objects import NAMES as OBJECT_NAMES
from atr_jax.model.objects import MeshObject
from atr_jax.planning.anneal import K0, POSTURES
from atr_jax.planning.planner import PLANNERS, SEARCHES

PRESET_NAMES = ("smoke", "cpu", "paper")
REFINE_FIELDS = ("refine_steps", "refine_learning_rate")  # unused by search = "anneal"
STEP_READINGS = ("graspit", "iterations")
# Seeds are 64-bit: each one below 2**64 has its own PRNG stream (see prng_key).
SEED_LIMIT = 1 << 64
# The most chains one planning program holds (n_chains, times the object count with
# batch_objects). The memory pre-check compiles the planner and the grasp program for every
# chain at once, and XLA aborts the process (int32 overflow of an array's size) once an array
# passes 2**31 elements; the largest per-chain arrays hold ~29,000 (planner, 11 tries per
# turn) and ~18,500 (grasp program) elements, so 2**15 chains keep every array below 2**30.
MAX_CHAINS = 1 << 15


def _finite(v) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an int too large for a float
        return False


INITS = ("random_legal", "random", "default")
SOLUTIONS = ("grasp", "preshape")
UTILITY_VARIANTS = ("range", "spread")
HOLD_BACKENDS = ("auto", "mjx", "c")
PLANNER_CHOICES = ("auto", *PLANNERS)


def setting(
    default,
    *,
    speed_only: bool = False,
    per_replicate: bool = False,
    set_by: str | None = None,
    flag: str | None = None,
    choices: tuple | None = None,
):
    """A :class:`RunConfig` field and the role it declares (its ``metadata``), from which the
    resume check, the sweep's checks and the command line are made: ``speed_only`` (it
    changes speed and memory, not results: a resumed run may change it), ``per_replicate``
    (it may differ between the replicates of one batched sweep loop), ``set_by`` (why
    ``--set`` cannot set it, and what does; None: ``--set`` can, and a sweep can sweep it),
    ``flag`` (the help text of its own option ``--name-with-dashes`` of ``run`` and
    ``sweep``) and ``choices`` (the values it may take). A field that holds a settings object
    (:class:`HoldSettings`) nests: that object's fields declare their own roles and go by
    dotted names (``hold.backend``, :data:`FIELDS`)."""
    meta = dict(
        speed_only=speed_only,
        per_replicate=per_replicate,
        set_by=set_by,
        flag=flag,
        choices=choices,
    )
    return dataclasses.field(default=default, metadata=meta)


def chains_problem(n: int) -> str | None:
    """Why ``n`` chains cannot be one planning program (None: they can)."""
    if n > MAX_CHAINS:
        return (
            f"{n} chains in one planning program, more than {MAX_CHAINS} (XLA's int32 array sizes)"
        )
    return None


@dataclasses.dataclass(frozen=True)
class HoldSettings:
    """Settings of the physics check of the kept grasps (:mod:`atr_jax.grasp.hold`), held as
    :attr:`RunConfig.hold` (written ``hold.<name>``: a config file's ``[hold]`` table,
    ``--set hold.prune=true``).

    Attributes:
      check: simulate every kept grasp (plus as many planned grasps without force closure,
        for the epsilon-vs-hold table) under gravity in six palm-frame directions
        (:mod:`atr_jax.grasp.hold`, on ``hold.backend``); the report gets each design's hold
        fractions. On by default: with ``hold.backend = "auto"`` (MuJoCo C on a CPU) it
        costs ~10 % of a cpu-preset iteration on the 2-core CPU (benchmarks/RESULTS.md).
      settle_steps, shake_steps: settling steps, then steps per gravity direction (2 ms each).
      max_displacement, max_rotation_deg: a grasp holds while the object moves less than this
        (m) and turns less than this (deg) from its settled pose, in all six.
      prune: drop kept grasps that do not hold before the utility index (the paper's Sec. VI-B
        question; off = the paper's protocol). Needs ``hold.check``.
      backend: "mjx", "c" (MuJoCo C, the reference: the same model and protocol) or "auto"
        (C: no compilation, see :mod:`atr_jax.grasp.hold`). Same verdicts up to float32 and MJX's
        collision.
    """

    check: bool = setting(True, per_replicate=True)
    settle_steps: int = setting(50, per_replicate=True)
    shake_steps: int = setting(100, per_replicate=True)
    max_displacement: float = setting(0.02, per_replicate=True)
    max_rotation_deg: float = setting(30.0, per_replicate=True)
    prune: bool = setting(False, per_replicate=True)
    backend: str = setting("auto", per_replicate=True, choices=HOLD_BACKENDS)

    def value_checks(self) -> list[tuple[str, bool]]:
        """``(field, within its range)`` of every range rule (:meth:`RunConfig.validate` runs
        them, with the types and ``choices``, as ``config.hold.<field>``)."""
        return [
            ("settle_steps", 0 <= self.settle_steps <= 100_000),
            ("shake_steps", 1 <= self.shake_steps <= 100_000),
            ("max_displacement", 0 < self.max_displacement <= 1),
            ("max_rotation_deg", 0 < self.max_rotation_deg <= 180),
            ("prune", self.check or not self.prune),
        ]


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Settings of one ATR run (sizes are static; everything else is a plain number). The
    defaults are the ``cpu`` preset (:data:`PRESETS`).

    Attributes:
      preset: the preset this config started from (informational).
      objects: built-in object names (default: the paper's eight) and :class:`MeshObject`
        entries (a mesh file with its mass, friction, scale and obstacle meshes; in a config
        file an inline table, see :func:`parse_objects`), mixed; :attr:`object_names` lists
        the names.
      hand: the hand to design: ``None`` = the paper's 24-DOF hand, else a
        :class:`~atr_jax.model.mjcf_hand.HandSpec` (an MJCF file plus its palm, contact sites,
        approach and closing velocities; a config file's ``[hand]`` table, see
        :func:`atr_jax.model.mjcf_hand.spec_from_table`).
      n_chains: annealing chains = planned grasps per object (paper: 100); at most
        :data:`MAX_CHAINS` per planning program (with ``batch_objects``: times the objects).
      n_steps: GraspIt's step budget per chain (read by ``step_reading``).
      step_reading: "graspit" (the counter starts at K0 = 30000, so 125,000 steps = 95,000
        iterations) or "iterations" (n_steps real iterations).
      top_k: kept grasps per object (paper: 10).
      chunk_size: chains (and grasps) per device call; 0 = automatic: the largest chunk whose
        compiled programs fit the memory budget (XLA's memory analysis), checked before the
        run starts - a run that cannot fit stops there with an error.
      memory_budget_gb: device memory the run may use, GiB (0 = 90 % of the free memory:
        GPU allocator limit minus use; CPU: available RAM split over the local devices).
      energy_threshold, min_fraction: the stopping rule (paper: 15.0, 0.6). The threshold is
        a number, or ``"quantile:Q"`` (0 < Q < 1): the Q-quantile of the original design's
        planned energies, resolved at iteration 0 (recorded in the report), so that a
        fraction Q of the original hand's planned grasps counts as good (the paper's numbers
        imply Q <= 0.72; :func:`parse_threshold`). With a quantile, iteration 0 is planned
        twice with the same keys (identical states): once to resolve the threshold, once to
        time the chains against it.
      n_demote: DOFs demoted per iteration (paper: 4).
      utility_variant: "range" (std / motion range, the paper's text) or "spread" (eq. 1).
      max_iterations: design iterations after the original, at most.
      init: the chains' initial state, "random_legal" (uniform in the limits, first legal of
        32 draws), "random" or "default" (GraspIt's).
      posture: the planner's posture space, "dof" (default: one variable per joint angle,
        GraspIt's POSE_DOF) or "graspit_eigen" (GraspIt's POSE_EIGEN, what its EGPlanner
        uses: identity eigengrasps, an amplitude in [-4, 4] per DOF about its mid-range with
        a maximum jump of 2, the DOF clamped to its joint limits;
        :func:`atr_jax.planning.anneal.search_space`). Both planners; the kept solutions are joint
        values either way. With "random_legal" (and "random") a chain starts from joint
        values uniform in the limits, as in "dof"; each report row counts the chains that
        never found a legal state (``n_no_legal_state``). A resumed run must keep it.
      search: what each chain does with its budget of ``n_steps`` steps: "anneal" (default:
        GraspIt's simulated annealing), "anneal+refine" (annealing for ``n_steps -
        refine_steps`` iterations, then ``refine_steps`` projected Adam steps on the contact
        energy from the chain's best state; the result is kept only where it is legal and
        lower) or "refine" (multi-start gradient descent: ``n_steps // refine_steps`` descents
        of ``refine_steps`` steps from random legal states, the best kept). A gradient step
        counts as one step of the budget (one energy-and-gradient evaluation);
        :mod:`atr_jax.planning.refine`, ``docs/planners.md``. The gradient steps run as XLA programs
        with either planner. A resumed run must keep it.
      refine_steps: gradient steps per descent (searches "anneal+refine" and "refine"; below
        the budget, at most equal to it for "refine").
      refine_learning_rate: Adam's initial step in radians (translations: 0.1 m per radian),
        decayed to 0 along a cosine over each descent; in (0, 1].
      solution: joint values a kept grasp contributes, "grasp" (after autograsp) or "preshape".
      friction: overrides every object's friction (0 = keep the objects' own, 1.0).
      batch_objects: plan every object's chains in one program (vmapped object axis): on a
        GPU this divides the sequential loop turns by the object count; same results.
      tries_per_turn: annealing neighbours each chain evaluates per loop turn, 1..11 (GraspIt's
        tries per iteration); the same results for every value (up to float32 rounding).
        0 = automatic: 1 on a CPU (where a turn costs in proportion to the states it
        evaluates), 11 on a GPU (where the paper's 800 chains leave it latency-bound, so a turn
        of 11 tries costs little more than one of 1: benchmarks/RESULTS.md).
      planner: the annealing planner, "auto" (default), "xla" or "fused".
        "xla" is the reference: :func:`atr_jax.planning.anneal.run` as a ``lax.while_loop`` of
        XLA kernels. "fused" runs each chain's whole loop as one native call
        (:mod:`atr_jax.planning.native`, compiled on first use with the host's C++ compiler or
        nvcc), with the same keys, draws and decisions up to float rounding. "auto" is
        "fused" on one device (CPU or GPU) where the native kernel builds and "xla" on a
        mesh of several devices (:func:`atr_jax.planning.planner.resolve_planner`).
        The planner used is recorded in each report row.
      seed: PRNG seed, 0 <= seed < 2**64 (every value its own stream: :func:`prng_key`).
      hold: the physics check's settings (:class:`HoldSettings`; in a config file the
        ``[hold]`` table, or dotted keys such as ``hold.check = false``; on the command line
        ``--set hold.backend=c``). The fields are listed as ``hold.<name>``.
    """

    preset: str = setting("cpu", set_by="use --preset")
    objects: tuple[str | MeshObject, ...] = setting(
        OBJECT_NAMES, set_by="objects change the programs' shapes; use --objects or --config"
    )
    hand: HandSpec | None = setting(None, set_by="use a config file's [hand] table")
    n_chains: int = setting(24)
    n_steps: int = setting(3000)
    step_reading: str = setting("iterations", choices=STEP_READINGS)
    top_k: int = setting(10)
    chunk_size: int = setting(
        0, speed_only=True, flag="chains per device call (default 0 = the largest that fits)"
    )
    memory_budget_gb: float = setting(
        0.0, speed_only=True, flag="device memory the run may use (default: 90%% of what is free)"
    )
    energy_threshold: float | str = setting(38.0, per_replicate=True)
    min_fraction: float = setting(0.6, per_replicate=True)
    n_demote: int = setting(4, per_replicate=True)
    utility_variant: str = setting("range", per_replicate=True, choices=UTILITY_VARIANTS)
    max_iterations: int = setting(5, per_replicate=True)
    init: str = setting("random_legal", choices=INITS)
    posture: str = setting("dof", choices=POSTURES)
    search: str = setting("anneal", choices=SEARCHES)
    refine_steps: int = setting(100)
    refine_learning_rate: float = setting(0.01)
    solution: str = setting("grasp", per_replicate=True, choices=SOLUTIONS)
    friction: float = setting(0.0)
    batch_objects: bool = setting(False)
    tries_per_turn: int = setting(0, speed_only=True)
    planner: str = setting(
        "auto",
        choices=PLANNER_CHOICES,
        flag="annealing planner (default auto: fused where the native kernel builds)",
    )
    seed: int = setting(0, per_replicate=True, set_by="use --seed (sweep: --seeds)")
    hold: HoldSettings = setting(HoldSettings())

    @property
    def n_iterations(self) -> int:
        """Real annealing iterations per chain."""
        if self.step_reading == "graspit":
            return max(self.n_steps - K0, 0)
        return self.n_steps

    @property
    def threshold_quantile(self) -> float | None:
        """Q of ``energy_threshold = "quantile:Q"`` (None for a number)."""
        q = parse_threshold(self.energy_threshold)
        return q[1] if isinstance(q, tuple) else None

    @property
    def provisional_threshold(self) -> float:
        """The threshold before iteration 0: the number, or 15.0 (the paper's) for a quantile
        not yet resolved (the chains are timed against it only in the resolving pass)."""
        return 15.0 if self.threshold_quantile is not None else float(self.energy_threshold)

    def resolve_threshold(self, energies) -> float:
        """The energy threshold in force: the number, or the quantile of ``energies`` (the
        original design's planned energies) for ``"quantile:Q"`` (:func:`resolve_threshold`)."""
        return resolve_threshold(self.energy_threshold, energies)

    def plan_settings(self, mesh=None, threshold: float | None = None):
        """The planner's :class:`atr_jax.planning.planner.PlanSettings` of this run, with its automatic
        values resolved: ``tries_per_turn = 0`` and ``planner = "auto"`` for the devices of
        ``mesh`` (default: JAX's), ``chunk_size = 0`` as ``"auto"``. ``threshold``: the
        resolved energy threshold the chains are timed against (default: ``energy_threshold``,
        or 15.0 for a quantile not yet resolved; a traced value: no recompilation)."""
        from atr_jax.planning import anneal, planner, refine

        if threshold is None:
            threshold = self.provisional_threshold

        tries = self.tries_per_turn or planner.auto_tries_per_turn(mesh)
        return planner.PlanSettings(
            n_chains=self.n_chains,
            chain=anneal.ChainSettings(
                n_steps=self.n_iterations, init=self.init, tries_per_turn=tries
            ),
            threshold=float(threshold),
            chunk_size=self.chunk_size or "auto",
            memory_budget=self.memory_budget,
            planner=planner.resolve_planner(self.planner, mesh, self.hand),
            posture=self.posture,
            search=self.search,
            refine=refine.RefineSettings(
                n_steps=self.refine_steps, learning_rate=float(self.refine_learning_rate)
            ),
        )

    @property
    def object_names(self) -> tuple[str, ...]:
        """The name of every object (built-in names and the mesh objects' ``name``)."""
        return tuple(o if isinstance(o, str) else o.name for o in self.objects)

    @property
    def memory_budget(self) -> int | None:
        """``memory_budget_gb`` in bytes (None: from the device)."""
        return int(self.memory_budget_gb * (1 << 30)) if self.memory_budget_gb > 0 else None

    def validate(self, files: bool = True) -> RunConfig:
        """Check every field (``ValueError`` naming it); ``files=False`` leaves out whether a
        mesh object's files exist (a saved run's config, analysed elsewhere)."""
        for name, group in GROUPS.items():
            if not isinstance(getattr(self, name), group):
                raise ValueError(
                    f"config.{name}: expected {group.__name__} (a config file's [{name}] "
                    f"table), got {getattr(self, name)!r}"
                )
        for f in FIELDS:
            v, t = self.value(f.name), f.type
            if t is int and (not isinstance(v, int) or isinstance(v, bool)):
                raise ValueError(f"config.{f.name}: expected an integer, got {v!r}")
            if t is float and (not isinstance(v, int | float) or isinstance(v, bool)):
                raise ValueError(f"config.{f.name}: expected a number, got {v!r}")
            if t is bool and not isinstance(v, bool):
                raise ValueError(f"config.{f.name}: expected true or false, got {v!r}")
            if t is str and not isinstance(v, str):
                raise ValueError(f"config.{f.name}: expected a string, got {v!r}")
        for f in FIELDS:
            if f.type is float and not _finite(self.value(f.name)):
                raise ValueError(
                    f"config.{f.name}: must be a finite number, got {self.value(f.name)!r}"
                )
        parse_threshold(self.energy_threshold)
        self._check_search()
        n_dof = self._n_dof(files)
        if self.seed >= SEED_LIMIT:
            raise ValueError(f"config.seed: must be below 2**64, got {self.seed}")
        checks = [
            ("preset", self.preset in PRESET_NAMES + ("custom",)),
            ("n_chains", self.n_chains >= 1),
            ("n_steps", self.n_steps >= 1 and self.n_iterations >= 1),
            ("top_k", 1 <= self.top_k <= self.n_chains),
            ("chunk_size", self.chunk_size >= 0),
            ("memory_budget_gb", 0 <= self.memory_budget_gb <= MAX_MEMORY_GB),
            ("min_fraction", 0 <= self.min_fraction <= 1),
            ("n_demote", 1 <= self.n_demote <= n_dof),
            ("max_iterations", 0 <= self.max_iterations <= n_dof),
            ("friction", self.friction >= 0),
            ("tries_per_turn", 0 <= self.tries_per_turn <= 11),
            ("seed", self.seed >= 0),
        ]
        checks += [(f"hold.{name}", ok) for name, ok in self.hold.value_checks()]
        checks += [(f.name, self.value(f.name) in f.metadata["choices"]) for f in CHOICE_FIELDS]
        for name, ok in checks:
            if not ok:
                raise ValueError(f"config.{name}: invalid value {self.value(name)!r}")
        if not isinstance(self.objects, tuple) or not self.objects:
            raise ValueError(f"config.objects: expected a non-empty list, got {self.objects!r}")
        for i, o in enumerate(self.objects):
            if isinstance(o, MeshObject):
                _check_mesh_object(o, f"config.objects[{i}]", files)
            elif o not in OBJECT_NAMES:
                raise ValueError(
                    f"config.objects[{i}]: unknown object {o!r}; expected one of {OBJECT_NAMES} "
                    "or a table with a mesh file"
                )
        names = self.object_names
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise ValueError(f"config.objects: duplicate name {dup!r} in {list(names)!r}")
        per_program = self.n_chains * (len(self.objects) if self.batch_objects else 1)
        too_many = chains_problem(per_program)
        if too_many:
            raise ValueError(
                "config.n_chains: "
                + (
                    f"n_chains x {len(self.objects)} objects with batch_objects: "
                    if self.batch_objects
                    else ""
                )
                + f"{too_many}, got {self.n_chains}"
            )
        canonical = threshold_setting(self.energy_threshold)
        if canonical != self.energy_threshold or type(canonical) is not type(self.energy_threshold):
            return dataclasses.replace(self, energy_threshold=canonical)
        return self

    def _check_search(self) -> None:
        """``search``, ``refine_steps`` and ``refine_learning_rate`` (``ValueError`` naming the
        field)."""
        if self.search not in SEARCHES:
            raise ValueError(
                f"config.search: invalid value {self.search!r} (expected one of "
                f"{', '.join(SEARCHES)})"
            )
        if not 0 < self.refine_learning_rate <= 1:
            raise ValueError(
                f"config.refine_learning_rate: invalid value {self.refine_learning_rate!r} "
                "(expected a number in (0, 1])"
            )
        n, r = self.n_iterations, self.refine_steps
        if (
            r < 1
            or (self.search == "anneal+refine" and r >= n)
            or (self.search == "refine" and r > n)
        ):
            raise ValueError(
                f"config.refine_steps: invalid value {r!r} (expected >= 1, below the "
                f"{n} iterations of n_steps for 'anneal+refine', at most them for 'refine')"
            )

    def _n_dof(self, files: bool) -> int:
        """The hand's DOF count, which bounds ``n_demote`` and ``max_iterations``. An MJCF
        hand's file is read only when ``files``; without (a saved run's config, analysed
        elsewhere) the count is not known and bounds nothing."""
        if self.hand is None:
            return PAPER_N_DOF
        if not isinstance(self.hand, HandSpec):
            raise ValueError(f"config.hand: expected a [hand] table, got {self.hand!r}")
        if not files:
            return 1 << 30
        return len(_checked_hand(self.hand).names)

    def hand_design(self):
        """The original design of the run's hand (:class:`~atr_jax.model.hand.HandDesign`; its
        ``names`` are the DOF names): the paper hand's Table I, or the MJCF's ranges."""
        if self.hand is None:
            from atr_jax.model.hand import paper_hand

            return paper_hand()
        return _checked_hand(self.hand)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["objects"] = [o if isinstance(o, str) else o.to_dict() for o in self.objects]
        d["hand"] = None if self.hand is None else hand_dict(self.hand)
        return d

    def value(self, name: str):
        """The value of setting ``name`` (``"n_chains"``, ``"hold.backend"``: :data:`FIELDS`)."""
        return functools.reduce(getattr, name.split("."), self)

    def replace(self, **changes) -> RunConfig:
        """A copy with ``changes``: fields, and nested settings by their dotted names
        (``cfg.replace(**{"hold.prune": True})``); not validated."""
        return _replaced(self, changes)


def _replaced(obj, changes: dict):
    """``obj`` (a settings dataclass) with ``changes``, dotted names into its nested ones."""
    top: dict = {}
    nested: dict[str, dict] = {}
    for k, v in changes.items():
        head, dot, rest = k.partition(".")
        if dot:
            nested.setdefault(head, {})[rest] = v
        else:
            top[k] = v
    for head, sub in nested.items():
        if head in top:
            raise ValueError(f"config.{head}: given whole and as {head}.{next(iter(sub))}")
        top[head] = _replaced(getattr(obj, head), sub)
    return dataclasses.replace(obj, **top)


MESH_KEYS = tuple(f.name for f in dataclasses.fields(MeshObject))


def hand_dict(spec: HandSpec) -> dict:
    """A :class:`HandSpec` as the ``[hand]`` table that :func:`parse_hand` reads back."""
    d = {
        "mjcf": str(spec.mjcf),
        "palm": spec.palm,
        "contacts": spec.contacts,
        "approach": list(spec.approach),
        "close": dict(spec.close),
        "keyframe": spec.keyframe,
        "sag": spec.sag,
    }
    defaults = mjcf_hand.HandSpec(spec.mjcf)
    for key in ("drop_pairs", "keep_pairs", "collision_samples", "collision_seed"):
        value = getattr(spec, key)
        if value != getattr(defaults, key):  # written only when set (older configs read alike)
            d[key] = [list(p) for p in value] if key.endswith("_pairs") else value
    return {k: v for k, v in d.items() if v is not None}


def parse_hand(v, base_dir: str | Path | None = None) -> HandSpec | None:
    """A config's ``hand``: ``None``, a :class:`HandSpec`, or a ``[hand]`` table (its ``mjcf``
    relative to ``base_dir``, default the working directory, made absolute)."""
    if v is None or isinstance(v, HandSpec):
        return v
    base = (Path.cwd() if base_dir is None else Path(base_dir)).absolute()
    try:
        return mjcf_hand.spec_from_table(v, base)
    except ValueError as e:
        raise ValueError(f"config.{e}") from None


def _checked_hand(spec: HandSpec):
    """:func:`atr_jax.model.mjcf_hand.check` of ``spec``, once per file version (its errors as
    ``config.hand.<field>: ...``)."""
    path = Path(spec.mjcf)
    try:
        return _check_once(spec, path.stat().st_mtime_ns if path.is_file() else 0)
    except ValueError as e:
        raise ValueError(f"config.{e}") from None


@functools.lru_cache(maxsize=16)
def _check_once(spec: HandSpec, mtime_ns: int):
    del mtime_ns  # part of the cache key
    return mjcf_hand.check(spec)


QUANTILE_PREFIX = "quantile:"
MAX_MEMORY_GB = 1 << 20  # GiB: a memory budget above a pebibyte is a typo, not a machine


def parse_threshold(
    value, field: str = "config.energy_threshold", text_numbers: bool = False
) -> float | tuple[str, float]:
    """An energy threshold setting: a finite number > 0 (returned as a float), or the text
    ``"quantile:Q"`` with 0 < Q < 1 (returned as ``("quantile", Q)``); with ``text_numbers``
    (the command line) a number given as text (``"12.5"``) is read as the number, else it is
    refused as a config file's string would be. Anything else raises ``ValueError`` naming
    ``field`` and the value."""
    if isinstance(value, str):
        text = value.strip()
        if text.lower().startswith(QUANTILE_PREFIX):
            try:
                q = float(text[len(QUANTILE_PREFIX) :])
            except ValueError:
                q = math.nan
            if not (0.0 < q < 1.0):
                raise ValueError(
                    f"{field}: invalid value {value!r} (a quantile needs 0 < Q < 1, "
                    "e.g. 'quantile:0.72')"
                )
            return ("quantile", q)
        try:
            if not text_numbers:
                raise ValueError
            value = float(text)
        except ValueError:
            raise ValueError(
                f"{field}: invalid value {value!r} (expected a number > 0 or 'quantile:Q')"
            ) from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(
            f"{field}: invalid value {value!r} (expected a number > 0 or 'quantile:Q')"
        )
    if not (_finite(value) and value > 0):
        raise ValueError(f"{field}: invalid value {value!r} (expected a finite number > 0)")
    return float(value)


def threshold_setting(
    value, field: str = "config.energy_threshold", text_numbers: bool = False
) -> float | str:
    """The canonical form of a threshold setting (:func:`parse_threshold`): a float, or
    ``"quantile:Q"``."""
    q = parse_threshold(value, field, text_numbers)
    return f"{QUANTILE_PREFIX}{q[1]:g}" if isinstance(q, tuple) else q


def resolve_threshold(value, energies, field: str = "config.energy_threshold") -> float:
    """The threshold of setting ``value`` for a design whose planned energies are ``energies``
    (chains that found no legal state at +inf): the number itself, or for ``"quantile:Q"``
    numpy's linear-interpolation Q-quantile of ``energies`` as a float32 value. Raises
    ``ValueError`` when the quantile falls among chains with no legal state (not finite)."""
    q = parse_threshold(value, field)
    if not isinstance(q, tuple):
        return q
    e = np.asarray(energies, np.float64).ravel()
    if e.size == 0:
        raise ValueError(f"{field}: {value!r} needs planned energies, got none")
    with np.errstate(invalid="ignore"):
        t = float(np.float32(np.quantile(e, q[1])))
    if not (math.isfinite(t) and t > 0):
        raise ValueError(
            f"{field}: {value!r} resolves to {t!r} (the quantile falls among chains that found "
            "no legal state); choose a smaller Q"
        )
    return t


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and _finite(v)


def _check_mesh_object(o: MeshObject, where: str, files: bool) -> None:
    """Validate a mesh object's fields (``ValueError``: ``where.field: ...``)."""
    if not isinstance(o.name, str) or not o.name.strip():
        raise ValueError(f"{where}.name: expected a non-empty string, got {o.name!r}")
    if o.name in OBJECT_NAMES:
        raise ValueError(
            f"{where}.name: {o.name!r} is a built-in object's name; give the mesh another name"
        )
    for field, lowest, strict in (("mass", 0, True), ("friction", 0, False), ("scale", 0, True)):
        v = getattr(o, field)
        if not _number(v):
            raise ValueError(f"{where}.{field}: expected a finite number, got {v!r}")
        if (strict and not v > lowest) or (not strict and not v >= lowest):
            raise ValueError(f"{where}.{field}: must be {'>' if strict else '>='} 0, got {v!r}")
    if not isinstance(o.obstacles, tuple):
        raise ValueError(f"{where}.obstacles: expected a list of mesh files, got {o.obstacles!r}")
    paths = [("mesh", o.mesh)] + [(f"obstacles[{j}]", p) for j, p in enumerate(o.obstacles)]
    for field, path in paths:
        if not isinstance(path, str) or not path:
            raise ValueError(f"{where}.{field}: expected a mesh file path, got {path!r}")
        if files and not Path(path).is_file():
            raise ValueError(f"{where}.{field}: no such file {path!r}")


def parse_objects(v, base_dir: str | Path | None = None) -> tuple[str | MeshObject, ...]:
    """A config's ``objects`` list: built-in names (strings) and tables
    ``{name, mesh, mass, friction, scale, obstacles}`` (only ``mesh`` required; ``name``
    defaults to the mesh file's stem) into names and :class:`MeshObject` entries, with paths
    made absolute (relative ones against ``base_dir``, default the working directory).
    :class:`MeshObject` entries pass through. Raises ``ValueError`` naming the entry and key."""
    if not isinstance(v, list | tuple):
        raise ValueError(f"config.objects: expected a list of names and tables, got {v!r}")
    base = Path.cwd() if base_dir is None else Path(base_dir)

    def resolve(path):
        return str((base / path).absolute()) if isinstance(path, str) and path else path

    out: list[str | MeshObject] = []
    for i, x in enumerate(v):
        where = f"config.objects[{i}]"
        if isinstance(x, str | MeshObject):
            out.append(x)
            continue
        if not isinstance(x, dict):
            raise ValueError(f"{where}: expected an object name or a table, got {x!r}")
        for k in x:
            if k not in MESH_KEYS:
                raise ValueError(f"{where}.{k}: unknown key (known: {', '.join(MESH_KEYS)})")
        if "mesh" not in x:
            raise ValueError(f"{where}.mesh: missing (the object's mesh file)")
        if not isinstance(x["mesh"], str) or not x["mesh"]:
            raise ValueError(f"{where}.mesh: expected a mesh file path, got {x['mesh']!r}")
        obstacles = x.get("obstacles", [])
        if not isinstance(obstacles, list | tuple):
            raise ValueError(f"{where}.obstacles: expected a list of mesh files, got {obstacles!r}")
        d = dict(x)
        d["mesh"] = resolve(x["mesh"])
        d["obstacles"] = tuple(resolve(p) for p in obstacles)
        d.setdefault("name", Path(x["mesh"]).stem)
        out.append(MeshObject(**d))
    return tuple(out)


class ConfigField(NamedTuple):
    """One setting of a :class:`RunConfig`, a field of it or of a nested settings object:
    ``name`` as users write it (``"n_chains"``, ``"hold.backend"``), its resolved ``type``,
    the dataclass ``field`` (its ``metadata``: :func:`setting`) and the class that declares
    it (``owner``, whose docstring documents it)."""

    name: str
    type: Any
    field: dataclasses.Field
    owner: type

    @property
    def metadata(self):
        return self.field.metadata


def _groups(cls) -> dict[str, type]:
    """``{field: settings class}`` of the fields of ``cls`` that nest a settings object."""
    hints = get_type_hints(cls)
    return {
        f.name: hints[f.name]
        for f in dataclasses.fields(cls)
        if isinstance(hints[f.name], type) and dataclasses.is_dataclass(hints[f.name])
    }


def config_fields(cls=None, prefix: str = "") -> tuple[ConfigField, ...]:
    """Every setting of ``cls`` (default :class:`RunConfig`), nested settings objects' fields
    in their place by their dotted names."""
    cls = RunConfig if cls is None else cls
    hints, groups = get_type_hints(cls), _groups(cls)
    out: list[ConfigField] = []
    for f in dataclasses.fields(cls):
        if f.name in groups:
            out += config_fields(groups[f.name], f"{prefix}{f.name}.")
        else:
            out.append(ConfigField(prefix + f.name, hints[f.name], f, cls))
    return tuple(out)


# The roles the fields declare (``setting``), gathered: what a resumed run may change (speed
# and memory, not results: chunking and tries per turn give the same chains, test_anneal.py),
# what may differ between the replicates of one batched loop (the seed, and settings applied
# on the host per replicate or traced per entry), what ``--set`` may not set (and why), and
# the fields with their own command-line flag. Nested settings go by their dotted names.
GROUPS = _groups(RunConfig)  # {"hold": HoldSettings}
FIELDS = config_fields()
SETTINGS = {f.name: f for f in FIELDS}
SPEED_ONLY = tuple(f.name for f in FIELDS if f.metadata["speed_only"])
PER_REPLICATE = tuple(f.name for f in FIELDS if f.metadata["per_replicate"])
NOT_SETTABLE = {f.name: f.metadata["set_by"] for f in FIELDS if f.metadata["set_by"]}
FLAGS = tuple(f for f in FIELDS if f.metadata["flag"])
CHOICE_FIELDS = tuple(f for f in FIELDS if f.metadata["choices"])
# The flat names that nested settings had before they nested (``hold_check`` for
# ``hold.check``): config files, saved runs and ``--set`` read them as the nested setting.
LEGACY_NAMES = {f.name.replace(".", "_"): f.name for f in FIELDS if "." in f.name}


def nest_keys(d: dict, where: str = "config") -> dict:
    """A config mapping with its nested settings as tables: the legacy flat keys
    (:data:`LEGACY_NAMES`, ``hold_check``) and dotted keys (``"hold.check"``) go into their
    table (``{"hold": {"check": ...}}``), beside a table given as such. A setting given twice
    raises ``ValueError`` naming it; other keys pass through (unknown ones are the caller's)."""
    out = {k: dict(v) if k in GROUPS and isinstance(v, dict) else v for k, v in d.items()}
    for k, v in d.items():
        head, dot, rest = LEGACY_NAMES.get(k, k).partition(".")
        if not dot or head not in GROUPS:
            continue
        del out[k]
        table = out.setdefault(head, {})
        if not isinstance(table, dict):
            raise ValueError(f"{where}.{k}: given beside {where}.{head} = {table!r}")
        if rest in table:
            raise ValueError(f"{where}.{k}: {head}.{rest} is given twice")
        table[rest] = v
    return out


def flat_dict(d: dict) -> dict:
    """A config mapping (:meth:`RunConfig.to_dict`, or a saved run's, legacy keys read by
    :func:`nest_keys`) with one key per setting: nested tables by their dotted names."""
    out = {}
    for k, v in nest_keys(d).items():
        if k in GROUPS and isinstance(v, dict):
            out.update({f"{k}.{sub}": x for sub, x in v.items()})
        else:
            out[k] = v
    return out


def _parse_value(name: str, kind, text: str, flag: str):
    text = text.strip()
    if kind not in (bool, int, float, str):  # a field's own parser
        return kind(text, f"{flag} {name}")
    try:
        if kind is bool:
            low = text.lower()
            if low not in ("true", "false", "1", "0"):
                raise ValueError
            return low in ("true", "1")
        if kind is int:
            return int(text)
        if kind is float:
            v = float(text)
            if not math.isfinite(v):
                raise ValueError
            return v
        if kind is str and text:
            return text
    except ValueError:
        pass
    what = {bool: "true or false", int: "an integer", float: "a finite number"}.get(kind, "text")
    raise ValueError(f"{flag} {name}: bad value {text!r} (expected {what})")


def parse_set(text: str, single: bool = False) -> tuple[str, tuple]:
    """``"energy_threshold=12,15,18"`` -> ``("energy_threshold", (12.0, 15.0, 18.0))``: a
    :class:`RunConfig` setting (:data:`FIELDS`: nested ones by their dotted names,
    ``hold.prune=true,false``; a legacy flat name, ``hold_prune``, reads as its dotted one) and
    its values, typed by the field's type (``true``/``false`` for flags): ``sweep --set``, and
    with ``single`` ``run --set`` (one value). Unknown names, fields that ``--set`` cannot set
    (:data:`NOT_SETTABLE`) and bad values raise ``ValueError`` naming them."""
    name, sep, values = str(text).partition("=")
    name = LEGACY_NAMES.get(name.strip(), name.strip())
    if not sep or not name:
        raise ValueError(f"--set: expected NAME={'VALUE' if single else 'V1,V2,...'}, got {text!r}")
    if name not in SETTINGS:
        known = ", ".join(sorted(set(SETTINGS) - set(NOT_SETTABLE)))
        raise ValueError(f"--set {name}: unknown config field (known: {known})")
    if name in NOT_SETTABLE:
        raise ValueError(f"--set {name}: not settable with --set ({NOT_SETTABLE[name]})")
    kind = SETTINGS[name].type
    if name == "energy_threshold":  # a number or "quantile:Q"
        kind = lambda text, field: threshold_setting(text, field, text_numbers=True)  # noqa: E731
    elif kind not in (bool, int, float, str):
        raise ValueError(f"--set {name}: not settable with --set (not a single value)")
    parsed = tuple(_parse_value(name, kind, v, "--set") for v in values.split(","))
    if single and len(parsed) != 1:
        raise ValueError(
            f"--set {name}: one value for a run, got {values!r} (sweep: atr-jax sweep)"
        )
    if len(set(parsed)) != len(parsed):
        raise ValueError(f"--set {name}: a value is repeated in {values!r}")
    return name, parsed


def result_differences(saved: dict, config: RunConfig, mesh=None) -> list[str]:
    """The fields where a saved config (a checkpoint's dict) and ``config`` would give different
    results, as ``"name: saved -> now"`` (nested settings by their dotted names; a saved
    config's legacy flat keys, ``hold_check``, read as theirs: :func:`nest_keys`). Fields
    missing from ``saved`` (written before they existed) take their defaults, which keep the
    older behaviour (a missing ``planner`` is "xla", the only one there was); :data:`SPEED_ONLY`
    is ignored. ``planner`` is compared as resolved for the devices of ``mesh`` ("auto" may
    mean either planner)."""
    from atr_jax.planning import planner

    defaults = flat_dict(RunConfig().to_dict())
    now = flat_dict(config.to_dict())
    old = {**defaults, "planner": "xla", **flat_dict(saved)}

    def resolved(name):  # "auto" as it resolves here; an explicit planner as it is
        return planner.resolve_planner(name, mesh, config.hand) if name == "auto" else name

    old["planner"], now["planner"] = resolved(old["planner"]), resolved(now["planner"])
    ignored = set(SPEED_ONLY)
    if old["search"] == now["search"] == "anneal":  # the gradient steps' settings are unused
        ignored |= set(REFINE_FIELDS)
    return [
        f"{k}: {old.get(k)!r} -> {now.get(k)!r}"
        for k in sorted(set(old) | set(now))
        if k not in ignored and old.get(k) != now.get(k)
    ]


PRESETS: dict[str, RunConfig] = {
    # About a minute on a 2-core CPU: two objects, one demotion step. Its threshold is raised
    # (the budget is ~100x below the paper's) so that the loop demotes once.
    "smoke": RunConfig(
        preset="smoke",
        objects=("two_liter_bottle", "aerosol_can"),
        n_chains=12,
        n_steps=800,
        top_k=4,
        max_iterations=1,
        energy_threshold=55.0,
    ),
    # The default: all eight objects, sized for a 2-core laptop CPU (< 10 min). It plans ~30x
    # fewer iterations than the paper, so its contact energies are ~2x higher; its threshold is
    # about the pooled 60th percentile of the original hand's energies at this budget, so that
    # the loop runs several iterations before the stopping rule fires (the paper preset: 15).
    # RunConfig's defaults are this preset.
    "cpu": RunConfig(),
    # The paper's counts: 100 plans per object, top 10, the 125,000-step budget (GPU).
    "paper": RunConfig(
        preset="paper",
        n_chains=100,
        n_steps=125_000,
        step_reading="graspit",
        top_k=10,
        max_iterations=10,
        energy_threshold=15.0,
        batch_objects=True,
    ),
}


def from_dict(
    d: dict, base: RunConfig | None = None, base_dir: str | Path | None = None
) -> RunConfig:
    """Config from a mapping (e.g. parsed TOML); unknown keys and wrong types are errors.
    Mesh paths in ``objects`` are relative to ``base_dir`` (default: the working directory)."""
    if not isinstance(d, dict):
        raise ValueError(f"config: expected a table, got {type(d).__name__}")
    if "preset" in d:  # a file's preset chooses the defaults it overrides
        if d["preset"] not in PRESETS:
            raise ValueError(
                f"config.preset: unknown preset {d['preset']!r}; expected one of {PRESET_NAMES}"
            )
        base = PRESETS[d["preset"]]
    base = PRESETS["cpu"] if base is None else base
    return with_fields(base, d, base_dir).validate()


def with_fields(base: RunConfig, d: dict, base_dir: str | Path | None = None) -> RunConfig:
    """``base`` with the fields of mapping ``d`` (not validated): ``objects`` and ``hand``
    parsed (paths relative to ``base_dir``), nested settings from their tables, dotted keys
    or legacy flat keys (:func:`nest_keys`) over ``base``'s. Unknown keys raise
    ``ValueError`` naming them (``config.hold.x: unknown key``)."""
    names = {f.name for f in dataclasses.fields(RunConfig)}
    changes = {}
    for k, v in nest_keys(d).items():
        if k not in names:
            raise ValueError(f"config.{k}: unknown key (known: {', '.join(sorted(names))})")
        if k == "objects":
            v = parse_objects(v, base_dir)
        elif k == "hand":
            v = parse_hand(v, base_dir)
        elif k in GROUPS and not isinstance(v, GROUPS[k]):
            v = _group_table(k, v, getattr(base, k))
        changes[k] = v
    return dataclasses.replace(base, **changes)


def _group_table(name: str, table, base):
    """The settings object of table ``name`` of a config (``[hold]``): ``base`` with its keys."""
    known = [f.name for f in dataclasses.fields(base)]
    if not isinstance(table, dict):
        raise ValueError(f"config.{name}: expected a table of {', '.join(known)}, got {table!r}")
    for k in table:
        if k not in known:
            raise ValueError(f"config.{name}.{k}: unknown key (known: {', '.join(known)})")
    return dataclasses.replace(base, **table)


def load(path: str | Path, base: RunConfig | None = None) -> RunConfig:
    """Load a ``.toml`` or ``.json`` config file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config: no such file {str(path)!r}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"config: cannot read {str(path)!r}: {e}") from None
    try:
        if path.suffix == ".json":
            d = json.loads(text)
        else:
            d = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"config: cannot parse {str(path)!r}: {e}") from None
    except RecursionError:
        raise ValueError(f"config: cannot parse {str(path)!r}: nested too deeply") from None
    return from_dict(d, base, base_dir=path.parent)


def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list | tuple):
        return f"[{', '.join(_toml_value(x) for x in v)}]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return repr(v)


def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def to_toml(config: RunConfig) -> str:
    """TOML text of a config (round-trips through :func:`load`; ``hand = None``, the paper
    hand, is left out; nested settings as tables after the rest: ``[hold]``)."""
    d = config.to_dict()
    lines = [f"{k} = {_toml_value(v)}\n" for k, v in d.items() if v is not None and k not in GROUPS]
    for name in GROUPS:
        lines += [f"\n[{name}]\n"] + [f"{k} = {_toml_value(v)}\n" for k, v in d[name].items()]
    return "".join(lines)


def save(config: RunConfig, path: str | Path) -> None:
    Path(path).write_text(to_toml(config))


def prng_key(seed: int):
    """The run's typed PRNG key of ``seed`` (0 <= seed < 2**64).

    Below 2**32 it is ``jax.random.key(seed)`` (the key of every earlier version); from 2**32
    on, the high 32-bit word is folded into the key of the low word, so no two seeds share a
    stream (``jax.random.key`` alone keeps only the low 32 bits without 64-bit mode)."""
    import jax
    import numpy as np

    if not 0 <= seed < SEED_LIMIT:
        raise ValueError(f"config.seed: must be in [0, 2**64), got {seed}")
    key = jax.random.key(seed & 0xFFFFFFFF)
    if seed >> 32:
        key = jax.random.fold_in(key, np.uint32(seed >> 32))
    return key
