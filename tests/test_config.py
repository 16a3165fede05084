"""RunConfig.validate: every check rejects a value just out of range (naming the field) and
accepts the boundary value; seeds of every accepted size get their own PRNG stream."""

import dataclasses
import json
import math

import jax
import numpy as np
import pytest

from atr_jax.atr import config
from atr_jax.atr.config import RunConfig

BASE = config.PRESETS["smoke"]  # n_chains 12, top_k 4, two objects

# (changes just out of range, the field the error must name). One row per check in
# RunConfig.validate, so removing any single check fails a row.
BAD = [
    # type checks: int, float, bool and str fields
    ({"n_chains": 12.0}, "n_chains"),
    ({"n_demote": True}, "n_demote"),
    ({"energy_threshold": "15"}, "energy_threshold"),
    ({"friction": False}, "friction"),
    ({"batch_objects": 1}, "batch_objects"),
    ({"init": 3}, "init"),
    # float fields must be finite
    ({"memory_budget_gb": math.inf}, "memory_budget_gb"),
    ({"energy_threshold": math.inf}, "energy_threshold"),
    ({"energy_threshold": 10**400}, "energy_threshold"),  # an int too large for a float
    ({"friction": math.inf}, "friction"),
    ({"friction": math.nan}, "friction"),
    # value checks
    ({"preset": "huge"}, "preset"),
    ({"n_chains": 0}, "n_chains"),
    ({"n_chains": config.MAX_CHAINS + 1, "top_k": 1}, "n_chains"),
    ({"n_chains": config.MAX_CHAINS // 2 + 1, "batch_objects": True}, "n_chains"),  # 2 objects
    ({"n_steps": 0}, "n_steps"),
    ({"step_reading": "graspit", "n_steps": 30_000}, "n_steps"),  # 0 real iterations
    ({"step_reading": "steps"}, "step_reading"),
    ({"top_k": 0}, "top_k"),
    ({"top_k": 13}, "top_k"),  # > n_chains = 12
    ({"chunk_size": -1}, "chunk_size"),
    ({"memory_budget_gb": -1e-9}, "memory_budget_gb"),
    ({"energy_threshold": 0.0}, "energy_threshold"),
    ({"min_fraction": -1e-9}, "min_fraction"),
    ({"min_fraction": 1.0 + 1e-9}, "min_fraction"),
    ({"n_demote": 0}, "n_demote"),
    ({"n_demote": 25}, "n_demote"),
    ({"utility_variant": "mean"}, "utility_variant"),
    ({"max_iterations": -1}, "max_iterations"),
    ({"max_iterations": 25}, "max_iterations"),
    ({"init": "zeros"}, "init"),
    ({"posture": "eigen"}, "posture"),
    ({"search": "sgd"}, "search"),
    ({"refine_steps": 0}, "refine_steps"),
    ({"refine_learning_rate": 2.0}, "refine_learning_rate"),
    ({"solution": "final"}, "solution"),
    ({"friction": -1e-9}, "friction"),
    ({"tries_per_turn": -1}, "tries_per_turn"),
    ({"tries_per_turn": 12}, "tries_per_turn"),
    ({"planner": "fast"}, "planner"),
    ({"seed": -1}, "seed"),
    ({"seed": 2**64}, "seed"),
    ({"objects": ()}, "objects"),
    ({"objects": ["two_liter_bottle"]}, "objects"),  # a list, not a tuple
    ({"objects": ("teapot",)}, "objects"),
    ({"objects": ("aerosol_can", "aerosol_can")}, "objects"),
    # the physics check (atr_jax.grasp.hold): nested settings, named as users write them
    ({"hold.check": 1}, "hold.check"),
    ({"hold.settle_steps": -1}, "hold.settle_steps"),
    ({"hold.settle_steps": 100_001}, "hold.settle_steps"),
    ({"hold.shake_steps": 0}, "hold.shake_steps"),
    ({"hold.shake_steps": 100_001}, "hold.shake_steps"),
    ({"hold.max_displacement": 0.0}, "hold.max_displacement"),
    ({"hold.max_displacement": 1.0 + 1e-9}, "hold.max_displacement"),
    ({"hold.max_displacement": math.nan}, "hold.max_displacement"),
    ({"hold.max_rotation_deg": 0.0}, "hold.max_rotation_deg"),
    ({"hold.max_rotation_deg": 180.0 + 1e-9}, "hold.max_rotation_deg"),
    ({"hold.prune": True, "hold.check": False}, "hold.prune"),
    ({"hold.backend": "gpu"}, "hold.backend"),
    ({"hold": {"check": False}}, "hold"),  # a table, not the settings object
    ({"hand": "gripper.xml"}, "hand"),  # a path, not a [hand] table
]

# The boundary values, just inside: accepted.
GOOD = [
    {"n_chains": 12, "top_k": 12},
    {"n_chains": config.MAX_CHAINS, "top_k": 1},
    {"n_chains": config.MAX_CHAINS // 2, "batch_objects": True},
    {"n_steps": 1},
    {"step_reading": "graspit", "n_steps": 30_001},
    {"top_k": 1},
    {"chunk_size": 0},
    {"memory_budget_gb": 0.0},
    {"energy_threshold": 1e-9},
    {"min_fraction": 0.0},
    {"min_fraction": 1.0},
    {"n_demote": 1},
    {"n_demote": 24},
    {"max_iterations": 0},
    {"max_iterations": 24},
    {"friction": 0.0},
    {"tries_per_turn": 0},
    {"tries_per_turn": 11},
    {"planner": "xla"},
    {"planner": "auto"},
    {"seed": 0},
    {"seed": 2**64 - 1},
    {"preset": "custom"},
    {"utility_variant": "spread", "init": "default", "solution": "preshape"},
    {"hold.settle_steps": 0, "hold.shake_steps": 1},
    {"hold.settle_steps": 100_000, "hold.shake_steps": 100_000},
    {"hold.max_displacement": 1.0, "hold.max_rotation_deg": 180.0},
    {"hold.prune": True, "hold.check": True, "hold.backend": "c"},
    {"hold.check": False, "hold.backend": "mjx"},
]


@pytest.mark.parametrize("changes, field", BAD, ids=[f"{f}={c}"[:60] for c, f in BAD])
def test_value_just_out_of_range_rejected_naming_the_field(changes, field):
    cfg = BASE.replace(**changes)
    with pytest.raises(ValueError) as e:
        cfg.validate()
    msg = str(e.value)
    assert msg.startswith((f"config.{field}:", f"config.{field}[")), msg
    assert "\n" not in msg


@pytest.mark.parametrize("changes", GOOD, ids=[str(c)[:60] for c in GOOD])
def test_boundary_values_accepted(changes):
    cfg = BASE.replace(**changes)
    assert cfg.validate() is cfg


def test_every_field_has_a_rejected_value():
    fields = {f.name for f in config.FIELDS} | set(config.GROUPS)
    assert fields == {f for _, f in BAD}


def test_from_dict_and_toml_reject_non_finite(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("energy_threshold = inf\n")
    with pytest.raises(ValueError, match=r"^config\.energy_threshold: .*inf"):
        config.load(p)
    j = tmp_path / "c.json"
    j.write_text('{"friction": NaN}')
    with pytest.raises(ValueError, match=r"^config\.friction: .*nan"):
        config.load(j)


def test_unreadable_config_names_the_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_bytes(b"seed = 1\n\xff\xfe\n")  # not UTF-8
    with pytest.raises(ValueError, match="config: cannot read") as e:
        config.load(p)
    assert str(p) in str(e.value)


def _data(key):
    return np.asarray(jax.random.key_data(key)).tolist()


@pytest.mark.parametrize("seed", [0, 1, 12345, 2**31, 2**32 - 1])
def test_seeds_below_2_32_keep_their_keys(seed):
    # the keys (and so the results) of every run made before 64-bit seeds
    assert _data(config.prng_key(seed)) == _data(jax.random.key(seed))


def test_large_seeds_have_their_own_streams():
    seeds = [0, 1, 2**32 - 1, 2**32, 2**32 + 1, 2**33, 2**63, 2**64 - 1]
    keys = [tuple(_data(config.prng_key(s))) for s in seeds]
    assert len(set(keys)) == len(seeds)
    # the draws differ too (2**32 aliased seed 0 before)
    a = jax.random.uniform(config.prng_key(0), (8,))
    b = jax.random.uniform(config.prng_key(2**32), (8,))
    assert not np.allclose(a, b)
    with pytest.raises(ValueError, match="config.seed"):
        config.prng_key(2**64)


def test_defaults_are_the_cpu_preset():
    """``RunConfig()`` says ``preset="cpu"``, so its every field is the cpu preset's."""
    assert config.RunConfig() == config.PRESETS["cpu"]
    assert config.from_dict({}) == config.RunConfig()


def test_every_field_declares_its_role():
    """A setting is added in one place: its field declares whether it changes results, may
    differ between batched replicates, can be set by --set, has its own flag and choices."""
    keys = {"speed_only", "per_replicate", "set_by", "flag", "choices"}
    for f in [*dataclasses.fields(RunConfig), *config.FIELDS]:  # nested settings too
        assert set(f.metadata) == keys, f.name
    assert [f.name for f in config.FIELDS if f.name.startswith("hold.")] == [
        f"hold.{f.name}" for f in dataclasses.fields(config.HoldSettings)
    ]
    assert {f"hold.{k}" for k in ("check", "prune", "backend")} <= set(config.PER_REPLICATE)
    assert config.SPEED_ONLY == ("chunk_size", "memory_budget_gb", "tries_per_turn")
    assert "seed" in config.PER_REPLICATE and "n_chains" not in config.PER_REPLICATE
    assert set(config.NOT_SETTABLE) == {"preset", "objects", "hand", "seed"}
    assert {f.name for f in config.FLAGS} == {"chunk_size", "memory_budget_gb", "planner"}
    assert config.PLANNER_CHOICES == ("auto", "xla", "fused")


def test_choices_are_checked_from_the_declaration():
    for f in config.CHOICE_FIELDS:
        with pytest.raises(ValueError, match=f"config.{f.name}: invalid value 'nope'"):
            RunConfig().replace(**{f.name: "nope"}).validate(files=False)


def test_result_differences_ignore_speed_only_fields():
    saved = RunConfig().to_dict()
    now = RunConfig(chunk_size=64, tries_per_turn=3, n_demote=2)
    assert config.result_differences(saved, now) == ["n_demote: 4 -> 2"]


def test_parse_set_single_value():
    assert config.parse_set("n_demote=2", single=True) == ("n_demote", (2,))
    with pytest.raises(ValueError, match="--set n_demote: one value"):
        config.parse_set("n_demote=2,3", single=True)
    with pytest.raises(ValueError, match="--set seed: not settable"):
        config.parse_set("seed=1", single=True)


# a config with every hold setting away from its default, in the three forms a file may give
HOLD = config.HoldSettings(
    check=True,
    settle_steps=7,
    shake_steps=9,
    max_displacement=0.03,
    max_rotation_deg=20.0,
    prune=True,
    backend="c",
)
HOLD_TABLE = {
    "check": True,
    "settle_steps": 7,
    "shake_steps": 9,
    "max_displacement": 0.03,
    "max_rotation_deg": 20.0,
    "prune": True,
    "backend": "c",
}


def test_hold_settings_are_written_nested_and_read_in_every_form(tmp_path):
    cfg = BASE.replace(hold=HOLD).validate()
    d = cfg.to_dict()
    assert d["hold"] == HOLD_TABLE and not any(k.startswith("hold_") for k in d)
    assert config.from_dict(d) == cfg
    p = tmp_path / "c.toml"
    config.save(cfg, p)  # the TOML round trip
    assert config.load(p) == cfg
    # a config file's [hold] table, dotted keys, and the flat keys of older versions
    lines = [f"{k} = {json.dumps(v)}\n" for k, v in HOLD_TABLE.items()]  # JSON's are TOML's
    table, dotted = "".join(lines), "".join(f"hold.{x}" for x in lines)
    flat = "".join(f"hold_{x}" for x in lines)
    for text in ('preset = "smoke"\n[hold]\n' + table, 'preset = "smoke"\n' + dotted, flat):
        p.write_text(text)
        assert config.load(p, BASE) == cfg, text
    # a partial table keeps the base's other hold settings
    assert config.from_dict(
        {"hold": {"prune": True}}, cfg.replace(hold=config.HoldSettings())
    ).hold == (config.HoldSettings(prune=True))


@pytest.mark.parametrize(
    "d, message",
    [
        ({"hold": {"check": False}, "hold_check": True}, "config.hold_check: hold.check is given"),
        ({"hold": {"bakend": "c"}}, "config.hold.bakend: unknown key"),
        ({"hold_bakend": "c"}, "config.hold_bakend: unknown key"),
        ({"hold": [1]}, "config.hold: expected a table"),
        ({"hold": {"settle_steps": 1.5}}, "config.hold.settle_steps: expected an integer, got 1.5"),
    ],
)
def test_bad_hold_tables_are_refused_naming_the_field(d, message):
    with pytest.raises(ValueError) as e:
        config.from_dict(d)
    assert str(e.value).startswith(message) and "\n" not in str(e.value), str(e.value)


def test_an_older_runs_flat_hold_keys_are_the_same_settings():
    """A checkpoint or report written before the hold settings nested (flat ``hold_*`` keys)
    loads as the nested settings and resumes against them; a real change is named dotted."""
    from atr_jax.atr import checkpoint

    cfg = BASE.replace(hold=HOLD).validate()
    old = {k: v for k, v in cfg.to_dict().items() if k != "hold"}
    old.update({f"hold_{k}": v for k, v in HOLD_TABLE.items()})
    assert checkpoint.saved_config(old) == cfg
    assert config.result_differences(old, cfg) == []
    assert config.result_differences(old, cfg.replace(**{"hold.backend": "mjx"})) == [
        "hold.backend: 'c' -> 'mjx'"
    ]
    # a config from before the hold check existed: the default settings
    older = {k: v for k, v in old.items() if not k.startswith("hold_")}
    assert checkpoint.saved_config(older).hold == config.HoldSettings()
    # the speed-only rule and the per-replicate roles read nested names
    assert config.flat_dict(old) == config.flat_dict(cfg.to_dict())
    assert "hold.prune" in config.flat_dict(old)


def test_replace_and_value_take_dotted_names():
    cfg = BASE.replace(**{"hold.prune": True, "hold.backend": "mjx", "n_chains": 8})
    assert cfg.hold == config.HoldSettings(prune=True, backend="mjx") and cfg.n_chains == 8
    assert cfg.value("hold.backend") == "mjx" and cfg.value("n_chains") == 8
    with pytest.raises(ValueError, match="config.hold: given whole and as hold.prune"):
        BASE.replace(**{"hold": config.HoldSettings(), "hold.prune": True})
    assert config.parse_set("hold.backend=c", single=True) == ("hold.backend", ("c",))
