"""checkpoint.py: a checkpoint is resumed only when whole and consistent.

The consistent reference is the complete paper run's checkpoint made on an H100
(docs/paper_h100, written before the content hash): its 8 designs are re-derived here on the
CPU from the kept solutions. Each edit below must be refused with the file and the first
inconsistency named."""

import copy
import json
from pathlib import Path

import pytest

from atr_jax import cli
from atr_jax.atr import checkpoint

PAPER = Path(__file__).resolve().parents[1] / "docs" / "paper_h100" / "checkpoint.json"


@pytest.fixture(scope="module")
def paper_doc():
    return json.loads(PAPER.read_text())


def _write(path: Path, doc, rehash: bool = True) -> Path:
    doc = copy.deepcopy(doc)
    if rehash:  # an edit made to look whole: only the consistency checks can catch it
        doc["format"], doc["version"] = checkpoint.FORMAT, checkpoint.VERSION
        doc["sha256"] = checkpoint.content_hash(doc["config"], doc["state"])
    path.write_text(json.dumps(doc))
    return path


def test_save_load_roundtrip_and_legacy(tmp_path, paper_doc):
    # the legacy file (no hash) is read for analysis, but not resumed
    legacy = checkpoint.load(PAPER, require_hash=False)
    assert legacy["state"] == paper_doc["state"]
    with pytest.raises(checkpoint.CheckpointError, match="no format version or content hash"):
        checkpoint.load(PAPER)
    p = tmp_path / "checkpoint.json"
    checkpoint.save(p, paper_doc["config"], paper_doc["state"])
    doc = json.loads(p.read_text())
    assert doc["version"] == checkpoint.VERSION and len(doc["sha256"]) == 64
    back = checkpoint.load(p)
    assert back == {"config": paper_doc["config"], "state": paper_doc["state"]}


def test_edited_metric_breaks_the_hash(tmp_path, paper_doc):
    p = tmp_path / "checkpoint.json"
    checkpoint.save(p, paper_doc["config"], paper_doc["state"])
    text = p.read_text()
    doc = json.loads(text)
    doc["state"]["rows"][2]["mean_energy"] += 1.0
    p.write_text(json.dumps(doc))
    with pytest.raises(checkpoint.CheckpointError, match="content hash mismatch") as e:
        checkpoint.load(p)
    assert str(p) in str(e.value)


def _edit(fn):
    def edit(doc):
        fn(doc)
        return doc

    return edit


EDITS = [
    # (edit, text the error must hold)
    (_edit(lambda d: d["state"]["rows"][3]["upper"].__setitem__(5, 0.7)), "rows[3].upper"),
    (_edit(lambda d: d["state"]["rows"][0]["lower"].__setitem__(0, -0.3)), "rows[0].lower"),
    (
        _edit(lambda d: d["state"]["rows"][4].__setitem__("demoted", [0, 1, 2, 3])),
        "rows[4].demoted",
    ),
    (
        _edit(lambda d: d["state"]["rows"][2].__setitem__("quality_fraction", 0.99)),
        "rows[2].quality_fraction",
    ),
    (_edit(lambda d: d["state"]["rows"][1].__setitem__("mean_energy", 3.0)), "rows[1].mean_energy"),
    (
        _edit(
            lambda d: d["state"]["rows"][1]["objects"]["coffee_cup"].__setitem__("mean_energy", 1)
        ),
        "rows[1].objects.coffee_cup",
    ),
    (_edit(lambda d: d["state"]["rows"][5].__setitem__("levels", [4] * 24)), "rows[5].levels"),
    (_edit(lambda d: d["state"]["solutions"]["2"][0].__setitem__(0, 1.0)), "rows[3]"),
    (_edit(lambda d: d["state"]["energies"]["0"].pop()), "energies[0]"),
    (_edit(lambda d: d["state"].__setitem__("min_complexity", 7)), "min_complexity"),
    (_edit(lambda d: d["state"].__setitem__("stopped_because", None)), "stopped_because"),
    (_edit(lambda d: d["state"]["rows"].pop()), "stopped_because"),
    (_edit(lambda d: d["state"]["design"]["init"].__setitem__(9, 0.1)), "state.design.init"),
    (_edit(lambda d: d["state"].__setitem__("pending_demoted", [1])), "pending_demoted"),
    (_edit(lambda d: d["state"].pop("rows")), "missing key 'rows'"),
    (_edit(lambda d: d["config"].__setitem__("n_demote", 0)), "config.n_demote"),
    (_edit(lambda d: d["config"].__setitem__("n_demote", 3)), "rows[1]"),
    (_edit(lambda d: d["config"].__setitem__("colour", "red")), "unknown key 'colour'"),
]


@pytest.mark.parametrize("edit, where", EDITS, ids=[w for _, w in EDITS])
def test_inconsistent_checkpoint_refused(tmp_path, paper_doc, edit, where):
    p = _write(tmp_path / "checkpoint.json", edit(copy.deepcopy(paper_doc)))
    with pytest.raises(checkpoint.CheckpointError) as e:
        checkpoint.load(p)
    msg = str(e.value)
    assert msg.startswith(f"checkpoint {str(p)!r}: ") and where in msg, msg
    assert "\n" not in msg


@pytest.mark.parametrize(
    "text, where",
    [
        ("[]", "expected a JSON object, got list"),
        ('{"state": {}}', "missing key 'config'"),
        (None, "not valid JSON"),  # truncated
        ("", "not valid JSON"),
    ],
)
def test_malformed_file_named(tmp_path, text, where):
    p = tmp_path / "checkpoint.json"
    p.write_text(PAPER.read_text()[:5000] if text is None else text)
    with pytest.raises(checkpoint.CheckpointError) as e:
        checkpoint.load(p)
    assert str(e.value).startswith(f"checkpoint {str(p)!r}: ") and where in str(e.value)


