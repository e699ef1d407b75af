"""What the EP's poll reads of each servo's own state, and what it means for the EP.

One READ per servo of the control table's registers 64..98 (``dxl_registers.STATE_START`` /
``STATE_LENGTH``) gives Torque Enable, Hardware Error Status and the Bus Watchdog. Inside an
EP a servo must be driving: torque on, and the Bus Watchdog still at the value the EP armed
(a restart, whether a power cycle, a brown-out or a REBOOT from another program, puts the
RAM back to its power-on values: Torque Enable 0, Bus Watchdog 0). The driver
(``dynamixel.ServoBus.check_hardware_errors``) turns the torque off and raises what
:func:`torque_lost` builds.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ServoTorqueLostError
from . import dxl_registers as reg

_TORQUE = reg.TORQUE_ENABLE.address - reg.STATE_START
_HW = reg.HARDWARE_ERROR_STATUS.address - reg.STATE_START
_WATCHDOG = reg.BUS_WATCHDOG.address - reg.STATE_START


@dataclass(frozen=True)
class ServoState:
    """One servo's own state, from one READ (``ServoBus.read_state``)."""

    torque_enable: int
    hardware_error_status: int
    bus_watchdog: int  #: 20 ms units; -1 tripped, 0 off (also after a restart)

    @classmethod
    def decode(cls, block) -> ServoState:
        """From the ``STATE_LENGTH`` bytes read at ``STATE_START``."""
        data = bytes(block)
        return cls(
            torque_enable=data[_TORQUE],
            hardware_error_status=data[_HW],
            bus_watchdog=reg.BUS_WATCHDOG.decode(data[_WATCHDOG : _WATCHDOG + 1]),
        )

    def driving(self, armed_watchdog: int) -> bool:
        return self.torque_enable == 1 and self.bus_watchdog == armed_watchdog


def torque_lost(
    states: dict[int, ServoState], port: str, armed_watchdog: int
) -> ServoTorqueLostError | None:
    """The error for the servos that are not driving inside an EP, or None when all are."""
    lost = [(i, st) for i, st in states.items() if not st.driving(armed_watchdog)]
    if not lost:
        return None
    servo_id, st = lost[0]
    if st.bus_watchdog != armed_watchdog:
        what = (
            f"restarted mid-EP (its Bus Watchdog reads {st.bus_watchdog}, armed at "
            f"{armed_watchdog} for the EP; Torque Enable {st.torque_enable}): a power cycle, "
            "a brown-out or a REBOOT from another program"
        )
        hint = (
            "check the servo supply and cable, and close any other program on the bus "
            "(Dynamixel Wizard); record again"
        )
    else:
        what = (
            "stopped driving mid-EP: its Torque Enable reads 0, switched off from outside "
            "(another program on the bus)"
        )
        hint = (
            "close any other program using the servo bus (Dynamixel Wizard, a script), "
            "then record again"
        )
    others = "".join(f"; servo {i} too" for i, _ in lost[1:])
    return ServoTorqueLostError(
        f"servo {servo_id} on {port} {what}{others}; torque is off",
        port=port,
        servo_id=servo_id,
        hint=hint,
    )
