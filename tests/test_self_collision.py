"""The self-collision matrix of hands read from MJCF, against MuJoCo's own ``mj_collision`` on
random postures: every pair MuJoCo finds in contact is tested by the planner or listed as left
out, the planner's sphere/capsule test never reports a collision MuJoCo does not, always-in-
contact pairs are dropped with their ``<exclude>`` line, and hands that cannot run are refused
by ``atr-jax run`` with one line, nothing written. The fixtures (``tests/data/hands``: a
parallel gripper, a Barrett-like and an Allegro-like hand) run the whole loop at smoke size."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import jax
import mujoco
import numpy as np
import pytest
from conftest import paper_hand_xml

from atr_jax import cli
from atr_jax.atr import config
from atr_jax.model import hand_model, kinematics, mjcf_hand, self_collision
from atr_jax.planning import energy
from atr_jax.reports import report

ROOT = Path(__file__).resolve().parents[1]
HANDS = ROOT / "tests" / "data" / "hands"
GRIPPER = ROOT / "examples" / "gripper" / "gripper.xml"
FIXTURES = {  # name: (file, HandSpec fields)
    "parallel": (HANDS / "parallel_gripper.xml", dict(close={"*": 0.05})),
    "barrett": (HANDS / "barrett_like.xml", dict(close={"*_flex": 1.0, "*_tip": 0.5})),
    "allegro": (
        HANDS / "allegro_like.xml",
        dict(close={"*_flex": 1.0, "*_medial": 1.0, "*_distal": 0.5}),
    ),
    "gripper": (GRIPPER, dict(close={"*_prox": 1.0, "*_dist": 0.5}, keyframe="preshape")),
}
BARRETT_ALWAYS = {("palm", "f1_proximal"), ("palm", "f2_proximal")}


def _spec(name: str, **fields) -> mjcf_hand.HandSpec:
    path, kw = FIXTURES[name]
    return mjcf_hand.HandSpec(fields.pop("mjcf", path), sag=0.004, **{**kw, **fields})


def _quiet(fn, *args):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args)


def _mujoco_contacts(model, data, qpos, hand_bodies) -> set[tuple[str, str]]:
    """Body pairs of the hand in contact (``dist < 0``) by ``mj_collision`` at ``qpos``."""
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    mujoco.mj_collision(model, data)
    out = set()
    for c in data.contact[: data.ncon]:
        a, b = (int(model.geom_bodyid[g]) for g in c.geom)
        if a in hand_bodies and b in hand_bodies and c.dist < 0:
            out.add((model.body(min(a, b)).name, model.body(max(a, b)).name))
    return out


_segments = jax.jit(jax.vmap(energy.segment_distance))  # the planner's segment distance


def _planner_collisions(hm: hand_model.HandModel, data) -> set[tuple[str, str]]:
    """Body pairs whose primitives the planner's self-collision test finds overlapping, the
    primitives placed by MuJoCo's body frames (float64)."""
    lay, model = hm.layout, hm.source.model
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in lay.capsule_body]
    xmat = data.xmat[ids].reshape(-1, 3, 3)
    a = data.xpos[ids] + np.einsum("pij,pj->pi", xmat, lay.capsule_a)
    b = data.xpos[ids] + np.einsum("pij,pj->pi", xmat, lay.capsule_b)
    i, j = np.asarray(lay.capsule_pairs, np.int64).reshape(-1, 2).T
    seg = np.asarray(_segments(a[i], b[i], a[j], b[j]), np.float64)
    hit = seg < lay.capsule_radius[i] + lay.capsule_radius[j]
    return {
        tuple(sorted((lay.capsule_body[x], lay.capsule_body[y])))
        for x, y in zip(i[hit], j[hit], strict=True)
    }


