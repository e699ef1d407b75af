"""Logging for people who want to see what the rig did: off by default, one switch.

``haptic -v ...`` shows INFO (retries, reconnects, skipped files, aborted grasps, late
steps in total), ``-vv`` DEBUG (every late control step, every device opened, reconnect
attempts). ``HAPTIC_LOG=debug`` (or info, warning, error) does the same without the flag,
also for library use and for the virtual rig's own process (which inherits it). Messages
go to stderr as ``haptic: LEVEL logger: message``.
"""

from __future__ import annotations

import logging
import os
import sys

ENV_VAR = "HAPTIC_LOG"
_LEVELS = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
}


def level_from(verbose: int = 0, env: str | None = None) -> int | None:
    """-v count first, then ``$HAPTIC_LOG``; None when logging stays off."""
    if verbose:
        return logging.DEBUG if verbose > 1 else logging.INFO
    env = (env if env is not None else os.environ.get(ENV_VAR, "")).strip().lower()
    if not env:
        return None
    if env not in _LEVELS:
        from .errors import UsageError

        raise UsageError(
            f"${ENV_VAR}={env!r} is not a log level", hint="use one of: " + ", ".join(_LEVELS)
        )
    return _LEVELS[env]


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time (a test runner swaps it)."""

    @property  # type: ignore[override]
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


class _PlainFormatter(logging.Formatter):
    """A message names files, labels and what devices sent: shown escaped, on one line."""

    def formatMessage(self, record: logging.LogRecord) -> str:  # noqa: N802 - logging's name
        from .text import MAX_MESSAGE_CHARS, clean

        safe = logging.makeLogRecord(
            {**record.__dict__, "message": clean(record.message, MAX_MESSAGE_CHARS)}
        )
        return super().formatMessage(safe)


def setup(verbose: int = 0) -> None:
    """Send the ``haptic`` loggers to stderr at the level asked for (idempotent)."""
    level = level_from(verbose)
    root = logging.getLogger("haptic")
    if level is None:
        return
    root.setLevel(level)
    if not any(getattr(h, "_haptic", False) for h in root.handlers):
        handler = _StderrHandler()
        handler.setFormatter(_PlainFormatter("haptic: %(levelname)s %(name)s: %(message)s"))
        handler._haptic = True  # type: ignore[attr-defined]
        root.addHandler(handler)
    if verbose:  # the virtual rig's process and other children log alike
        os.environ[ENV_VAR] = logging.getLevelName(level).lower()
