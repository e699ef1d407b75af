"""The servo bus's serial port: dynamixel-sdk's PortHandler, held for one session.

:func:`port_handler_class` subclasses the SDK's ``PortHandler`` (the SDK itself is not
edited): the port is opened with pyserial's ``exclusive=True`` (an flock taken before it
is configured, :mod:`haptic.drivers.exclusive`), every reply timeout has a floor, the reply
wait sleeps in select(), and an OS error on the port (the adapter unplugged, the virtual
rig behind a pty killed) is one :class:`~haptic.errors.DeviceLostError` naming it.
"""

from __future__ import annotations

import os
import select
import stat

from ..errors import DeviceLostError

#: the least reply timeout on a pseudo-terminal. Behind a pty answers a program (the virtual
#: rig), not a servo's firmware, and it shares the CPUs with everything else: on the 2-core
#: VM its replies took up to 39 ms at load 5 and 61 ms at load 23, past the SDK's own ~34 ms
#: (benchmarks/virtual_reply_latency.py). Kept well below the EP's Bus Watchdog (100 ms), so
#: that a reply lost (an injected fault) or later still is retried before the servos stop.
VIRTUAL_PACKET_TIMEOUT_MS = 50.0
#: Linux's Unix98 pty slave majors (136..143): /dev/pts/N
_PTY_SLAVE_MAJORS = range(136, 144)

#: bytes a reply wait may still take once its timeout has passed: the SDK's rxPacket looks at
#: its clock only while a packet is incomplete, so a line that never stops sending (a
#: babbling device, a device at another baud rate) would keep it reading for ever. Two of the
#: SDK's largest packets (1 KiB): a reply already waiting when the time is up is still read
MAX_BYTES_PAST_TIMEOUT = 2 * 1024


def is_pseudo_terminal(port: str) -> bool:
    """True when ``port`` is a pty slave, i.e. an emulated device such as the virtual rig."""
    try:
        st = os.stat(port)
    except OSError:
        return False
    return stat.S_ISCHR(st.st_mode) and os.major(st.st_rdev) in _PTY_SLAVE_MAJORS


def latency_timer_advice(port_name: str, tty: str, ms: int) -> str:
    """What to do about an adapter whose FTDI latency timer is ``ms`` (> 1) ms."""
    return (
        f"{port_name}: the USB-serial latency timer is {ms} ms, which caps the servo loop "
        f"at about {1000 / (2 * ms):.0f} Hz; set it to 1 ms: "
        f"echo 1 | sudo tee /sys/bus/usb-serial/devices/{tty}/latency_timer "
        "(or install the udev rule in firmware_notes/servo_setup.md)"
    )


def port_handler_class():
    """dynamixel-sdk's PortHandler with a floor under every reply timeout, and a reply wait
    that sleeps in select() instead of spinning: the SDK polls a non-blocking read in a busy
    loop, which on a small machine takes a whole core from the device (or emulator) that
    must answer. Same bytes, same timeouts otherwise."""
    import termios

    import dynamixel_sdk as sdk
    import serial

    from . import exclusive

    #: what a port that vanished under the driver raises: the adapter unplugged, or the
    #: virtual rig behind a pty killed (EIO from tcdrain, "readiness to read but no data")
    gone = (serial.SerialException, OSError, termios.error)

    class PortHandler(sdk.PortHandler):
        min_packet_timeout_ms = 0.0
        bytes_past_timeout = 0
        #: for the message when the port vanishes (set by ServoBus.open)
        device_name = "the servo adapter"
        remedy = "plug it back in"
        _hold = None

        def setupPort(self, cflag_baud):
            # the SDK's own, with the port locked for this session (before it is configured)
            if self.is_open:
                self.closePort()
            self.ser = serial.Serial(
                port=self.port_name,
                baudrate=self.baudrate,
                bytesize=serial.EIGHTBITS,
                timeout=0,
                exclusive=True,
            )
            self.is_open = True
            self._hold = exclusive.hold(self.port_name)
            self.ser.reset_input_buffer()
            self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
            return True

        def closePort(self):
            try:
                super().closePort()
            finally:
                if self._hold is not None:
                    self._hold.release()
                    self._hold = None

        def lost(self, exc) -> DeviceLostError:
            why = getattr(exc, "strerror", None) or (exc.args[-1] if exc.args else exc)
            if "returned no data" in str(why):  # pyserial's words for a hung-up port
                why = "the port hung up"
            return DeviceLostError(
                f"{self.device_name} on {self.port_name} disappeared ({why})",
                port=self.port_name,
                remedy=self.remedy,
            )

        def clearPort(self):
            try:
                super().clearPort()
            except gone as exc:
                raise self.lost(exc) from None

        def writePort(self, packet):
            try:
                return super().writePort(packet)
            except gone as exc:
                raise self.lost(exc) from None

        def setPacketTimeout(self, packet_length):
            # the SDK's formula with its own LATENCY_TIMER of 16 ms, whatever another user of
            # the module set that global to (the tests do, for their bare-SDK calls)
            self.packet_start_time = self.getCurrentTime()
            self.packet_timeout = max(
                (self.tx_time_per_byte * packet_length) + 16 * 2.0 + 2.0, self.min_packet_timeout_ms
            )
            self.bytes_past_timeout = 0

        def setPacketTimeoutMillis(self, msec):
            super().setPacketTimeoutMillis(max(msec, self.min_packet_timeout_ms))
            self.bytes_past_timeout = 0

        def readPort(self, length):
            # isPacketTimeout() zeroes packet_timeout when it fires: past it either way
            late = self.getCurrentTime() - self.packet_start_time > self.packet_timeout
            if late and self.bytes_past_timeout >= MAX_BYTES_PAST_TIMEOUT:
                return b""  # the SDK sees its packet incomplete and times out
            try:
                data = self.ser.read(length)
            except gone as exc:
                raise self.lost(exc) from None
            if late:
                self.bytes_past_timeout += len(data)
            if not data and self.packet_timeout:
                # the SDK calls again at once: wait for a byte, at most 1 ms, so that its own
                # timeout check still runs often
                try:
                    select.select([self.ser.fileno()], [], [], 0.001)
                except (OSError, ValueError, AttributeError):  # closed, or no fileno (Windows)
                    pass
            return data

    return PortHandler