def _check_against_mujoco(spec: mjcf_hand.HandSpec, n_postures: int, seed: int = 1) -> dict:
    """Every MuJoCo contact pair on random postures is tested by the planner or listed as
    left out; a planner collision is a MuJoCo contact. Returns counts."""
    hm = _quiet(hand_model.from_spec, spec)
    mh = hm.source
    matrix = mh.collision
    entry = {p: k for k, p in enumerate(matrix.pairs)}
    order = {n: i for i, n in enumerate(mh.body_names)}
    key = lambda p: tuple(sorted(p, key=order.get))  # noqa: E731  (the matrix's pair order)
    lay = hm.layout
    planner_pairs = {key((lay.capsule_body[i], lay.capsule_body[j])) for i, j in lay.capsule_pairs}
    assert planner_pairs == set(matrix.tested)  # the planner tests exactly the tested pairs
    model, data = mh.model, mujoco.MjData(mh.model)
    hand_bodies = {int(b) for b in mh.body_ids}
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(mh.design.lower, np.float64), np.asarray(mh.design.upper, np.float64)
    counts = {"mujoco": 0, "planner": 0, "dropped": 0}
    for _ in range(n_postures):
        qpos = np.array(model.qpos0)
        qpos[mh.qpos_adr] = rng.uniform(lo, hi)
        seen = {key(p) for p in _mujoco_contacts(model, data, qpos, hand_bodies)}
        for p in seen:
            assert p in entry, p  # every pair of bodies with geoms is in the matrix
            k = entry[p]
            if matrix.reason[k] in self_collision.TESTED_REASONS:
                assert p in planner_pairs
            else:
                counts["dropped"] += 1
        counts["mujoco"] += len(seen)
        mine = {key(p) for p in _planner_collisions(hm, data)}
        assert mine <= seen, mine - seen  # inscribed primitives: never a false collision
        counts["planner"] += len(mine)
    return counts


@pytest.mark.parametrize("name", ["parallel", "barrett", "allegro", "gripper"])
def test_every_mujoco_contact_is_tested_or_listed(name):
    counts = _check_against_mujoco(_spec(name), n_postures=300)
    print(name, counts)
    assert counts["mujoco"] > 0 and counts["planner"] > 0
    if name == "barrett":
        assert counts["dropped"] > 0


def test_shadow_hand_contacts_tested_or_listed(tmp_path):
    import importlib.util

    make = ROOT / "examples" / "shadow_hand" / "make.py"
    spec_ = importlib.util.spec_from_file_location("shadow_make", make)
    mod = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(mod)
    xml = mod.write(tmp_path / "shadow_with_contacts.xml")
    spec = mjcf_hand.HandSpec(xml, palm="rh_palm", close=mod.CLOSE, sag=0.004)
    counts = _check_against_mujoco(spec, n_postures=40)
    print("shadow", counts)
    assert counts["mujoco"] > 0


