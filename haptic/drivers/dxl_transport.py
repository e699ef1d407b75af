"""The servo bus's transactions: Protocol 2.0 framing on dynamixel-sdk, resync and retries.

A status packet says which servo sent it but not which request it answers, and the SDK
takes whatever parses next. A reply later than its timeout therefore lands in the next
transaction, and the one after, each taking the previous one's answer (a PING's model
number read as firmware, a CRC as a voltage). So the driver frames its own unicast
transactions on the SDK's txPacket/rxPacket and (1) takes a reply only from the servo
asked and with exactly the parameter length asked; (2) after any failure, counts that
servo out of step, since the lost reply may still come, and before its next
transaction sends a READ whose length nothing else uses and throws away every packet
until that READ's own reply: the bus is FIFO, so nothing older can follow it. No quiet
gap can tell a late reply from none (behind a pty a reply can come after any gap);
the marker can, and costs nothing until a transaction fails. Every wait is bounded by
the reply timeout and :data:`MAX_PACKETS_PER_WAIT`.

Every transaction, unicast or sync, goes through :meth:`Transport.with_retries`: bounded
tries, the resync of whatever servo is out of step before each, one count per failure.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from ..errors import ServoCommunicationError, ServoError
from . import dxl_registers as reg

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
#: ours: the servo answered that our packet reached it garbled (its status error CRC). It is
#: in step (this reply was the answer), so the packet is sent again without a resync
COMM_SERVO_SAW_CRC = -3901

# Protocol 2.0 instructions and packet offsets (dynamixel_sdk's robotis_def and
# protocol2_packet_handler), for the transactions the driver frames itself
INST_PING, INST_READ, INST_WRITE, INST_REBOOT = 1, 2, 3, 8
PKT_ID, PKT_LENGTH_L, PKT_LENGTH_H, PKT_INSTRUCTION, PKT_ERROR = 4, 5, 6, 7, 8
#: a status packet's LENGTH field counts instruction, error and CRC besides the parameters
STATUS_OVERHEAD = 4
#: the lengths of the resynchronising READ (from address 0: Model Number .. Drive Mode, so
#: the ID register at 7 is in it), used in turn: no other transaction's reply has 8..11
#: parameters (register reads 1, 2 or 4, PING 3, the sample 12, the state block 35,
#: acknowledgements 0), and two resyncs in a row never wait for the same length
MARKER_LENGTHS = (8, 9, 10, 11)
#: at most this many status packets are read (and thrown away) while waiting for one reply:
#: the wait is bounded by its timeout anyway; this bounds it against a babbling bus too
MAX_PACKETS_PER_WAIT = 16

T = TypeVar("T")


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
    #: resynchronising READs sent after a failed transaction (:meth:`Transport.resync`)
    resyncs: int = 0


class Transport:
    """The transactions of one open bus: ``port`` a dynamixel-sdk PortHandler (the driver's
    subclass, :func:`~.dxl_port.port_handler_class`), ``ph`` a Protocol 2.0 PacketHandler.

    ``unsynced`` holds the servos whose replies may be out of step with our requests (a
    transaction of theirs failed, so its reply may still come); each is resynchronised
    before its next transaction. ``log`` is the driver's logger, so that retries are logged
    under its name. ``error`` builds the exception of a transaction that failed every try:
    (servo id or None, what, last result) -> ServoError.
    """

    def __init__(
        self,
        port,
        ph,
        *,
        ids: tuple[int, ...],
        retries: int,
        stats: BusStats,
        log: logging.Logger,
        error: Callable[[int | None, str, int], ServoError],
    ) -> None:
        self.port = port
        self.port_name = port.port_name
        self.ph = ph
        self.ids = ids
        self.retries = retries
        self.stats = stats
        self.log = log
        self.error = error
        self.unsynced: set[int] = set()
        self._marker_turn = 0

    # -- framing ---------------------------------------------------------------------------
    def send(self, servo_id: int, instruction: int, params: bytes) -> int:
        """One instruction packet, framed (CRC, stuffing) and sent by the SDK's txPacket."""
        n = len(params) + 3  # instruction + CRC
        pkt = [0] * (n + 7)
        pkt[PKT_ID] = servo_id
        pkt[PKT_LENGTH_L], pkt[PKT_LENGTH_H] = n & 0xFF, n >> 8
        pkt[PKT_INSTRUCTION] = instruction
        pkt[8 : 8 + len(params)] = params
        return self.ph.txPacket(self.port, pkt)

    def _stale(self, servo_id: int) -> None:
        self.log.info("%s: a late reply of servo %d thrown away", self.port_name, servo_id)
        self.stats.stale_replies += 1
        if servo_id in self.ids:
            self.unsynced.add(servo_id)

    def receive(
        self, servo_id: int, n_params: int, later: tuple[int, ...] = ()
    ) -> tuple[int, int, list]:
        """The status packet of ``servo_id`` with ``n_params`` parameters: (result, error,
        parameters). Another servo's packet is skipped, and counted stale unless that servo
        is in ``later`` (it answers after this one in the same sync read: this one's reply
        was lost, and the wait times out, as the SDK's does); this servo's packet of another
        length is a late reply, :data:`COMM_RX_STALE`."""
        ph, port = self.ph, self.port
        want = n_params + STATUS_OVERHEAD
        for _ in range(MAX_PACKETS_PER_WAIT):
            rx, result = ph.rxPacket(port, False)
            if result != COMM_SUCCESS:
                return result, 0, []
            rid = rx[PKT_ID]
            if rid == servo_id:
                if rx[PKT_LENGTH_L] | rx[PKT_LENGTH_H] << 8 == want:
                    return (
                        COMM_SUCCESS,
                        rx[PKT_ERROR],
                        rx[PKT_ERROR + 1 : PKT_ERROR + 1 + n_params],
                    )
                self._stale(rid)
                return COMM_RX_STALE, 0, []
            if rid not in later:
                self._stale(rid)
        self.unsynced.add(servo_id)
        return COMM_RX_STALE, 0, []

    def resync(self, servo_id: int) -> int:
        """Bring ``servo_id``'s replies back in step with our requests: a READ of a length no
        other transaction uses, every packet before its reply thrown away (and counted)."""
        self.stats.resyncs += 1
        n = MARKER_LENGTHS[self._marker_turn % len(MARKER_LENGTHS)]
        self._marker_turn += 1
        result = self.send(servo_id, INST_READ, bytes((0, 0, n, 0)))
        if result != COMM_SUCCESS:
            return result
        port = self.port
        port.setPacketTimeout(n + 11)
        want = n + STATUS_OVERHEAD
        for _ in range(MAX_PACKETS_PER_WAIT):
            rx, result = self.ph.rxPacket(port, False)
            if result != COMM_SUCCESS:
                return result
            rid = rx[PKT_ID]
            if (
                rid == servo_id
                and rx[PKT_LENGTH_L] | rx[PKT_LENGTH_H] << 8 == want
                and rx[PKT_ERROR + 1 + reg.ID.address] == servo_id
            ):
                self.unsynced.discard(servo_id)
                return COMM_SUCCESS
            self._stale(rid)
        return COMM_RX_STALE

    # -- retries ---------------------------------------------------------------------------
    def _count_failure(self, result: int) -> None:
        # a stale reply was counted where it was seen (stale_replies), one per packet
        if result == COMM_RX_TIMEOUT:
            self.stats.rx_timeouts += 1
        elif result == COMM_RX_CORRUPT:
            self.stats.corrupt_packets += 1

    def with_retries(
        self,
        attempt: Callable[[], tuple[int, int | None, T]],
        *,
        what: str,
        log_what: str,
        servos: tuple[int, ...],
        result: int = COMM_RX_TIMEOUT,
    ) -> T:
        """``attempt`` tried up to ``retries + 1`` times; its value once it succeeds.

        ``attempt()`` sends one transaction and reads its replies: (result, the servo to
        blame or None for "as before", value). Before each try, every servo of ``servos``
        that is out of step is resynchronised (a failed resync is a failed try). A failed
        try counts one failure and leaves ``servos`` out of step, unless nothing was sent
        (the port busy: its flag is cleared) or the servo saw our packet garbled
        (:data:`COMM_SERVO_SAW_CRC`: counted corrupt, sent again). After the last, the
        error of ``what``."""
        stats, unsynced = self.stats, self.unsynced
        culprit: int | None = None
        for n in range(self.retries + 1):
            if n:
                stats.retries += 1
                self.log.info(
                    "%s: %s failed (result %d), retry %d of %d",
                    self.port_name,
                    log_what,
                    result,
                    n,
                    self.retries,
                )
            if unsynced:
                result = COMM_SUCCESS
                for i in servos:
                    if i in unsynced:
                        result = self.resync(i)
                        if result != COMM_SUCCESS:
                            culprit = i
                            break
                if result != COMM_SUCCESS:
                    if result == COMM_PORT_BUSY:
                        self.port.is_using = False
                    self._count_failure(result)
                    continue
            stats.transactions += 1
            result, who, value = attempt()
            if who is not None:
                culprit = who
            if result == COMM_SUCCESS:
                return value
            if result == COMM_SERVO_SAW_CRC:
                stats.corrupt_packets += 1
                result = COMM_RX_CORRUPT
                continue
            if result == COMM_PORT_BUSY:
                self.port.is_using = False  # nothing was sent: still in step
            else:
                unsynced.update(servos)
            self._count_failure(result)
        raise self.error(culprit, what, result)

    def transact(
        self, servo_id: int, what: str, instruction: int, params: bytes, n_reply: int
    ) -> tuple[list, int]:
        """One unicast transaction with bounded retries: (reply parameters, error byte).

        A status error other than CRC (and the alert bit) is the servo refusing: a
        ServoError at once, not a retry."""
        port, where = self.port, self.port_name

        def attempt() -> tuple[int, int, tuple[list, int] | None]:
            result = self.send(servo_id, instruction, params)
            if result != COMM_SUCCESS:
                return result, servo_id, None
            port.setPacketTimeout(n_reply + 11)
            result, error, data = self.receive(servo_id, n_reply)
            if result != COMM_SUCCESS:
                return result, servo_id, None
            code = error & ~reg.ERR_ALERT
            if code == reg.ERR_CRC:  # the servo saw our packet garbled: send it again
                return COMM_SERVO_SAW_CRC, servo_id, None
            if code:
                raise ServoError(
                    f"servo {servo_id} on {where} refused {what}: {reg.status_error_name(error)}",
                    port=where,
                    servo_id=servo_id,
                )
            return COMM_SUCCESS, servo_id, (data, error)

        try:
            return self.with_retries(
                attempt,
                what=what,
                log_what=f"{what} to servo {servo_id}",
                servos=(servo_id,),
            )
        except ServoError:
            raise
        except BaseException:
            # interrupted mid-wait (Ctrl-C, a stop signal, an unplugged adapter): the reply
            # may still come, and must not be the answer to the torque-off that follows;
            # and the SDK's busy flag, left set, would refuse that torque-off
            self.unsynced.add(servo_id)
            port.is_using = False
            raise

    def reboot(self, servo_id: int, wait_s: float) -> None:
        """REBOOT, then PING until the servo answers again (at most ``wait_s``)."""
        port = self.port
        self.transact(servo_id, "REBOOT", INST_REBOOT, b"", 0)
        self.stats.reboots += 1
        deadline = time.monotonic() + wait_s
        while True:
            time.sleep(0.02)
            port.is_using = False
            # a PING unanswered while the servo boots may still be answered later: any
            # failure leaves it out of step, resynchronised before its next transaction
            result = self.send(servo_id, INST_PING, b"")
            if result == COMM_SUCCESS:
                port.setPacketTimeout(3 + 11)
                result, _, _ = self.receive(servo_id, 3)
            if result == COMM_SUCCESS:
                return
            self.unsynced.add(servo_id)
            if time.monotonic() > deadline:
                raise ServoCommunicationError(
                    f"servo {servo_id} on {self.port_name} did not come back after REBOOT",
                    port=self.port_name,
                    servo_id=servo_id,
                    hint="power-cycle the servos",
                )
