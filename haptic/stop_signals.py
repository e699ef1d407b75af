"""The signals that end a session the way Ctrl-C does, and how a block is made to obey them.

Process-wide, so below every layer: the servo driver's EP (torque off on every way out) and
the ``collect`` command (between EPs the devices and the virtual rig close) both install
the same handlers, and the CLI names the signal in its last line.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

#: the signals that end an EP (and a session) the way SIGTERM does: torque off, the grasp in
#: flight not written, exit 128 + the signal. SIGHUP is a dropped SSH session, SIGQUIT is
#: Ctrl-backslash, SIGUSR1/2 are what some process supervisors and job schedulers send.
STOP_SIGNALS = tuple(
    getattr(signal, n)
    for n in ("SIGTERM", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2")
    if hasattr(signal, n)
)


class Terminated(SystemExit):
    """A stop signal (:data:`STOP_SIGNALS`): unwinds like Ctrl-C, then exits with 128 + the signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(128 + int(signum))
        self.signum = int(signum)

    @property
    def signal_name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"


def raise_terminated(signum, frame) -> None:
    raise Terminated(signum)


def install_stop_handlers(handler) -> dict[int, object]:
    """``handler`` for every stop signal; the previous handlers, for :func:`restore_handlers`."""
    return {s: signal.signal(s, handler) for s in STOP_SIGNALS}


def restore_handlers(previous: dict[int, object]) -> None:
    for s, h in previous.items():
        signal.signal(s, h if h is not None else signal.SIG_DFL)


@contextlib.contextmanager
def signals_held(enabled: bool, restore: dict[int, object]) -> Iterator[None]:
    """Ctrl-C and the stop signals held while the block runs (a second one must not cut a
    torque-off short); then SIGINT's handler back and the stop signals' set to ``restore``,
    and the first signal held raised: :class:`Terminated` for a stop signal, else
    KeyboardInterrupt. ``enabled`` False (not the main thread, where Python cannot set
    handlers): the block just runs."""
    pending: list[int] = []
    if enabled:
        old_int = signal.signal(signal.SIGINT, lambda s, f: pending.append(s))
        install_stop_handlers(lambda s, f: pending.append(s))
    try:
        yield
    finally:
        if enabled:
            signal.signal(signal.SIGINT, old_int)
            restore_handlers(restore)
    if pending:
        stop = next((s for s in pending if s != signal.SIGINT), None)
        if stop is not None:
            raise Terminated(stop)
        raise KeyboardInterrupt
