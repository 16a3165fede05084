"""console.py and the command line's console: log lines off a terminal, ``--log-file``,
``--help`` without markup, ``--version``."""

import io
import logging
import re

import pytest

from atr_jax import __version__, cli
from atr_jax.atr import config
from atr_jax.util import console


def test_progress_off_a_terminal_is_one_plain_line_per_step(tmp_path, monkeypatch):
    """Off a terminal a bar is a :class:`PlainProgress`: one log line per step, with the figures
    set after it (tqdm's postfix), no escape codes; an inner bar logs at DEBUG only; on a
    terminal it is tqdm's bar."""
    err = io.StringIO()
    undo = console.configure("info", tmp_path / "run.log", stream=err)
    try:
        bar = console.progress(3, "ATR iterations", initial=1)
        assert isinstance(bar, console.PlainProgress)
        for q in (0.9, 0.8):
            bar.update(1)
            bar.set_postfix(q=f"{q:.2f}")
        inner = console.progress(2, "objects", leave=False)
        inner.update(1)
        inner.close()
        bar.close()
        with console.Stage("object 'mug' loaded"):
            pass
    finally:
        undo()
    lines = err.getvalue().splitlines()
    assert [line.split(" ", 1)[1] for line in lines] == [
        "ATR iterations: 2/3 (q=0.90), 0 s",
        "ATR iterations: 3/3 (q=0.80), 0 s",
        "set-up: object 'mug' loaded (0.0 s)",
    ]
    assert "\x1b" not in err.getvalue() and "\r" not in err.getvalue()
    logged = (tmp_path / "run.log").read_text().splitlines()
    assert len(logged) == 3 and " INFO atr_jax.setup: set-up: object 'mug'" in logged[2]
    assert not logging.getLogger(console.LOGGER).handlers  # undone: in-process calls stay clean
    monkeypatch.setattr(console, "can_draw_bars", lambda stream=None: True)
    assert not isinstance(console.progress(3, "x"), console.PlainProgress)
    assert not isinstance(console.progress(3, "x", enabled=False), console.PlainProgress)


def test_help_has_no_markup_and_says_choices_and_defaults(capsys):
    texts = []
    for argv in (["--help"], ["run", "--help"], ["check", "--help"], ["analyse", "--help"]):
        with pytest.raises(SystemExit) as e:
            cli.main(argv)
        assert e.value.code == 0
        texts.append(capsys.readouterr().out)
    for text in texts:
        assert "``" not in text and not re.search(r":[a-z]+:`", text), text
    top, run, check, analyse = texts
    assert "--log-level {debug,info,warning,error}" in top and "--log-file PATH" in top
    assert "check" in top.split("\n\n")[1]  # the summary names every command
    assert "--preset {smoke,cpu,paper}" in run and "(default: cpu)" in run
    assert "--seed SEED" in run and "PRNG seed" in run
    assert "(default: 256)" in check and "--preset {smoke,cpu,paper}" in check
    assert re.search(r"DIR +a run folder", analyse)
    assert cli.PRESET_CHOICES == config.PRESET_NAMES and cli.LOG_LEVELS == console.LEVELS


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"atr-jax {__version__}"


def test_plain_strips_rst_roles_and_literals():
    text = "The ``atr-jax`` run: :func:`~atr_jax.runs.driver.run`, :class:`HandModel`."
    assert console.plain(text) == "The atr-jax run: run, HandModel."


def test_unwritable_log_file_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "no" / "such" / "dir" / "run.log"
    assert cli.main(["--log-file", str(bad), "check", "--preset", "huge"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"atr-jax: error: {bad}")
