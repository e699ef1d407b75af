"""Set up new XL430-W250 servos for the rig: find them, then give them the rig's settings.

New servos leave the factory at ID 1 and 57600 bit/s; the rig wants the config's IDs
(left 1, right 2), its baud rate (1 Mbps), and a few EEPROM values the toolkit relies on.
:func:`scan` pings the bus at every XL430 baud rate; :func:`plan` pairs each servo found with
a finger and lists the changes; :func:`apply` writes them, one servo at a time (torque off,
EEPROM values, then the ID, then the baud rate, then a check at the new ID and speed).

Two servos that share an ID and a speed cannot be told apart on the bus (both answer every
packet, and their answers collide): a scan that meets one says so, and the way out is the
hardware's, connect them one at a time and run the set-up after each.

The bus is driven with dynamixel-sdk's PortHandler/PacketHandler directly, and only the
register table (:mod:`haptic.drivers.dxl_registers`) is shared with the driver.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from ..config import RigConfig
from ..drivers import dxl_registers as reg
from ..errors import ServoCommunicationError, ServoError

#: the Bus Watchdog needs firmware v38 or later (e-manual); older servos need an update
MIN_FIRMWARE = 38
#: Shutdown bits the driver relies on: overheating, electrical shock, overload (the factory's)
RIG_SHUTDOWN = reg.HW_OVERHEATING | reg.HW_ELECTRICAL_SHOCK | reg.HW_OVERLOAD
#: scan order: the factory's speed and the rig's first, then the rest
SCAN_ORDER = (57600, 1_000_000, 115200, 9600, 2_000_000, 3_000_000, 4_000_000, 4_500_000)


@dataclass(frozen=True)
class Found:
    """One servo that answered the scan."""

    baudrate: int
    servo_id: int
    model: int
    firmware: int


@dataclass(frozen=True)
class Change:
    register: str
    address: int
    old: int
    new: int


@dataclass(frozen=True)
class ServoPlan:
    found: Found
    finger: str  #: "left" or "right"
    target_id: int
    target_baudrate: int
    changes: tuple[Change, ...]


@dataclass
class SetupReport:
    port: str
    found: list[Found] = field(default_factory=list)
    plans: list[ServoPlan] = field(default_factory=list)
    applied: bool = False
    skipped_baudrates: list[int] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "port": self.port,
            "skipped_baudrates": list(self.skipped_baudrates),
            "found": [asdict(f) for f in self.found],
            "plans": [{**asdict(p), "changes": [asdict(c) for c in p.changes]} for p in self.plans],
            "applied": self.applied,
        }


class SetupBus:
    """The bus at one speed at a time, through dynamixel-sdk."""

    def __init__(self, port: str) -> None:
        from dynamixel_sdk import PacketHandler, PortHandler

        self.port_name = port
        self.port = PortHandler(port)
        self.ph = PacketHandler(2.0)
        self.baudrate = 0
        self.skipped: list[int] = []  #: speeds the port could not be set to
        try:
            ok = self.port.openPort()
        except Exception as exc:  # pyserial's SerialException and OSError, by library
            raise ServoCommunicationError(
                f"cannot open the servo port {port}: {exc}",
                port=port,
                hint="check the U2D2 is plugged in and servos.port (or --port)",
            ) from None
        if not ok:
            raise ServoCommunicationError(f"cannot open the servo port {port}", port=port)

    def close(self) -> None:
        self.port.closePort()

    def at(self, baudrate: int) -> None:
        if baudrate != self.baudrate:
            if not self.port.setBaudRate(baudrate):
                raise ServoCommunicationError(
                    f"the servo port {self.port_name} does not take {baudrate} bit/s",
                    port=self.port_name,
                )
            self.baudrate = baudrate

    def ping_all(self) -> dict[int, tuple[int, int]]:
        """id -> (model, firmware) of every servo that answers a broadcast PING here."""
        from dynamixel_sdk import COMM_RX_CORRUPT, COMM_SUCCESS

        data, result = self.ph.broadcastPing(self.port)
        if result == COMM_RX_CORRUPT:
            raise ServoCommunicationError(
                f"corrupt answers to a broadcast PING at {self.baudrate} bit/s: two servos "
                "share an ID and this speed",
                port=self.port_name,
                hint="connect the servos one at a time and run 'haptic rig setup' after each",
            )
        if result != COMM_SUCCESS:
            return {}
        return {sid: (v[0], v[1]) for sid, v in data.items()}

    def read(self, servo_id: int, r: reg.Register) -> int:
        from dynamixel_sdk import COMM_SUCCESS

        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}
        value, comm, err = fn[r.size](self.port, servo_id, r.address)
        if comm != COMM_SUCCESS:
            raise self._comm_error(servo_id, f"reading {r.name} ({r.address})", comm)
        if err & ~reg.ERR_ALERT:
            raise ServoError(
                f"servo {servo_id} refused reading {r.name} ({r.address}): "
                f"{reg.status_error_name(err)}",
                port=self.port_name,
                servo_id=servo_id,
            )
        return r.decode(value)

    def write(self, servo_id: int, r: reg.Register, value: int) -> None:
        from dynamixel_sdk import COMM_SUCCESS

        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}
        raw = int.from_bytes(r.encode(value), "little")
        comm, err = fn[r.size](self.port, servo_id, r.address, raw)
        if comm != COMM_SUCCESS:
            raise self._comm_error(servo_id, f"writing {r.name} ({r.address}) = {value}", comm)
        if err & ~reg.ERR_ALERT:
            raise ServoError(
                f"servo {servo_id} refused {r.name} ({r.address}) = {value}: "
                f"{reg.status_error_name(err)}",
                port=self.port_name,
                servo_id=servo_id,
                hint="turn its torque off and run the set-up again",
            )

    def _comm_error(self, servo_id: int, what: str, comm: int) -> ServoCommunicationError:
        from dynamixel_sdk import COMM_RX_CORRUPT

        if comm == COMM_RX_CORRUPT:
            return ServoCommunicationError(
                f"corrupt answers from id {servo_id} at {self.baudrate} bit/s while {what}: "
                "two servos share this id and speed",
                port=self.port_name,
                servo_id=servo_id,
                hint="connect the servos one at a time and run 'haptic rig setup' after each",
            )
        return ServoCommunicationError(
            f"no answer from servo {servo_id} at {self.baudrate} bit/s while {what}",
            port=self.port_name,
            servo_id=servo_id,
            hint="check the servo power and cable, then run the set-up again",
        )


def scan(bus: SetupBus, bauds=SCAN_ORDER, progress=None) -> list[Found]:
    """Every servo on the bus at every speed; a servo found by PING is confirmed with a READ
    of its model and firmware, which is where two servos sharing an ID show up."""
    found: list[Found] = []
    for baud in bauds:
        if progress is not None:
            progress(baud)
        try:
            bus.at(baud)
        except ServoCommunicationError:
            bus.skipped.append(baud)  # this adapter cannot speak it: nothing there to find
            continue
        for sid in sorted(bus.ping_all()):
            model = bus.read(sid, reg.MODEL_NUMBER)
            firmware = bus.read(sid, reg.FIRMWARE_VERSION)
            found.append(Found(baud, sid, model, firmware))
    return found


def survey(bus: SetupBus, cfg: RigConfig, bauds=SCAN_ORDER, progress=None) -> SetupReport:
    """Scan, check and plan: what :func:`apply` would do, nothing written yet."""
    report = SetupReport(bus.port_name)
    report.found = scan(bus, bauds, progress)
    report.skipped_baudrates = list(bus.skipped)
    if not report.found:
        raise ServoError(
            f"no servo answers on {bus.port_name} at "
            + (
                "any XL430 baud rate"
                if bauds == SCAN_ORDER
                else ", ".join(map(str, bauds)) + " bit/s"
            ),
            port=bus.port_name,
            hint="check the servo power (11.1 V) and the cable to the U2D2",
        )
    report.plans = plan(bus, report.found, cfg)
    return report


def _check_found(found: list[Found], port: str) -> None:
    for f in found:
        if f.model != reg.MODEL_NUMBER_XL430_W250:
            raise ServoError(
                f"servo {f.servo_id} at {f.baudrate} bit/s is model {f.model}, not an "
                f"XL430-W250 ({reg.MODEL_NUMBER_XL430_W250})",
                port=port,
                servo_id=f.servo_id,
                hint="the rig's fingers need XL430-W250 servos; disconnect the other one",
            )
        if f.firmware < MIN_FIRMWARE:
            raise ServoError(
                f"servo {f.servo_id} at {f.baudrate} bit/s has firmware v{f.firmware}, older "
                f"than v{MIN_FIRMWARE} (no Bus Watchdog)",
                port=port,
                servo_id=f.servo_id,
                hint="update its firmware with Dynamixel Wizard 2.0 ('Firmware Update')",
            )


def targets(cfg: RigConfig) -> dict[reg.Register, int]:
    """The EEPROM values every rig servo gets (ID and baud rate apart)."""
    s = cfg.servos
    return {
        reg.RETURN_DELAY_TIME: 0,
        reg.PWM_LIMIT: s.pwm_limit,
        reg.SHUTDOWN: RIG_SHUTDOWN,
        reg.OPERATING_MODE: reg.OPERATING_MODE_PWM,
    }


def plan(bus: SetupBus, found: list[Found], cfg: RigConfig) -> list[ServoPlan]:
    """Pair each servo with a finger: one already at a finger's ID and the rig's speed keeps
    it; the others take the fingers left, in order (left first)."""
    _check_found(found, bus.port_name)
    s = cfg.servos
    fingers = {"left": s.left_id, "right": s.right_id}
    placed = {
        name: f
        for name, sid in fingers.items()
        for f in found
        if f.servo_id == sid and f.baudrate == s.baudrate
    }
    others = [f for f in found if f not in placed.values()]
    free = [name for name in fingers if name not in placed]
    if len(others) > len(free):
        listed = ", ".join(f"id {f.servo_id} at {f.baudrate} bit/s" for f in found)
        raise ServoError(
            f"{len(found)} servos answer ({listed}); the rig has two fingers",
            port=bus.port_name,
            hint="connect only the two finger servos",
        )
    pairs = list(placed.items()) + list(zip(free, others, strict=False))
    out = []
    for name, f in sorted(pairs, key=lambda p: p[0] != "left"):
        bus.at(f.baudrate)
        changes = []
        for r, new in targets(cfg).items():
            old = bus.read(f.servo_id, r)
            if old != new:
                changes.append(Change(r.name, r.address, old, new))
        if f.servo_id != fingers[name]:
            changes.append(Change(reg.ID.name, reg.ID.address, f.servo_id, fingers[name]))
        if f.baudrate != s.baudrate:
            code = next(k for k, v in reg.BAUD_RATES.items() if v == s.baudrate)
            old = next(k for k, v in reg.BAUD_RATES.items() if v == f.baudrate)
            changes.append(Change(reg.BAUD_RATE.name, reg.BAUD_RATE.address, old, code))
        out.append(ServoPlan(f, name, fingers[name], s.baudrate, tuple(changes)))
    return out


def apply(bus: SetupBus, plans: list[ServoPlan]) -> None:
    """Write each plan's changes, one servo at a time, and check it at its new ID and speed."""
    for p in plans:
        sid = p.found.servo_id
        bus.at(p.found.baudrate)
        bus.write(sid, reg.TORQUE_ENABLE, 0)  # EEPROM is writable only with torque off
        by_name = {r.name: r for r in (reg.ID, reg.BAUD_RATE, *targets_registers())}
        for c in p.changes:
            if c.register in (reg.ID.name, reg.BAUD_RATE.name):
                continue
            bus.write(sid, by_name[c.register], c.new)
        if sid != p.target_id:
            bus.write(sid, reg.ID, p.target_id)  # answered from the old ID
            sid = p.target_id
        baud_change = next((c for c in p.changes if c.register == reg.BAUD_RATE.name), None)
        if baud_change is not None:
            bus.write(sid, reg.BAUD_RATE, baud_change.new)  # answered at the old speed
        bus.at(p.target_baudrate)
        bus.write(sid, reg.BUS_WATCHDOG, 0)  # off at rest (RAM): the EP arms its own
        if bus.read(sid, reg.MODEL_NUMBER) != reg.MODEL_NUMBER_XL430_W250:
            raise ServoError(
                f"servo {sid} does not read back as an XL430-W250 after the set-up",
                port=bus.port_name,
                servo_id=sid,
            )


def targets_registers() -> tuple[reg.Register, ...]:
    return (reg.RETURN_DELAY_TIME, reg.PWM_LIMIT, reg.SHUTDOWN, reg.OPERATING_MODE)
