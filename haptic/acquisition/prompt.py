"""The operator's answer at a collect prompt: one key on a terminal, a line from a pipe.

On a terminal the technician presses Enter, ``r`` or ``q`` and the answer counts at once:
the terminal is put in cbreak mode (no line editing, no echo; Ctrl-C still interrupts) for
the read only, and put back as it was on every way out (an answer, Ctrl-C, SIGTERM, an
error). Keys pressed before the prompt (during the EP) are discarded, so a stray Enter
pressed while the fingers squeeze does not start the next grasp unasked. From a pipe (a
script, a test) each answer is a line, as before.
"""

from __future__ import annotations

import os
import sys

ENTER = ""
#: what a key means: Enter (both line endings a terminal may send) and Ctrl-D (end of input)
_ENTER_BYTES = (b"\n", b"\r")
_EOF_BYTE = b"\x04"


def _tty_fd(stream) -> int | None:
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return None
    return fd if os.isatty(fd) else None


def _key_names(keys: tuple[str, ...]) -> str:
    names = ["Enter" if k == ENTER else k for k in keys]
    return ", ".join(names[:-1]) + " or " + names[-1] if len(names) > 1 else names[0]


def read_key(console, text: str, keys: tuple[str, ...] = (ENTER, "r", "q"), *, stream=None) -> str:
    """Show ``text`` and return the answer: ``""`` for Enter, else the key, lowercased.

    A key not in ``keys`` on a terminal gets a reminder of the keys there are (once per
    prompt) and the prompt waits on; end of input (Ctrl-D, a closed pipe) raises EOFError,
    as ``input()`` does. From a pipe the line is returned as it came: the caller refuses
    what it does not take.
    """
    stream = stream if stream is not None else sys.stdin
    fd = _tty_fd(stream)
    if fd is None:
        return console.input(text)
    import termios

    saved = termios.tcgetattr(fd)
    cbreak = termios.tcgetattr(fd)
    cbreak[3] &= ~(termios.ICANON | termios.ECHO)
    cbreak[6][termios.VMIN], cbreak[6][termios.VTIME] = 1, 0
    try:
        termios.tcsetattr(fd, termios.TCSAFLUSH, cbreak)  # FLUSH: drop keys typed during the EP
        console.print(text, end="")
        reminded = False
        while True:
            b = os.read(fd, 1)
            if not b or b == _EOF_BYTE:
                console.print()
                raise EOFError
            key = ENTER if b in _ENTER_BYTES else b.decode("latin-1").lower()
            if key in keys:
                console.print(key or "", highlight=False)
                return key
            if not reminded:
                reminded = True
                console.print(f"(press {_key_names(keys)}) ", end="", highlight=False)
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
