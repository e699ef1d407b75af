"""A pseudo-terminal endpoint for a virtual serial device.

The client (dynamixel-sdk, pyserial) opens the slave path like a USB-serial port; the
emulator reads and writes the master side. The emulator keeps its own slave fd open so
that a client closing and re-opening the port does not hang up the pty.
"""

from __future__ import annotations

import os
import select
import termios
import tty

#: termios speed constant -> bit/s, for the rates a serial device might be set to
_SPEEDS = {
    getattr(termios, f"B{rate}"): rate
    for rate in (
        9600,
        19200,
        57600,
        115200,
        230400,
        460800,
        500000,
        576000,
        921600,
        1000000,
        1152000,
        1500000,
        2000000,
        2500000,
        3000000,
        3500000,
        4000000,
    )
    if hasattr(termios, f"B{rate}")
}


class PtyEndpoint:
    def __init__(self) -> None:
        self.master_fd, self._slave_fd = os.openpty()
        # Raw mode: no echo, no line discipline, no CR/LF translation - a serial line, not a tty.
        tty.setraw(self._slave_fd, termios.TCSANOW)
        attrs = termios.tcgetattr(self._slave_fd)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(self._slave_fd, termios.TCSANOW, attrs)
        os.set_blocking(self.master_fd, False)
        self.path = os.ttyname(self._slave_fd)
        self.closed = False

    def read(self, timeout_s: float) -> bytes:
        """Whatever the client has written, waiting up to ``timeout_s``; b"" on timeout."""
        if self.closed:
            return b""
        r, _, _ = select.select([self.master_fd], [], [], timeout_s)
        if not r:
            return b""
        try:
            return os.read(self.master_fd, 65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:  # EIO: no client has the slave open right now
            return b""

    def has_input(self) -> bool:
        """Whether the client has written bytes nobody has read yet (does not wait)."""
        if self.closed:
            return False
        try:
            r, _, _ = select.select([self.master_fd], [], [], 0)
        except (OSError, ValueError):
            return False
        return bool(r)

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view and not self.closed:
            try:
                n = os.write(self.master_fd, view)
                view = view[n:]
            except (BlockingIOError, InterruptedError):
                select.select([], [self.master_fd], [], 0.01)

    def baudrate(self) -> int | None:
        """The line speed the client set on its side (termios), or None when it is not one
        of the standard rates (a client that never set one leaves the pty's default)."""
        if self.closed:
            return None
        try:
            speed = termios.tcgetattr(self._slave_fd)[4]
        except (OSError, termios.error):
            return None
        return _SPEEDS.get(speed)

    def discard_input(self) -> None:
        """Drop whatever the client wrote and nobody read (e.g. after a simulated stall)."""
        while self.read(0):
            pass

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for fd in (self.master_fd, self._slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass
