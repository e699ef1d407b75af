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

The transactions (framing, resync after a failure, bounded retries) are
:mod:`.dxl_transport`'s: a reply later than its timeout is a retry, never a reading of
another register (see "Late replies" in firmware_notes/servo_setup.md). The XL430's values
and faults are :mod:`.xl430`'s, the register table :mod:`.dxl_registers`.

Set-up writes two EEPROM registers when (and only when) they differ: Operating Mode 16
(PWM) and PWM Limit; it also sets Return Delay Time to 0, which every loop-rate-minded
Dynamixel set-up does (factory default 250 = 0.5 ms per reply).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ConfigError, DeviceInUseError, ServoCommunicationError, ServoError
from ..stop_signals import (  # noqa: F401 (their old home's names, for importers)
    STOP_SIGNALS,
    Terminated,
    install_stop_handlers,
    raise_terminated,
    restore_handlers,
    signals_held,
)
from . import dxl_registers as reg
from .dxl_errors import comm_error, open_error
from .dxl_port import (
    VIRTUAL_PACKET_TIMEOUT_MS,
    is_pseudo_terminal,
    latency_timer_advice,
    port_handler_class,
)
from .dxl_state import ServoState, torque_lost
from .dxl_transport import (  # noqa: F401 (the bus's result codes, importable from here)
    COMM_RX_CORRUPT,
    COMM_SUCCESS,
    COMM_TX_FAIL,
    INST_PING,
    INST_READ,
    INST_WRITE,
    BusStats,
    Transport,
)
from .xl430 import (  # noqa: F401 (the model's names, importable from here)
    EP_BUS_WATCHDOG,
    REBOOT_WAIT_S,
    ServoInfo,
    ServoSample,
    decode_sample,
    hardware_error,
    implausible,
    watchdog_error,
    wrong_model_error,
)

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from ..config import ServoConfig

#: where Linux shows each USB-serial adapter's FTDI latency timer
SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")


