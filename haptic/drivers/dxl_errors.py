"""What the servo bus says when its port cannot be opened or a transaction fails every try.

The words depend on what is behind the port: a servo, cable and supply to check, or the
virtual rig (a program on the same machine) that did not answer in time.
"""

from __future__ import annotations

import errno

from ..errors import DeviceInUseError, ServoCommunicationError, ServoError
from .dxl_port import VIRTUAL_PACKET_TIMEOUT_MS
from .dxl_transport import COMM_PORT_BUSY, COMM_RX_CORRUPT, COMM_RX_STALE, COMM_TX_FAIL


def open_error(exc: Exception, port_name: str) -> ServoError | DeviceInUseError:
    """The error of a port that would not open (pyserial's or the OS's ``exc``)."""
    from . import exclusive

    code = getattr(exc, "errno", None)
    text = str(exc)
    if exclusive.is_lock_refusal(exc):
        return DeviceInUseError(
            "the servo bus on " + exclusive.in_use_message(port_name),
            port=port_name,
            hint="one session per rig: wait for it to end, or stop it",
        )
    if code == errno.ENOTTY or "Inappropriate ioctl" in text:
        return ServoCommunicationError(
            f"{port_name} is not a serial port (no tty settings)",
            port=port_name,
            hint="set servos.port to the U2D2's port: ls /dev/ttyUSB* /dev/serial/by-id/",
        )
    if code == errno.EACCES or "Permission denied" in text:
        return ServoCommunicationError(
            f"permission denied opening {port_name}",
            port=port_name,
            hint="add yourself to the dialout group: sudo usermod -aG dialout $USER, then log out and in",
        )
    if code == errno.ENOENT or "No such file" in text:
        return ServoCommunicationError(
            f"no serial port {port_name}",
            port=port_name,
            hint="is the U2D2 plugged in? ls /dev/ttyUSB* /dev/serial/by-id/, then set servos.port",
        )
    if code == errno.EBUSY or "busy" in text.lower():
        return ServoCommunicationError(
            f"{port_name} is in use by another program",
            port=port_name,
            hint="close Dynamixel Wizard or any other program using it",
        )
    return ServoCommunicationError(f"cannot open {port_name}: {text}", port=port_name)


def comm_error(
    servo_id: int | None,
    what: str,
    result: int,
    *,
    where: str,
    virtual: bool,
    tries: int,
    baudrate: int,
    floor_ms: float | None = None,
) -> ServoCommunicationError:
    """``what`` to ``servo_id`` (None: the sync transactions) failed ``tries`` times, the
    last with ``result``; ``floor_ms`` the port's least reply timeout."""
    who = f"servo {servo_id}" if servo_id is not None else "the servos"
    if virtual and result not in (COMM_TX_FAIL, COMM_PORT_BUSY):
        # no servo, cable or supply to check: a program answers, and it did not in time
        floor = floor_ms if floor_ms is not None else VIRTUAL_PACKET_TIMEOUT_MS
        what_went = {
            COMM_RX_CORRUPT: "corrupt replies from",
            COMM_RX_STALE: "only late replies of earlier requests from",
        }.get(result, "no reply in time from")
        vwho = f"virtual servo {servo_id}" if servo_id is not None else "the virtual servos"
        msg = (
            f"{what_went} {vwho} on {where} (the virtual rig's pseudo-terminal; "
            f"{tries} tries of {floor:g} ms at least, {what})"
        )
        hint = (
            "the machine is probably overloaded, or the virtual rig has stopped: retry when it is "
            "less busy, raise servos.retries, or check that 'haptic rig virtual' still runs"
        )
        return ServoCommunicationError(msg, port=where, servo_id=servo_id, hint=hint)
    if result == COMM_RX_CORRUPT:
        msg = f"corrupt replies from {who} on {where} ({what}, {tries} tries)"
        hint = f"check the wiring and the baud rate ({baudrate})"
    elif result == COMM_RX_STALE:
        msg = (
            f"replies out of step from {who} on {where} ({what}, {tries} "
            "tries: each answer was a late reply of an earlier request)"
        )
        hint = "another program may be using the bus, or two servos share an id"
    elif result in (COMM_TX_FAIL, COMM_PORT_BUSY):
        msg = f"cannot send to {who} on {where} ({what})"
        hint = "the adapter may have been unplugged"
    else:
        msg = f"no reply from {who} on {where}: check power, baud rate ({baudrate}) and id"
        hint = f"{what}, {tries} tries"
    return ServoCommunicationError(msg, port=where, servo_id=servo_id, hint=hint)