def test_barrett_palm_knuckle_pairs_dropped_with_exclude_lines(tmp_path):
    with pytest.warns(UserWarning) as record:
        matrix = mjcf_hand.collision_matrix(_spec("barrett"))
    always = {matrix.pairs[k] for k, r in enumerate(matrix.reason) if r == "always in contact"}
    assert always == BARRETT_ALWAYS
    lines = " ".join(str(w.message) for w in record)
    for a, b in BARRETT_ALWAYS:
        assert self_collision.exclude_line((a, b)) in lines
    assert matrix.n_legal > 0 and not set(matrix.tested) & BARRETT_ALWAYS
    # the same hand with the <exclude> lines in the file: the same tested pairs, no warning
    path = tmp_path / "barrett_excluded.xml"
    text = FIXTURES["barrett"][0].read_text()
    excludes = "".join(self_collision.exclude_line(p) for p in sorted(BARRETT_ALWAYS))
    path.write_text(text.replace("</worldbody>", f"</worldbody><contact>{excludes}</contact>"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        edited = mjcf_hand.collision_matrix(_spec("barrett", mjcf=path))
    assert edited.tested == matrix.tested
    assert {
        edited.pairs[k] for k, r in enumerate(edited.reason) if r == "<exclude>"
    } == BARRETT_ALWAYS
    # hand.drop_pairs drops a pair; hand.keep_pairs tests an always pair (and then no posture
    # is legal: the hand as it was before the matrix)
    dropped = _quiet(mjcf_hand.collision_matrix, _spec("barrett", drop_pairs=[["palm", "f3_*"]]))
    assert ("palm", "f3_distal") not in dropped.tested
    assert dropped.reason[dropped.pairs.index(("palm", "f3_distal"))] == "hand.drop_pairs"
    with pytest.raises(
        ValueError, match=r"^hand\.mjcf: no legal posture: self-collision in all 2000"
    ):
        _quiet(mjcf_hand.check, _spec("barrett", keep_pairs=[["palm", "*_proximal"]]))


def test_paper_hand_read_back_drops_its_always_touching_links(tmp_path):
    """The paper hand's MJCF read back as a user's hand: each proximal twist link overlaps the
    palm and the distal twist link at every posture (joint bodies without geometry between
    them, so MuJoCo's parent filter does not apply); the matrix drops exactly those."""
    path = paper_hand_xml(tmp_path / "paper.xml")
    close = {"*/proximal_flexion": 1.0, "*/distal_flexion": 0.5}
    spec = mjcf_hand.HandSpec(path, contacts="*/c*", close=close, keyframe="init")
    with pytest.warns(UserWarning, match="<exclude body1="):
        m = mjcf_hand.collision_matrix(spec)
    always = {m.pairs[k] for k, r in enumerate(m.reason) if r == "always in contact"}
    fingers = ("left", "middle", "right", "opposing")
    assert always == {("palm", f"{f}/proximal_twist") for f in fingers} | {
        (f"{f}/proximal_twist", f"{f}/distal_twist") for f in fingers
    }
    assert ("left/distal_twist", "middle/distal_twist") in m.tested and m.n_legal > 0


def test_contype_conaffinity_and_explicit_pairs_honoured(tmp_path):
    base = mjcf_hand.collision_matrix(_spec("gripper"))
    assert {("f0_distal", "f1_distal"), ("f0_distal", "f2_distal")} <= set(base.tested)
    # f0's distal geoms in a collision group of their own (contype = conaffinity = 2; the
    # others have 1 and 1): MuJoCo never collides them with the rest of the hand
    text = GRIPPER.read_text()
    for g in ("f0_distal", "f0_tip"):
        text = text.replace(f'<geom name="{g}" ', f'<geom name="{g}" contype="2" conaffinity="2" ')
    path = tmp_path / "filtered.xml"
    path.write_text(text)
    m = mjcf_hand.collision_matrix(_spec("gripper", mjcf=path))
    for k, pair in enumerate(m.pairs):
        if "f0_distal" in pair and m.reason[k] not in ("parent and child", "one rigid body"):
            assert m.reason[k] == "contype/conaffinity" and pair not in m.tested, pair
    assert ("f1_distal", "f2_distal") in m.tested
    # an explicit <pair> of the two fingertips tests f0_distal / f1_distal again, with the
    # tips' primitives only
    path.write_text(
        text.replace(
            "</worldbody>", '</worldbody><contact><pair geom1="f0_tip" geom2="f1_tip"/></contact>'
        )
    )
    m = mjcf_hand.collision_matrix(_spec("gripper", mjcf=path))
    assert ("f0_distal", "f1_distal") in m.tested and ("f0_distal", "f2_distal") not in m.tested
    lay = hand_model.from_spec(_spec("gripper", mjcf=path)).layout
    model = mujoco.MjModel.from_xml_path(str(path))
    tips = [
        (i, j)
        for i, j in lay.capsule_pairs
        if {lay.capsule_body[i], lay.capsule_body[j]} == {"f0_distal", "f1_distal"}
    ]
    assert tips and all(
        np.allclose(lay.capsule_a[i], lay.capsule_b[i])  # spheres: the tips, not the capsules
        and np.allclose(
            lay.capsule_a[i],
            model.geom("f0_tip").pos
            if lay.capsule_body[i] == "f0_distal"
            else model.geom("f1_tip").pos,
        )
        for i, _ in tips
    )


def test_matrix_is_in_the_report_and_the_run_folder_format():
    hm = _quiet(hand_model.from_spec, _spec("barrett"))
    d = hm.describe()["self_collision"]
    assert (
        d["n_samples"] == 2000
        and d["seed"] == 0
        and len(d["pairs"]) == len(hm.source.collision.pairs)
    )
    rep = {"hand": {"self_collision": d}}
    csv = report.report_md.self_collision_csv(rep).splitlines()
    assert csv[0] == "body1,body2,contact,fraction,at_init,tested,reason"
    assert "palm,f1_proximal,always,1,1,0,always in contact" in csv
    md = report.report_md.self_collision_markdown(rep)
    assert "| palm / f1_proximal | 100% | no | always in contact |" in md
    # a different seed or sample count: another matrix, the same classes for the always pairs
    other = _quiet(
        mjcf_hand.collision_matrix, _spec("barrett", collision_seed=3, collision_samples=300)
    )
    assert other.n_samples == 300 and other.seed == 3
    assert {
        other.pairs[k] for k, r in enumerate(other.reason) if r == "always in contact"
    } == BARRETT_ALWAYS


def test_allegro_two_joint_knuckles_follow_mujoco():
    """Kinematics of bodies with two joints (spread + flexion) against ``mj_kinematics``, float64."""
    path, kw = FIXTURES["allegro"]
    model = mujoco.MjModel.from_xml_path(str(path))
    design = mjcf_hand.check(path, **kw)
    assert len(design.names) == 16 and design.names[:2] == ("ff_spread", "ff_flex")
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        kin = kinematics.from_model(model, "palm", np.float64, joints=design.names)
        assert kin.body_names[1] == "ff_proximal[ff_spread]" and kin.body_names[2] == "ff_proximal"
        real = [i for i, n in enumerate(kin.body_names) if n == model.body(kin.body_mjid[i]).name]
        ids = np.asarray(kin.body_mjid)[real]
        assert len(real) == model.nbody - 1  # every body of the hand once
        err = 0.0
        for _ in range(12):
            q = rng.uniform(
                np.asarray(design.lower, np.float64), np.asarray(design.upper, np.float64)
            )
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            xpos, xmat = kinematics.forward(
                kin, np.asarray(data.xpos[1]), np.asarray(data.xmat[1]).reshape(3, 3), q
            )
            spos, _ = kinematics.sites(kin, xpos, xmat)
            err = max(
                err,
                np.abs(np.asarray(xpos)[real] - data.xpos[ids]).max(),
                np.abs(np.asarray(xmat)[real] - data.xmat[ids].reshape(-1, 3, 3)).max(),
                np.abs(np.asarray(spos) - data.site_xpos).max(),
            )
    assert err < 1e-12, err


def _config(tmp_path: Path, name: str, extra: str = "", **hand) -> Path:
    path, kw = FIXTURES[name]
    fields = {**kw, **hand}
    close = ", ".join(f'"{k}" = {v}' for k, v in fields.pop("close").items())
    lines = [f'mjcf = "{fields.pop("mjcf", path).as_posix()}"', f"close = {{ {close} }}"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in fields.items()]
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(
        'preset = "smoke"\nobjects = ["doorknob"]\nn_chains = 4\nn_steps = 60\ntop_k = 2\n'
        f"max_iterations = 0\nn_demote = 1\nhold.check = false\n{extra}\n[hand]\nsag = 0.004\n"
        + "\n".join(lines)
        + "\n"
    )
    return cfg


def _run(cfg: Path, out: Path) -> int:
    return cli.main(["run", "--config", str(cfg), "--out", str(out), "--quiet"])


REFUSED = [
    # the gripper's fingertips overlapping at its initial posture (in 21 % of random ones)
    (
        "gripper",
        dict(keyframe="tight"),
        "config.hand.keyframe: bodies 'f0_distal' and 'f1_distal' collide at the initial posture",
    ),
    # the Barrett-like hand with its always-colliding palm pairs forced into the test
    (
        "barrett",
        dict(keep_pairs=[["palm", "*_proximal"]]),
        "config.hand.mjcf: no legal posture: self-collision in all 2000 random postures "
        "(worst pair: 'palm' and 'f1_proximal', in contact in 100% of them)",
    ),
]


@pytest.mark.parametrize("name, hand, message", REFUSED, ids=["initial", "no_legal"])
def test_a_hand_that_cannot_run_exits_2_with_one_line(tmp_path, capsys, name, hand, message):
    if hand.get("keyframe") == "tight":
        xml = tmp_path / "gripper_tight.xml"
        xml.write_text(
            GRIPPER.read_text().replace(
                "</keyframe>",
                '<key name="tight" qpos="0 0 0 1 0 0 0  0.2 0.3  0.2 0.3  0.2 0.3"/></keyframe>',
            )
        )
        hand = {**hand, "mjcf": xml}
    out = tmp_path / "out"
    assert _run(_config(tmp_path, name, **hand), out) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "Warning" not in ln]
    err = [ln for ln in err if ln.startswith("atr-jax:")]
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["parallel", "barrett", "allegro"])
def test_fixture_hands_run_the_whole_loop(tmp_path, name):
    out = tmp_path / "run"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert _run(_config(tmp_path, name), out) == 0
    rep = json.loads((out / "report.json").read_text())
    report.validate_report(rep)
    m = rep["hand"]["self_collision"]
    dropped = {tuple(p["bodies"]) for p in m["pairs"] if p["reason"] == "always in contact"}
    assert dropped == (BARRETT_ALWAYS if name == "barrett" else set())
    said = " ".join(str(w.message) for w in caught)
    assert all(self_collision.exclude_line(p) in said for p in dropped)
    csv = (out / "self_collision.csv").read_text().splitlines()
    assert len(csv) == len(m["pairs"]) + 1
    assert "## Self-collision matrix" in (out / "report.md").read_text()
    assert rep["iterations"][0]["budget"]["mean_legal_iterations"] > 0


