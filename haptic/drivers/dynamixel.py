"""The servo bus of the two actuated fingers: two Dynamixel XL430-W250 on Protocol 2.0.

Built on the unmodified low-level ``dynamixel_sdk`` API (PortHandler, PacketHandler(2.0),
GroupSyncWrite, GroupSyncRead). Per control step the exploratory procedure costs one
GroupSyncWrite of Goal PWM and one GroupSyncRead of Present PWM/Load/Velocity/Position for
both servos. Hardware errors must be polled (:meth:`ServoBus.check_hardware_errors`): the
sync read, like the SDK's GroupSyncRead, drops each servo's status error byte, so an
overload is otherwise invisible.

Torque is never left on: :meth:`ServoBus.ep_session` turns it off on return, exception,
Ctrl-C and SIGTERM/SIGHUP/SIGQUIT/SIGUSR1/SIGUSR2, and :meth:`ServoBus.close` does it again,
best effort. For the ways out no handler sees (SIGKILL, a dead host, an unplugged U2D2) the
EP arms each servo's own Bus Watchdog (:data:`EP_BUS_WATCHDOG`): silence on the bus for
longer than that stops the servos without the host.

A reply is taken only from the servo asked and with the parameter count asked; after any
failed try the servo is resynchronised (a marker READ, everything before its reply thrown
away) before its next transaction, so a reply later than its timeout is a retry, never a
reading of another register (see "Late replies" in firmware_notes/servo_setup.md).

Set-up writes two EEPROM registers when (and only when) they differ: Operating Mode 16
(PWM) and PWM Limit; it also sets Return Delay Time to 0, which every loop-rate-minded
Dynamixel set-up does (factory default 250 = 0.5 ms per reply).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import signal
import stat
import struct
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import (
    ConfigError,
    DeviceInUseError,
    ServoCommunicationError,
    ServoError,
    ServoHardwareError,
    ServoWatchdogError,
)
from . import dxl_registers as reg
from .dxl_port import port_handler_class
from .dxl_state import ServoState, torque_lost

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from ..config import ServoConfig

# dynamixel_sdk result codes (robotis_def), repeated so that importing this module stays
# cheap and the names read well in our logic
COMM_SUCCESS = 0
COMM_PORT_BUSY = -1000
COMM_TX_FAIL = -1001
COMM_RX_TIMEOUT = -3001
COMM_RX_CORRUPT = -3002
#: ours, not the SDK's: a status packet that is not the answer asked for (a late reply of an
#: earlier transaction: another length, or another servo's where one servo was asked)
COMM_RX_STALE = -3900

# Protocol 2.0 instructions and packet offsets (dynamixel_sdk's robotis_def and
# protocol2_packet_handler), for the transactions the driver frames itself
_INST_PING, _INST_READ, _INST_WRITE, _INST_REBOOT = 1, 2, 3, 8
_PKT_ID, _PKT_LENGTH_L, _PKT_LENGTH_H, _PKT_INSTRUCTION, _PKT_ERROR = 4, 5, 6, 7, 8
#: a status packet's LENGTH field counts instruction, error and CRC besides the parameters
_STATUS_OVERHEAD = 4
#: the lengths of the resynchronising READ (from address 0: Model Number .. Drive Mode, so
#: the ID register at 7 is in it), used in turn: no other transaction's reply has 8..11
#: parameters (register reads 1, 2 or 4, PING 3, the sample 12, the state block 35,
#: acknowledgements 0), and two
#: resyncs in a row never wait for the same length
_MARKER_LENGTHS = (8, 9, 10, 11)
#: at most this many status packets are read (and thrown away) while waiting for one reply:
#: the wait is bounded by its timeout anyway; this bounds it against a babbling bus too
_MAX_PACKETS_PER_WAIT = 16

#: Present PWM (124, int16), Load (126, int16), Velocity (128, int32), Position (132, int32)
_SAMPLE = struct.Struct("<hhii")
assert _SAMPLE.size == reg.SAMPLE_LENGTH and reg.PRESENT_POSITION.address - reg.SAMPLE_START == 8
_PWM_LOAD = struct.Struct("<hh")
_PWM, _LOAD = 1 / reg.PWM_FULL_SCALE, 1 / reg.LOAD_FULL_SCALE
_DPS, _DEG = reg.RPM_PER_VELOCITY_UNIT * 6.0, reg.DEG_PER_PULSE
#: where Linux shows each USB-serial adapter's FTDI latency timer
SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")
#: how long a servo may take to answer again after REBOOT
REBOOT_WAIT_S = 2.0
#: the least reply timeout on a pseudo-terminal. Behind a pty answers a program (the virtual
#: rig), not a servo's firmware, and it shares the CPUs with everything else: on the 2-core
#: VM its replies took up to 39 ms at load 5 and 61 ms at load 23, past the SDK's own ~34 ms
#: (benchmarks/virtual_reply_latency.py). Kept well below the EP's Bus Watchdog (100 ms), so
#: that a reply lost (an injected fault) or later still is retried before the servos stop.
VIRTUAL_PACKET_TIMEOUT_MS = 50.0
#: Linux's Unix98 pty slave majors (136..143): /dev/pts/N
_PTY_SLAVE_MAJORS = range(136, 144)


def is_pseudo_terminal(port: str) -> bool:
    """True when ``port`` is a pty slave, i.e. an emulated device such as the virtual rig."""
    try:
        st = os.stat(port)
    except OSError:
        return False
    return stat.S_ISCHR(st.st_mode) and os.major(st.st_rdev) in _PTY_SLAVE_MAJORS


class LatencyTimerWarning(UserWarning):
    """The USB-serial adapter buffers replies for more than 1 ms."""


@dataclass(frozen=True)
class ServoInfo:
    servo_id: int
    model_number: int
    firmware_version: int
    input_voltage_v: float
    temperature_c: float
    hardware_error_status: int


@dataclass(frozen=True)
class ServoSample:
    t_s: float  #: time.monotonic() half-way through the sync read
    position_deg: np.ndarray  #: (2,) left, right; zero offsets applied
    pwm_frac: np.ndarray  #: (2,) Present PWM / 885
    load_frac: np.ndarray  #: (2,) Present Load / 1000
    velocity_dps: np.ndarray | None = None  #: (2,) Present Velocity in deg/s


@dataclass
class BusStats:
    transactions: int = 0
    retries: int = 0
    rx_timeouts: int = 0
    corrupt_packets: int = 0
    hardware_errors: int = 0
    reboots: int = 0
    #: status packets thrown away as late replies of earlier transactions (never data)
    stale_replies: int = 0
    #: resynchronising READs sent after a failed transaction (:meth:`ServoBus._resync`)
    resyncs: int = 0


#: Bus Watchdog armed for the EP, in its units of 20 ms: 5 = 100 ms. The EP sends an
#: instruction every 10 ms control step and the longest legitimate gap between two is one
#: sync-read reply timeout before its retry (the SDK's ~34 ms), so 100 ms is ten missed
#: steps and never a normal loop; a finger at the EP's top PWM moves only a few degrees in
#: 100 ms, and a SIGKILLed host leaves the servos stopped well inside half a second.
EP_BUS_WATCHDOG = 5
assert EP_BUS_WATCHDOG * reg.BUS_WATCHDOG_S_PER_UNIT <= 0.1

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


_Terminated = Terminated  # the old private name


def raise_terminated(signum, frame) -> None:
    raise Terminated(signum)


_raise_terminated = raise_terminated


def install_stop_handlers(handler) -> dict[int, object]:
    """``handler`` for every stop signal; the previous handlers, for :func:`restore_handlers`."""
    return {s: signal.signal(s, handler) for s in STOP_SIGNALS}


def restore_handlers(previous: dict[int, object]) -> None:
    for s, h in previous.items():
        signal.signal(s, h if h is not None else signal.SIG_DFL)


class ServoBus:
    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 1_000_000,
        ids: tuple[int, int] = (1, 2),
        pwm_limit: int = reg.PWM_FULL_SCALE,
        retries: int = 3,
        zero_deg: tuple[float, float] = (0.0, 0.0),
        packet_timeout_ms: float | None = None,
        min_packet_timeout_ms: float | None = None,
        virtual: bool | None = None,
    ) -> None:
        """``packet_timeout_ms``: the sync-read reply timeout; None keeps the SDK's own
        (2 x its LATENCY_TIMER of 16 ms + 2 ms + the bytes' time), which is safe on any
        adapter. A lower value makes each retry after a lost reply cheaper.
        ``min_packet_timeout_ms``: a floor under every reply timeout; None: 0 on a serial
        adapter, :data:`VIRTUAL_PACKET_TIMEOUT_MS` on a virtual bus. ``virtual``: the bus is
        emulated, which changes that floor and the advice of a failure; None: when the port
        is a pseudo-terminal."""
        if len(ids) != 2 or ids[0] == ids[1]:
            raise ConfigError(f"servo ids {ids!r}: need two different ids (left, right)")
        if not 0 <= pwm_limit <= reg.PWM_FULL_SCALE:
            raise ConfigError(f"PWM limit {pwm_limit} is outside 0..{reg.PWM_FULL_SCALE}")
        self.port_name = port
        self.baudrate = int(baudrate)
        self.ids = (int(ids[0]), int(ids[1]))
        self.pwm_limit = int(pwm_limit)
        self.retries = int(retries)
        self.zero_deg = np.asarray(zero_deg, dtype=float)
        self._zero = (float(zero_deg[0]), float(zero_deg[1]))
        self.packet_timeout_ms = packet_timeout_ms
        self.min_packet_timeout_ms = min_packet_timeout_ms
        #: an emulated bus (the virtual rig); None: decided by open() (is the port a pty?)
        self._virtual_arg = virtual
        self.virtual = bool(virtual)
        self.stats = BusStats()
        self.infos: list[ServoInfo] = []
        #: warnings found at open (e.g. the latency timer), for callers that print them
        self.warnings: list[str] = []
        self._port = None
        self._ph = None
        self._gsw = None
        self._gsr = None
        self._pwm_max_frac = self.pwm_limit / reg.PWM_FULL_SCALE
        #: servos whose replies may be out of step with our requests (a transaction of theirs
        #: failed, so its reply may still come): each is resynchronised before its next one
        self._unsynced: set[int] = set()
        self._marker_turn = 0
        #: inside an EP with torque on: the poll also expects each servo to be driving
        self._driving = False

    @classmethod
    def from_config(cls, cfg: ServoConfig) -> ServoBus:
        """From the ``[servos]`` section (a whole RigConfig is accepted too)."""
        cfg = getattr(cfg, "servos", cfg)
        if cfg.port is None:
            raise ConfigError(
                "no servo port configured (servos.port)",
                hint='set port = "/dev/ttyUSB0" under [servos] in haptic.toml, or use --virtual',
            )
        return cls(
            cfg.port,
            baudrate=cfg.baudrate,
            ids=cfg.ids,
            pwm_limit=cfg.pwm_limit,
            retries=cfg.retries,
            zero_deg=(cfg.left_zero_deg, cfg.right_zero_deg),
        )

    @property
    def where(self) -> str:
        """The port, for messages (``haptic.drivers.interfaces.Device``)."""
        return self.port_name

    # -- connection ----------------------------------------------------------------------
    def open(self) -> list[ServoInfo]:
        """Open the port, ping both servos, check they are XL430-W250; their identities."""
        import dynamixel_sdk as sdk

        if self._port is not None:
            return self.infos
        self.virtual = (
            self._virtual_arg
            if self._virtual_arg is not None
            else is_pseudo_terminal(self.port_name)
        )
        port = port_handler_class()(self.port_name)
        floor = self.min_packet_timeout_ms
        port.min_packet_timeout_ms = float(
            floor if floor is not None else VIRTUAL_PACKET_TIMEOUT_MS if self.virtual else 0.0
        )
        if self.virtual:
            port.device_name = "the virtual rig's servo bus"
            port.remedy = "start 'haptic rig virtual' again"
        if port.getCFlagBaud(self.baudrate) <= 0:
            raise ConfigError(
                f"baud rate {self.baudrate} is not supported by dynamixel-sdk's PortHandler",
                hint="use 57600, 115200, 1000000, 2000000, 3000000 or 4000000",
            )
        try:
            port.setBaudRate(self.baudrate)  # opens the port
        except Exception as exc:  # serial.SerialException, OSError
            raise self._open_error(exc) from None
        self._port = port
        self._ph = sdk.PacketHandler(2.0)
        self._gsw = sdk.GroupSyncWrite(port, self._ph, reg.GOAL_PWM.address, reg.GOAL_PWM.size)
        self._gsr = sdk.GroupSyncRead(port, self._ph, reg.SAMPLE_START, reg.SAMPLE_LENGTH)
        for i in self.ids:
            self._gsw.addParam(i, [0, 0])
            self._gsr.addParam(i)
        # whatever used the bus before us (a crashed run, Dynamixel Wizard) may have left a
        # reply in flight: every servo is resynchronised once before its first transaction
        self._unsynced = set(self.ids)
        try:
            self._check_latency_timer()
            self.infos = [self._identify(i) for i in self.ids]
        except BaseException:
            self._close_port()
            raise
        return self.infos

    def _open_error(self, exc: Exception) -> ServoError | DeviceInUseError:
        from . import exclusive

        code = getattr(exc, "errno", None)
        text = str(exc)
        if exclusive.is_lock_refusal(exc):
            return DeviceInUseError(
                "the servo bus on " + exclusive.in_use_message(self.port_name),
                port=self.port_name,
                hint="one session per rig: wait for it to end, or stop it",
            )
        if code == errno.ENOTTY or "Inappropriate ioctl" in text:
            return ServoCommunicationError(
                f"{self.port_name} is not a serial port (no tty settings)",
                port=self.port_name,
                hint="set servos.port to the U2D2's port: ls /dev/ttyUSB* /dev/serial/by-id/",
            )
        if code == errno.EACCES or "Permission denied" in text:
            return ServoCommunicationError(
                f"permission denied opening {self.port_name}",
                port=self.port_name,
                hint="add yourself to the dialout group: sudo usermod -aG dialout $USER, then log out and in",
            )
        if code == errno.ENOENT or "No such file" in text:
            return ServoCommunicationError(
                f"no serial port {self.port_name}",
                port=self.port_name,
                hint="is the U2D2 plugged in? ls /dev/ttyUSB* /dev/serial/by-id/, then set servos.port",
            )
        if code == errno.EBUSY or "busy" in text.lower():
            return ServoCommunicationError(
                f"{self.port_name} is in use by another program",
                port=self.port_name,
                hint="close Dynamixel Wizard or any other program using it",
            )
        return ServoCommunicationError(f"cannot open {self.port_name}: {text}", port=self.port_name)

    def _check_latency_timer(self) -> None:
        ms = self.latency_timer_ms()
        if ms is not None and ms > 1:
            tty = self._tty_name()
            msg = (
                f"{self.port_name}: the USB-serial latency timer is {ms} ms, which caps the servo loop "
                f"at about {1000 / (2 * ms):.0f} Hz; set it to 1 ms: "
                f"echo 1 | sudo tee /sys/bus/usb-serial/devices/{tty}/latency_timer "
                "(or install the udev rule in firmware_notes/servo_setup.md)"
            )
            self.warnings.append(msg)
            warnings.warn(LatencyTimerWarning(msg), stacklevel=3)

    def _tty_name(self) -> str:
        return Path(os.path.realpath(self.port_name)).name

    def latency_timer_ms(self) -> int | None:
        """The FTDI latency timer of the adapter, or None (a pty, or not a usb-serial device)."""
        p = SYSFS_USB_SERIAL / self._tty_name() / "latency_timer"
        try:
            return int(p.read_text().strip())
        except (OSError, ValueError):
            return None

    def _identify(self, servo_id: int) -> ServoInfo:
        model, fw = self._ping(servo_id)
        if model != reg.MODEL_NUMBER_XL430_W250:
            raise ServoError(
                f"servo {servo_id} on {self.port_name} is model number {model}, not an XL430-W250 "
                f"({reg.MODEL_NUMBER_XL430_W250})",
                port=self.port_name,
                servo_id=servo_id,
                hint="check servos.left_id / right_id: another Dynamixel answers on that id",
            )
        volts = self.read_register(servo_id, reg.PRESENT_INPUT_VOLTAGE) * reg.VOLT_PER_UNIT
        temp = float(self.read_register(servo_id, reg.PRESENT_TEMPERATURE))
        hw = self.read_register(servo_id, reg.HARDWARE_ERROR_STATUS)
        return ServoInfo(servo_id, model, fw, round(volts, 1), temp, hw)

    def _ping(self, servo_id: int) -> tuple[int, int]:
        data, _ = self._transact(servo_id, "PING", _INST_PING, b"", 3)
        model = data[0] | data[1] << 8
        fw = self.read_register(servo_id, reg.FIRMWARE_VERSION)
        return model, fw

    def close(self) -> None:
        """Torque off (best effort, never raises), then close the port."""
        if self._port is None:
            return
        self._safe_stop()
        self._close_port()

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.closePort()
            except Exception:
                pass

    def __enter__(self) -> ServoBus:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _require_open(self) -> None:
        if self._port is None:
            raise ServoError(
                f"servo bus on {self.port_name} is not open",
                port=self.port_name,
                hint="call open() or use the bus as a context manager",
            )

    # -- transactions ----------------------------------------------------------------------
    def _count_failure(self, result: int) -> None:
        # a stale reply was counted where it was seen (stale_replies), one per packet
        if result == COMM_RX_TIMEOUT:
            self.stats.rx_timeouts += 1
        elif result == COMM_RX_CORRUPT:
            self.stats.corrupt_packets += 1

    def _comm_error(self, servo_id: int | None, what: str, result: int) -> ServoCommunicationError:
        who = f"servo {servo_id}" if servo_id is not None else "the servos"
        if self.virtual and result not in (COMM_TX_FAIL, COMM_PORT_BUSY):
            # no servo, cable or supply to check: a program answers, and it did not in time
            floor = (
                self._port.min_packet_timeout_ms
                if self._port is not None
                else VIRTUAL_PACKET_TIMEOUT_MS
            )
            what_went = {
                COMM_RX_CORRUPT: "corrupt replies from",
                COMM_RX_STALE: "only late replies of earlier requests from",
            }.get(result, "no reply in time from")
            vwho = f"virtual servo {servo_id}" if servo_id is not None else "the virtual servos"
            msg = (
                f"{what_went} {vwho} on {self.port_name} (the virtual rig's pseudo-terminal; "
                f"{self.retries + 1} tries of {floor:g} ms at least, {what})"
            )
            hint = (
                "the machine is probably overloaded, or the virtual rig has stopped: retry when it is "
                "less busy, raise servos.retries, or check that 'haptic rig virtual' still runs"
            )
            return ServoCommunicationError(msg, port=self.port_name, servo_id=servo_id, hint=hint)
        if result == COMM_RX_CORRUPT:
            msg = (
                f"corrupt replies from {who} on {self.port_name} ({what}, {self.retries + 1} tries)"
            )
            hint = f"check the wiring and the baud rate ({self.baudrate})"
        elif result == COMM_RX_STALE:
            msg = (
                f"replies out of step from {who} on {self.port_name} ({what}, {self.retries + 1} "
                "tries: each answer was a late reply of an earlier request)"
            )
            hint = "another program may be using the bus, or two servos share an id"
        elif result in (COMM_TX_FAIL, COMM_PORT_BUSY):
            msg = f"cannot send to {who} on {self.port_name} ({what})"
            hint = "the adapter may have been unplugged"
        else:
            msg = f"no reply from {who} on {self.port_name}: check power, baud rate ({self.baudrate}) and id"
            hint = f"{what}, {self.retries + 1} tries"
        return ServoCommunicationError(msg, port=self.port_name, servo_id=servo_id, hint=hint)

    # A status packet says which servo sent it but not which request it answers, and the SDK
    # takes whatever parses next. A reply later than its timeout therefore lands in the next
    # transaction, and the one after, each taking the previous one's answer (a PING's model
    # number read as firmware, a CRC as a voltage). So the driver frames its own unicast
    # transactions on the SDK's txPacket/rxPacket and (1) takes a reply only from the servo
    # asked and with exactly the parameter length asked; (2) after any failure, counts that
    # servo out of step, since the lost reply may still come, and before its next
    # transaction sends a READ whose length nothing else uses and throws away every packet
    # until that READ's own reply: the bus is FIFO, so nothing older can follow it. No quiet
    # gap can tell a late reply from none (behind a pty a reply can come after any gap);
    # the marker can, and costs nothing until a transaction fails. Every wait is bounded by
    # the reply timeout and _MAX_PACKETS_PER_WAIT.

    def _send(self, servo_id: int, instruction: int, params: bytes) -> int:
        """One instruction packet, framed (CRC, stuffing) and sent by the SDK's txPacket."""
        n = len(params) + 3  # instruction + CRC
        pkt = [0] * (n + 7)
        pkt[_PKT_ID] = servo_id
        pkt[_PKT_LENGTH_L], pkt[_PKT_LENGTH_H] = n & 0xFF, n >> 8
        pkt[_PKT_INSTRUCTION] = instruction
        pkt[8 : 8 + len(params)] = params
        return self._ph.txPacket(self._port, pkt)

    def _stale(self, servo_id: int) -> None:
        log.info("%s: a late reply of servo %d thrown away", self.port_name, servo_id)
        self.stats.stale_replies += 1
        if servo_id in self.ids:
            self._unsynced.add(servo_id)

    def _receive(
        self, servo_id: int, n_params: int, later: tuple[int, ...] = ()
    ) -> tuple[int, int, list]:
        """The status packet of ``servo_id`` with ``n_params`` parameters: (result, error,
        parameters). Another servo's packet is skipped, and counted stale unless that servo
        is in ``later`` (it answers after this one in the same sync read: this one's reply
        was lost, and the wait times out, as the SDK's does); this servo's packet of another
        length is a late reply, :data:`COMM_RX_STALE`."""
        ph, port = self._ph, self._port
        want = n_params + _STATUS_OVERHEAD
        for _ in range(_MAX_PACKETS_PER_WAIT):
            rx, result = ph.rxPacket(port, False)
            if result != COMM_SUCCESS:
                return result, 0, []
            rid = rx[_PKT_ID]
            if rid == servo_id:
                if rx[_PKT_LENGTH_L] | rx[_PKT_LENGTH_H] << 8 == want:
                    return (
                        COMM_SUCCESS,
                        rx[_PKT_ERROR],
                        rx[_PKT_ERROR + 1 : _PKT_ERROR + 1 + n_params],
                    )
                self._stale(rid)
                return COMM_RX_STALE, 0, []
            if rid not in later:
                self._stale(rid)
        self._unsynced.add(servo_id)
        return COMM_RX_STALE, 0, []

    def _resync(self, servo_id: int) -> int:
        """Bring ``servo_id``'s replies back in step with our requests: a READ of a length no
        other transaction uses, every packet before its reply thrown away (and counted)."""
        self.stats.resyncs += 1
        n = _MARKER_LENGTHS[self._marker_turn % len(_MARKER_LENGTHS)]
        self._marker_turn += 1
        result = self._send(servo_id, _INST_READ, bytes((0, 0, n, 0)))
        if result != COMM_SUCCESS:
            return result
        port = self._port
        port.setPacketTimeout(n + 11)
        want = n + _STATUS_OVERHEAD
        for _ in range(_MAX_PACKETS_PER_WAIT):
            rx, result = self._ph.rxPacket(port, False)
            if result != COMM_SUCCESS:
                return result
            rid = rx[_PKT_ID]
            if (
                rid == servo_id
                and rx[_PKT_LENGTH_L] | rx[_PKT_LENGTH_H] << 8 == want
                and rx[_PKT_ERROR + 1 + reg.ID.address] == servo_id
            ):
                self._unsynced.discard(servo_id)
                return COMM_SUCCESS
            self._stale(rid)
        return COMM_RX_STALE

    def _transact(
        self, servo_id: int, what: str, instruction: int, params: bytes, n_reply: int
    ) -> tuple[list, int]:
        """One unicast transaction with bounded retries: (reply parameters, error byte).

        Each try first resynchronises the servo if it is out of step (:meth:`_resync`); a
        try that fails (no reply, a corrupt or a stale one, a failed resync) counts one
        failure and leaves the servo out of step."""
        try:
            return self._tries(servo_id, what, instruction, params, n_reply)
        except ServoError:
            raise
        except BaseException:
            # interrupted mid-wait (Ctrl-C, a stop signal, an unplugged adapter): the reply
            # may still come, and must not be the answer to the torque-off that follows;
            # and the SDK's busy flag, left set, would refuse that torque-off
            self._unsynced.add(servo_id)
            if self._port is not None:
                self._port.is_using = False
            raise

    def _tries(
        self, servo_id: int, what: str, instruction: int, params: bytes, n_reply: int
    ) -> tuple[list, int]:
        result = COMM_RX_TIMEOUT
        port = self._port
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
                log.info(
                    "%s: %s to servo %d failed (result %d), retry %d of %d",
                    self.port_name,
                    what,
                    servo_id,
                    result,
                    attempt,
                    self.retries,
                )
            if servo_id in self._unsynced:
                result = self._resync(servo_id)
                if result != COMM_SUCCESS:
                    if result == COMM_PORT_BUSY:
                        port.is_using = False
                    self._count_failure(result)
                    continue
            self.stats.transactions += 1
            result = self._send(servo_id, instruction, params)
            if result == COMM_SUCCESS:
                port.setPacketTimeout(n_reply + 11)
                result, error, data = self._receive(servo_id, n_reply)
            if result == COMM_SUCCESS:
                code = error & ~reg.ERR_ALERT
                if code == reg.ERR_CRC:  # the servo saw our packet garbled: send it again
                    self.stats.corrupt_packets += 1
                    result = COMM_RX_CORRUPT
                    continue
                if code:
                    raise ServoError(
                        f"servo {servo_id} on {self.port_name} refused {what}: {reg.status_error_name(error)}",
                        port=self.port_name,
                        servo_id=servo_id,
                    )
                return data, error
            if result == COMM_PORT_BUSY:
                port.is_using = False  # nothing was sent: still in step
            else:
                self._unsynced.add(servo_id)
            self._count_failure(result)
        raise self._comm_error(servo_id, what, result)

    def read_register(self, servo_id: int, r: reg.Register) -> int:
        """One register of one servo, decoded (signed where the register is)."""
        self._require_open()
        a = r.address
        data, _ = self._transact(
            servo_id,
            f"READ {r.name} ({a})",
            _INST_READ,
            bytes((a & 0xFF, a >> 8, r.size, 0)),
            r.size,
        )
        return r.decode(bytes(data))

    def write_register(self, servo_id: int, r: reg.Register, value: int) -> None:
        """One register of one servo, written and acknowledged."""
        self._require_open()
        a = r.address
        raw = (int(value) & ((1 << (8 * r.size)) - 1)).to_bytes(r.size, "little")
        self._transact(
            servo_id,
            f"WRITE {r.name} ({a}) = {value}",
            _INST_WRITE,
            bytes((a & 0xFF, a >> 8)) + raw,
            0,
        )

    # -- the EP --------------------------------------------------------------------------------
    @contextlib.contextmanager
    def ep_session(self) -> Iterator[ServoBus]:
        """PWM mode with torque on for the exploratory procedure; torque off on every exit.

        Set-up: torque off -> Operating Mode 16 (PWM) -> PWM Limit -> Bus Watchdog 0 (clears
        a tripped one) -> Goal PWM 0 -> Bus Watchdog :data:`EP_BUS_WATCHDOG` -> torque on
        (writing the mode resets Goal PWM to the PWM Limit, so Goal PWM goes to 0 before
        torque). On exit, whatever the cause (return, exception, Ctrl-C, a stop signal): the
        SDK port's ``is_using`` flag is reset, Goal PWM 0, torque off, then Bus Watchdog 0
        (disarmed, and a trip cleared) and Goal PWM 0 again (refused while it was tripped).
        In the main thread each of :data:`STOP_SIGNALS` raises :class:`Terminated` (a
        SystemExit of 128 + the signal) inside the block, so it unwinds like Ctrl-C; the
        previous handlers are restored on exit. What no handler sees (SIGKILL, a dead host)
        the armed watchdog covers: the servos stop 100 ms after the last instruction.
        """
        self._require_open()
        in_main = threading.current_thread() is threading.main_thread()
        previous = install_stop_handlers(raise_terminated) if in_main else {}
        try:
            self._set_up_pwm_mode()
            # a latched error (say, an overload left from a crashed run) would refuse torque
            self.check_hardware_errors()
            for i in self.ids:
                self.write_register(i, reg.BUS_WATCHDOG, EP_BUS_WATCHDOG)
            for i in self.ids:
                self.write_register(i, reg.TORQUE_ENABLE, 1)
            self._driving = True
            yield self
        finally:
            self._driving = False
            pending: list[int] = []
            if in_main:
                # a second Ctrl-C / stop signal must not cut the torque-off short: hold them
                old_int = signal.signal(signal.SIGINT, lambda s, f: pending.append(s))
                install_stop_handlers(lambda s, f: pending.append(s))
            try:
                self._safe_stop()
                self._disarm_watchdog()
            finally:
                if in_main:
                    signal.signal(signal.SIGINT, old_int)
                    restore_handlers(previous)
            if pending:
                stop = next((s for s in pending if s != signal.SIGINT), None)
                if stop is not None:
                    raise Terminated(stop)
                raise KeyboardInterrupt

    def _disarm_watchdog(self) -> None:
        """Bus Watchdog 0 (off, and a trip cleared), then Goal PWM 0; best effort, never raises.

        Torque is already off, so clearing a trip cannot let the old Goal PWM drive again."""
        port = self._port
        if port is None:
            return
        for i in self.ids:
            for r, v in ((reg.BUS_WATCHDOG, 0), (reg.GOAL_PWM, 0)):
                try:
                    port.is_using = False
                    self.write_register(i, r, v)
                except Exception:  # noqa: BLE001 - a dead bus must not hide the EP's own error
                    pass

    def watchdog_tripped(self) -> list[int]:
        """Ids of the servos whose Bus Watchdog reads -1 (tripped: they stopped driving)."""
        return [i for i in self.ids if self.read_register(i, reg.BUS_WATCHDOG) == -1]

    def _set_up_pwm_mode(self) -> None:
        """Torque off, then PWM mode, PWM Limit and Goal PWM 0 on both (torque stays off)."""
        self.torque_off()
        for i in self.ids:
            # EEPROM: written only when different, to spare the flash
            if self.read_register(i, reg.RETURN_DELAY_TIME) != 0:
                self.write_register(i, reg.RETURN_DELAY_TIME, 0)
            if self.read_register(i, reg.OPERATING_MODE) != reg.OPERATING_MODE_PWM:
                self.write_register(i, reg.OPERATING_MODE, reg.OPERATING_MODE_PWM)
            if self.read_register(i, reg.PWM_LIMIT) != self.pwm_limit:
                self.write_register(i, reg.PWM_LIMIT, self.pwm_limit)
            self.write_register(i, reg.BUS_WATCHDOG, 0)  # clears a tripped watchdog too
            self.write_register(i, reg.GOAL_PWM, 0)

    def torque_off(self) -> None:
        """Torque Enable 0 on both servos, acknowledged (raises if a servo does not answer)."""
        self._require_open()
        failure: Exception | None = None
        for i in self.ids:
            try:
                self.write_register(i, reg.TORQUE_ENABLE, 0)
            except ServoError as exc:
                failure = failure or exc
        if failure is not None:
            raise failure

    def _safe_stop(self) -> bool:
        """Goal PWM 0 and torque off, best effort, never raises; True when both acknowledged."""
        port = self._port
        if port is None:
            return False
        port.is_using = False  # an interrupted SDK call leaves it set, and every later call busy
        try:
            for i in self.ids:
                self._gsw.changeParam(i, [0, 0])
            self._gsw.txPacket()
            port.is_using = False
            self._ph.syncWriteTxOnly(
                port,
                reg.TORQUE_ENABLE.address,
                1,
                [b for i in self.ids for b in (i, 0)],
                2 * len(self.ids),
            )
        except Exception:
            pass
        ok = True
        for i in self.ids:
            try:
                port.is_using = False
                self.write_register(i, reg.TORQUE_ENABLE, 0)
            except Exception:
                ok = False
        return ok

    def write_pwm(self, pwm_frac: tuple[float, float]) -> None:
        """Goal PWM of both fingers in ONE GroupSyncWrite, clipped to the PWM Limit."""
        gsw = self._gsw
        if gsw is None:
            self._require_open()
        lim = self._pwm_max_frac
        for servo_id, frac in zip(self.ids, pwm_frac, strict=True):
            f = float(frac)
            if not f == f:  # NaN: a broken profile must not drive the finger
                f = 0.0
            v = int(round(min(max(f, -lim), lim) * reg.PWM_FULL_SCALE)) & 0xFFFF
            gsw.changeParam(servo_id, [v & 0xFF, v >> 8])
        result = COMM_TX_FAIL
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
                log.info(
                    "%s: SYNC WRITE Goal PWM failed (result %d), retry %d of %d",
                    self.port_name,
                    result,
                    attempt,
                    self.retries,
                )
            self.stats.transactions += 1
            result = gsw.txPacket()
            if result == COMM_SUCCESS:
                return
            if result == COMM_PORT_BUSY:
                self._port.is_using = False
        raise self._comm_error(None, "SYNC WRITE Goal PWM", result)

    def read_sample(self) -> ServoSample:
        """Present PWM, Load, Velocity and Position of both in ONE GroupSyncRead."""
        gsr, port = self._gsr, self._port
        if gsr is None:
            self._require_open()
        timeout = self.packet_timeout_ms
        result = COMM_RX_TIMEOUT
        left, right = self.ids
        n = reg.SAMPLE_LENGTH
        culprit: int | None = None
        try:
            for attempt in range(self.retries + 1):
                if attempt:
                    self.stats.retries += 1
                    log.info(
                        "%s: SYNC READ failed (result %d), retry %d of %d",
                        self.port_name,
                        result,
                        attempt,
                        self.retries,
                    )
                if self._unsynced:
                    # after a failed read either reply may still come: both are brought
                    # back in step (each waits for its own marker) before the next one
                    result = COMM_SUCCESS
                    for i in self.ids:
                        if i in self._unsynced:
                            result = self._resync(i)
                            if result != COMM_SUCCESS:
                                culprit = i
                                break
                    if result != COMM_SUCCESS:
                        if result == COMM_PORT_BUSY:
                            port.is_using = False
                        self._count_failure(result)
                        continue
                self.stats.transactions += 1
                t0 = time.monotonic()
                result = gsr.txPacket()
                if result == COMM_SUCCESS:
                    if timeout is not None:
                        port.setPacketTimeoutMillis(timeout)
                    # the replies come in the order of the request; the SDK's
                    # GroupSyncRead would take any packet of the right id, whatever its
                    # length: ours checks both
                    culprit = left
                    result, _, d0 = self._receive(left, n, (right,))
                    if result == COMM_SUCCESS:
                        culprit = right
                        result, _, d1 = self._receive(right, n)
                    if result == COMM_SUCCESS:
                        culprit = self._implausible(d0, d1)
                        if culprit is not None:
                            result = COMM_RX_CORRUPT
                if result == COMM_SUCCESS:
                    t1 = time.monotonic()
                    break
                if result == COMM_PORT_BUSY:
                    port.is_using = False
                else:
                    self._unsynced.update(self.ids)
                self._count_failure(result)
            else:
                raise self._comm_error(culprit, "SYNC READ Present PWM..Position", result)
        except BaseException:
            # failed, or interrupted mid-wait (Ctrl-C, a stop signal): both replies may
            # still come, and must not be the answer to the torque-off that follows
            self._unsynced.update(self.ids)
            port.is_using = False
            raise
        # one unpack per servo of the 12 bytes Present PWM, Load, Velocity, Position (signed);
        # plain floats then four small arrays: a third of the time of one (2, 4) array's maths
        p0, l0, v0, x0 = _SAMPLE.unpack(bytes(d0))
        p1, l1, v1, x1 = _SAMPLE.unpack(bytes(d1))
        z0, z1 = self._zero
        return ServoSample(
            t_s=(t0 + t1) / 2,
            position_deg=np.array((x0 * _DEG - z0, x1 * _DEG - z1)),
            pwm_frac=np.array((p0 * _PWM, p1 * _PWM)),
            load_frac=np.array((l0 * _LOAD, l1 * _LOAD)),
            velocity_dps=np.array((v0 * _DPS, v1 * _DPS)),
        )

    def _implausible(self, d0, d1) -> int | None:
        """The servo whose sample no XL430 reports (Present PWM beyond +-885, Load beyond
        +-1000), or None: a packet whose CRC-16 holds by chance is noise all the same."""
        for servo_id, d in zip(self.ids, (d0, d1), strict=True):
            pwm, load = _PWM_LOAD.unpack_from(bytes(d))
            if abs(pwm) > reg.PWM_FULL_SCALE or abs(load) > reg.LOAD_FULL_SCALE:
                log.info("%s: servo %d sent an impossible sample", self.port_name, servo_id)
                return servo_id
        return None

    def read_state(self, servo_id: int) -> ServoState:
        """Torque Enable, Hardware Error Status and Bus Watchdog of one servo, in ONE READ."""
        self._require_open()
        a, n = reg.STATE_START, reg.STATE_LENGTH
        data, _ = self._transact(
            servo_id,
            f"READ Torque Enable..Bus Watchdog ({a}..{a + n - 1})",
            _INST_READ,
            bytes((a & 0xFF, a >> 8, n, 0)),
            n,
        )
        return ServoState.decode(data)

    def check_hardware_errors(self) -> None:
        """Poll each servo's own state (one READ each, :meth:`read_state`); raise on a fault.

        On a Hardware Error Status bit: torque off, REBOOT, restore,
        :class:`ServoHardwareError`. Both servos' torque goes off (one finger alone would
        twist the object); the faulty one is rebooted (the only way to clear the error), PWM
        mode and limit are restored with Goal PWM 0 and torque left off, and the error names
        the servo and the bits.

        A tripped Bus Watchdog (-1) means the servo stopped itself mid-EP; torque goes off,
        the watchdog is cleared, :class:`ServoWatchdogError`.

        Inside an EP (torque on, watchdog armed by :meth:`ep_session`) a servo must also be
        driving: Torque Enable 0 (switched off from outside) or a Bus Watchdog back at 0
        (the servo restarted: a power cycle, a REBOOT from another program, a brown-out)
        turn both torques off and raise :class:`ServoTorqueLostError`.
        """
        self._require_open()
        states = {i: self.read_state(i) for i in self.ids}
        bad = [
            (i, st.hardware_error_status) for i, st in states.items() if st.hardware_error_status
        ]
        if not bad:
            tripped = [i for i, st in states.items() if st.bus_watchdog == -1]
            if tripped:
                # the servo stopped on its own and refuses goals: the squeeze is no longer
                # the profile, so the grasp in flight is worth nothing
                self._safe_stop()
                self._disarm_watchdog()
                ms = EP_BUS_WATCHDOG * reg.BUS_WATCHDOG_S_PER_UNIT * 1e3
                raise ServoWatchdogError(
                    f"servo {tripped[0]} on {self.port_name} stopped itself: its Bus Watchdog saw no "
                    f"instruction for more than {ms:.0f} ms; torque is off",
                    port=self.port_name,
                    servo_id=tripped[0],
                    hint="the computer stalled or the bus dropped out; close other heavy programs and record again",
                )
            if self._driving:
                self._check_driving(states)
            return
        self.stats.hardware_errors += len(bad)
        self._safe_stop()
        for i, _ in bad:
            self._reboot(i)
        self._set_up_pwm_mode()
        servo_id, bits = bad[0]
        names = ", ".join(reg.hardware_error_names(bits))
        hint = {
            reg.HW_OVERLOAD: "the finger was blocked or squeezed too hard: lower ep.pwm_max or check the mechanism",
            reg.HW_OVERHEATING: "let the servo cool down",
            reg.HW_INPUT_VOLTAGE: "check the supply voltage (XL430-W250: 6.5 to 12 V)",
        }.get(bits & -bits, "check the servo, its wiring and its supply")
        others = "".join(
            f"; servo {i}: {', '.join(reg.hardware_error_names(b))}" for i, b in bad[1:]
        )
        raise ServoHardwareError(
            f"servo {servo_id} on {self.port_name} reported a hardware error: {names} (0x{bits:02x}){others}; "
            "torque is off and the servo was rebooted",
            status=bits,
            port=self.port_name,
            servo_id=servo_id,
            hint=hint,
        )

    def _check_driving(self, states: dict[int, ServoState]) -> None:
        error = torque_lost(states, self.port_name, EP_BUS_WATCHDOG)
        if error is not None:
            # the squeeze is no longer the profile: both fingers stop, the grasp is worth nothing
            self._safe_stop()
            self._disarm_watchdog()
            raise error

    def _reboot(self, servo_id: int) -> None:
        port = self._port
        self._transact(servo_id, "REBOOT", _INST_REBOOT, b"", 0)
        self.stats.reboots += 1
        deadline = time.monotonic() + REBOOT_WAIT_S
        while True:
            time.sleep(0.02)
            port.is_using = False
            # a PING unanswered while the servo boots may still be answered later: any
            # failure leaves it out of step, resynchronised before its next transaction
            result = self._send(servo_id, _INST_PING, b"")
            if result == COMM_SUCCESS:
                port.setPacketTimeout(3 + 11)
                result, _, _ = self._receive(servo_id, 3)
            if result == COMM_SUCCESS:
                return
            self._unsynced.add(servo_id)
            if time.monotonic() > deadline:
                raise ServoCommunicationError(
                    f"servo {servo_id} on {self.port_name} did not come back after REBOOT",
                    port=self.port_name,
                    servo_id=servo_id,
                    hint="power-cycle the servos",
                )