@pytest.mark.parametrize("text", ["[]", '{"state": {}}', None])
def test_cli_resume_and_analyse_refuse_malformed_checkpoint(tmp_path, capsys, paper_doc, text):
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text(json.dumps(paper_doc["config"]))
    ckpt = out / "checkpoint.json"
    ckpt.write_text(PAPER.read_text()[:5000] if text is None else text)
    before = sorted(p.name for p in out.iterdir())
    rc = cli.main(["run", "--preset", "paper", "--out", str(out), "--resume", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(ckpt) in err[0], err
    assert cli.main(["analyse", str(out)]) == 2
    assert sorted(p.name for p in out.iterdir()) == before  # nothing written


def test_cli_resume_refuses_edited_design(tmp_path, capsys, paper_doc):
    # the case: one design limit edited (and the hash made to fit) in a mid-run file
    doc = copy.deepcopy(paper_doc)
    doc["state"]["rows"][3]["lower"][2] -= 0.05
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text(json.dumps(doc["config"]))
    _write(out / "checkpoint.json", doc)
    rc = cli.main(["run", "--preset", "paper", "--out", str(out), "--resume", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert str(out / "checkpoint.json") in err[0] and "rows[3].lower" in err[0], err


@pytest.mark.parametrize(
    "path",
    [
        ("rows", 0),
        ("rows", 1, "objects"),
        ("rows", 1, "objects", "coffee_cup"),
        ("rows", 2, "lower"),
        ("rows", 2, "demoted"),
        ("rows", 3, "index"),
        ("solutions", "1"),
        ("solutions", "1", 0),
        ("energies",),
        ("energies", "2"),
        ("design",),
        ("design", "upper"),
        ("grasps",),
        ("seconds",),
    ],
    ids=lambda p: ".".join(map(str, p)),
)
@pytest.mark.parametrize("value", [None, "x", {}], ids=["null", "str", "object"])
def test_wrong_types_anywhere_are_one_error(tmp_path, paper_doc, path, value):
    doc = copy.deepcopy(paper_doc)
    node = doc["state"]
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    p = _write(tmp_path / "checkpoint.json", doc)
    if path == ("grasps",) and value == {}:  # valid: no grasp to picture
        assert checkpoint.load(p)["state"]["grasps"] == {}
        return
    with pytest.raises(checkpoint.CheckpointError, match=r"^checkpoint '"):
        checkpoint.load(p)


def test_keyed_hash_refuses_a_forged_checkpoint(tmp_path, paper_doc):
    """A checkpoint edited and given a new content hash, without the run's secret, is refused;
    the key file is private, and a keyed checkpoint without its key is refused too."""
    import os
    import stat

    out = tmp_path / "run"
    out.mkdir()
    ckpt = out / "checkpoint.json"
    checkpoint.save(ckpt, paper_doc["config"], paper_doc["state"])
    key = out / checkpoint.KEY_NAME
    assert stat.S_IMODE(os.stat(key).st_mode) == 0o600
    assert len(checkpoint.load(ckpt)["state"]["rows"]) == len(paper_doc["state"]["rows"])
    doc = json.loads(ckpt.read_text())
    forged = copy.deepcopy(doc)
    forged["state"]["seconds"] = float(forged["state"]["seconds"]) + 1.0  # edited ...
    forged["sha256"] = checkpoint.content_hash(forged["config"], forged["state"])  # re-hashed
    ckpt.write_text(json.dumps(forged))
    with pytest.raises(checkpoint.CheckpointError, match="keyed hash mismatch"):
        checkpoint.load(ckpt)
    del forged["hmac"]
    ckpt.write_text(json.dumps(forged))
    with pytest.raises(checkpoint.CheckpointError, match="not signed"):
        checkpoint.load(ckpt)
    ckpt.write_text(json.dumps(doc))
    key.unlink()
    with pytest.raises(checkpoint.CheckpointError, match="run key .* is missing"):
        checkpoint.load(ckpt)


def test_a_checkpoint_with_flat_hold_keys_verifies_and_resumes(tmp_path, paper_doc):
    """A checkpoint of a version before the hold settings nested (flat ``hold_*`` keys)
    verifies and resumes under the same nested settings; a changed one is named dotted."""
    from atr_jax.atr import config

    doc = copy.deepcopy(paper_doc)
    doc["config"].update(planner="xla", hold_check=True, hold_backend="c", hold_prune=True)
    checkpoint.save(tmp_path / checkpoint.CHECKPOINT, doc["config"], doc["state"])
    saved = json.loads((tmp_path / checkpoint.CHECKPOINT).read_text())
    checkpoint.verify(saved)
    cfg = checkpoint.saved_config(saved["config"])
    assert cfg.hold == config.HoldSettings(backend="c", prune=True)
    assert "hold" not in saved["config"] and cfg.to_dict()["hold"]["backend"] == "c"
    state = checkpoint.resume_state(tmp_path, cfg, resume=True, log=lambda *a: None)
    assert state.n_done == len(paper_doc["state"]["rows"])
    with pytest.raises(ValueError, match=r"different config \(hold\.backend: 'c' -> 'mjx'\)"):
        checkpoint.resume_state(tmp_path, cfg.replace(**{"hold.backend": "mjx"}), resume=True)