def test_hand_table_overrides_round_trip_and_are_checked(tmp_path):
    cfg_path = _config(
        tmp_path, "barrett", drop_pairs=[["palm", "f3_*"]], collision_samples=500, collision_seed=2
    )
    cfg = config.load(cfg_path)
    assert cfg.hand.drop_pairs == (("palm", "f3_*"),) and cfg.hand.collision_samples == 500
    again = tmp_path / "again.toml"
    config.save(cfg, again)
    assert config.load(again).hand == cfg.hand
    # the defaults are not written: a config without the settings reads as before
    plain = config.hand_dict(mjcf_hand.HandSpec(HANDS / "barrett_like.xml", close={"*": 1.0}))
    assert not {"drop_pairs", "keep_pairs", "collision_samples", "collision_seed"} & set(plain)
    for key, value, message in [
        ("drop_pairs", '"palm"', "config.hand.drop_pairs: wrong type str"),
        ("keep_pairs", '[["palm", 1]]', "config.hand.keep_pairs: expected [[body glob, body glob]"),
        ("collision_samples", "1.5", "config.hand.collision_samples: wrong type float"),
    ]:
        bad = tmp_path / f"bad_{key}.toml"
        bad.write_text(_config(tmp_path, "parallel").read_text() + f"{key} = {value}\n")
        with pytest.raises(ValueError, match="^" + re.escape(message)):
            config.load(bad)