class LatencyTimerWarning(UserWarning):
    """The USB-serial adapter buffers replies for more than 1 ms."""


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
        #: framing, resync and retries of the open bus (:class:`~.dxl_transport.Transport`)
        self._link: Transport | None = None
        self._pwm_max_frac = self.pwm_limit / reg.PWM_FULL_SCALE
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
        self._link = Transport(
            port,
            self._ph,
            ids=self.ids,
            retries=self.retries,
            stats=self.stats,
            log=log,
            error=self._comm_error,
        )
        for i in self.ids:
            self._gsw.addParam(i, [0, 0])
            self._gsr.addParam(i)
        # whatever used the bus before us (a crashed run, Dynamixel Wizard) may have left a
        # reply in flight: every servo is resynchronised once before its first transaction
        self._link.unsynced = set(self.ids)
        try:
            self._check_latency_timer()
            self.infos = [self._identify(i) for i in self.ids]
        except BaseException:
            self._close_port()
            raise
        return self.infos

    def _open_error(self, exc: Exception) -> ServoError | DeviceInUseError:
        return open_error(exc, self.port_name)

    def _check_latency_timer(self) -> None:
        ms = self.latency_timer_ms()
        if ms is not None and ms > 1:
            msg = latency_timer_advice(self.port_name, self._tty_name(), ms)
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
            raise wrong_model_error(servo_id, model, self.port_name)
        volts = self.read_register(servo_id, reg.PRESENT_INPUT_VOLTAGE) * reg.VOLT_PER_UNIT
        temp = float(self.read_register(servo_id, reg.PRESENT_TEMPERATURE))
        hw = self.read_register(servo_id, reg.HARDWARE_ERROR_STATUS)
        return ServoInfo(servo_id, model, fw, round(volts, 1), temp, hw)

    def _ping(self, servo_id: int) -> tuple[int, int]:
        data, _ = self._transact(servo_id, "PING", INST_PING, b"", 3)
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
    def _comm_error(self, servo_id: int | None, what: str, result: int) -> ServoCommunicationError:
        floor = self._port.min_packet_timeout_ms if self._port is not None else None
        return comm_error(
            servo_id,
            what,
            result,
            where=self.port_name,
            virtual=self.virtual,
            tries=self.retries + 1,
            baudrate=self.baudrate,
            floor_ms=floor,
        )

    @property
    def _unsynced(self) -> set[int]:
        """The servos out of step (:attr:`.Transport.unsynced`); none while closed."""
        return self._link.unsynced if self._link is not None else set()

    def _transact(
        self, servo_id: int, what: str, instruction: int, params: bytes, n_reply: int
    ) -> tuple[list, int]:
        """One unicast transaction with bounded retries (:meth:`.Transport.transact`)."""
        return self._link.transact(servo_id, what, instruction, params, n_reply)

    def read_register(self, servo_id: int, r: reg.Register) -> int:
        """One register of one servo, decoded (signed where the register is)."""
        self._require_open()
        a = r.address
        data, _ = self._transact(
            servo_id,
            f"READ {r.name} ({a})",
            INST_READ,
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
            INST_WRITE,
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
            # a second Ctrl-C / stop signal must not cut the torque-off short: held
            with signals_held(in_main, previous):
                self._safe_stop()
                self._disarm_watchdog()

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
        self._link.with_retries(
            lambda: (gsw.txPacket(), None, None),
            what="SYNC WRITE Goal PWM",
            log_what="SYNC WRITE Goal PWM",
            servos=(),
            result=COMM_TX_FAIL,
        )

    def read_sample(self) -> ServoSample:
        """Present PWM, Load, Velocity and Position of both in ONE GroupSyncRead."""
        gsr, port = self._gsr, self._port
        if gsr is None:
            self._require_open()
        link, timeout = self._link, self.packet_timeout_ms
        left, right = self.ids
        n = reg.SAMPLE_LENGTH
        t0 = t1 = 0.0

        def attempt() -> tuple[int, int | None, tuple | None]:
            nonlocal t0, t1
            t0 = time.monotonic()
            result = gsr.txPacket()
            if result != COMM_SUCCESS:
                return result, None, None
            if timeout is not None:
                port.setPacketTimeoutMillis(timeout)
            # the replies come in the order of the request; the SDK's GroupSyncRead would
            # take any packet of the right id, whatever its length: ours checks both
            result, _, d0 = link.receive(left, n, (right,))
            if result != COMM_SUCCESS:
                return result, left, None
            result, _, d1 = link.receive(right, n)
            if result != COMM_SUCCESS:
                return result, right, None
            culprit = implausible(self.ids, (d0, d1), log, self.port_name)
            if culprit is not None:
                return COMM_RX_CORRUPT, culprit, None
            t1 = time.monotonic()
            return COMM_SUCCESS, right, (d0, d1)

        try:
            # after a failed read either reply may still come: both are brought back in
            # step (each waits for its own marker) before the next one
            d0, d1 = link.with_retries(
                attempt,
                what="SYNC READ Present PWM..Position",
                log_what="SYNC READ",
                servos=self.ids,
            )
        except BaseException:
            # failed, or interrupted mid-wait (Ctrl-C, a stop signal): both replies may
            # still come, and must not be the answer to the torque-off that follows
            link.unsynced.update(self.ids)
            port.is_using = False
            raise
        return decode_sample(d0, d1, self._zero, (t0 + t1) / 2)

    def read_state(self, servo_id: int) -> ServoState:
        """Torque Enable, Hardware Error Status and Bus Watchdog of one servo, in ONE READ."""
        self._require_open()
        a, n = reg.STATE_START, reg.STATE_LENGTH
        data, _ = self._transact(
            servo_id,
            f"READ Torque Enable..Bus Watchdog ({a}..{a + n - 1})",
            INST_READ,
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
                raise watchdog_error(tripped[0], self.port_name)
            if self._driving:
                self._check_driving(states)
            return
        self.stats.hardware_errors += len(bad)
        self._safe_stop()
        for i, _ in bad:
            self._reboot(i)
        self._set_up_pwm_mode()
        raise hardware_error(bad, self.port_name)

    def _check_driving(self, states: dict[int, ServoState]) -> None:
        error = torque_lost(states, self.port_name, EP_BUS_WATCHDOG)
        if error is not None:
            # the squeeze is no longer the profile: both fingers stop, the grasp is worth nothing
            self._safe_stop()
            self._disarm_watchdog()
            raise error

    def _reboot(self, servo_id: int) -> None:
        self._link.reboot(servo_id, REBOOT_WAIT_S)
