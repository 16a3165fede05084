"""What a run says while it runs: logging, and progress bars that are plain lines off a terminal.

The package logs to the ``atr_jax`` logger (:data:`LOGGER`): one INFO line per set-up stage
with its elapsed time, the progress lines below, warnings of the pre-flight checks. A library
user sees only warnings (Python's default); the command line calls :func:`configure`
(``--log-level``, ``--log-file``).

:func:`progress` is a :mod:`tqdm` bar where one can be drawn (a terminal, a notebook) and
otherwise a :class:`PlainProgress`, which logs one line per step with the bar's figures and
the elapsed time: a batch job's ``2>log`` holds lines, not carriage returns and escape codes.
"""

from __future__ import annotations

import logging
import re
import sys
import time
from pathlib import Path

LOGGER = "atr_jax"
LEVELS = ("debug", "info", "warning", "error")
STDERR_FORMAT = "%(asctime)s %(message)s"
FILE_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
DATE_FORMAT = "%H:%M:%S"


def configure(level: str = "info", log_file=None, stream=None):
    """Send the package's log records to ``stream`` (default: ``sys.stderr`` now) at ``level``
    and, with ``log_file``, to that file (appended, with dates and levels) at ``level`` or INFO,
    whichever is lower (a quiet run's file still holds its stages). Returns the function that undoes it (the command line
    runs it when the command ends, so in-process calls do not pile up handlers). Raises
    ``ValueError`` for an unknown level."""
    if level not in LEVELS:
        raise ValueError(f"--log-level: expected one of {LEVELS}, got {level!r}")
    logger = logging.getLogger(LOGGER)
    handlers: list[logging.Handler] = []
    h = logging.StreamHandler(sys.stderr if stream is None else stream)
    h.setFormatter(logging.Formatter(STDERR_FORMAT, DATE_FORMAT))
    h.setLevel(level.upper())
    handlers.append(h)
    if log_file is not None:
        path = Path(log_file)
        f = logging.FileHandler(path, mode="a", encoding="utf-8", delay=False)
        f.setFormatter(logging.Formatter(FILE_FORMAT))
        f.setLevel(min(logging.INFO, logging.getLevelName(level.upper())))
        handlers.append(f)
    before = (logger.level, logger.propagate)
    for x in handlers:
        logger.addHandler(x)
    logger.setLevel(min(x.level for x in handlers))
    logger.propagate = False

    def undo():
        for x in handlers:
            logger.removeHandler(x)
            x.close()
        logger.setLevel(before[0])
        logger.propagate = before[1]

    return undo


def get_logger(name: str) -> logging.Logger:
    """The package logger's child ``name`` (a module's ``__name__``)."""
    return logging.getLogger(name if name.startswith(LOGGER) else f"{LOGGER}.{name}")


def can_draw_bars(stream=None) -> bool:
    """Whether a bar can be drawn: ``stream`` (default ``sys.stderr``) is a terminal, or this
    is a Jupyter kernel (tqdm's notebook widget)."""
    stream = sys.stderr if stream is None else stream
    try:
        if stream.isatty():
            return True
    except (AttributeError, ValueError):  # a closed or odd stream
        pass
    return "ipykernel" in sys.modules


class PlainProgress:
    """A bar's stand-in off a terminal: each :meth:`update` logs one line ``desc: n/total
    (postfix) elapsed``; the postfix shows in the next line (as tqdm's bar shows it)."""

    def __init__(self, total: int, desc: str, initial: int = 0, level: int = logging.INFO):
        self.total, self.desc, self.n, self.level = total, desc, initial, level
        self.postfix, self.pending = "", False
        self.t0 = time.perf_counter()
        self.log = get_logger("progress")

    def update(self, n: int = 1) -> None:
        """``n`` steps done: the line is logged at the next :meth:`set_postfix`, update or
        :meth:`close` (one line per step, with the step's figures)."""
        self._flush()
        self.n += n
        self.pending = True

    def set_postfix(self, **values) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in values.items())
        self._flush()

    def _flush(self) -> None:
        if not self.pending:
            return
        extra = f" ({self.postfix})" if self.postfix else ""
        dt = time.perf_counter() - self.t0
        self.log.log(self.level, "%s: %d/%d%s, %.0f s", self.desc, self.n, self.total, extra, dt)
        self.postfix, self.pending = "", False

    def close(self) -> None:
        self._flush()


def progress(total: int, desc: str, enabled: bool = True, initial: int = 0, leave: bool = True):
    """A progress bar of ``total`` steps: :mod:`tqdm`'s where :func:`can_draw_bars`, else a
    :class:`PlainProgress` (an inner bar, ``leave=False``, logs at DEBUG); with ``enabled``
    False, a disabled tqdm bar (nothing shown)."""
    from tqdm.auto import tqdm

    if enabled and not can_draw_bars():
        level = logging.INFO if leave else logging.DEBUG
        return PlainProgress(total, desc, initial, level)
    return tqdm(total=total, desc=desc, disable=not enabled, initial=initial, leave=leave)


_ROLE = re.compile(r":[a-z]+:`~?([^`<]*?)(?:\s*<[^>]*>)?`")


def plain(text: str) -> str:
    """``text`` without reStructuredText markup, for ``--help``: ``` ``x`` ``` and
    ``:func:`~a.b.x``` become ``x``."""
    text = _ROLE.sub(
        lambda m: m.group(1).rsplit(".", 1)[-1] if "." in m.group(1) else m.group(1), text
    )
    return text.replace("``", "")


class Stage:
    """``with Stage("distance grid of 'mug'"):`` logs ``set-up: distance grid of 'mug' (3.2 s)``
    at INFO when the block ends (a line per set-up stage; ``seconds`` holds the time)."""

    def __init__(self, what: str, prefix: str = "set-up"):
        self.what, self.prefix, self.seconds = what, prefix, 0.0

    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, kind, *_):
        self.seconds = time.perf_counter() - self.t0
        if kind is None:
            get_logger("setup").info("%s: %s (%.1f s)", self.prefix, self.what, self.seconds)
        return False


__all__ = [
    "DATE_FORMAT",
    "FILE_FORMAT",
    "LEVELS",
    "LOGGER",
    "STDERR_FORMAT",
    "PlainProgress",
    "Stage",
    "can_draw_bars",
    "configure",
    "get_logger",
    "plain",
    "progress",
]
