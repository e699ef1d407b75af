"""The servo bus's transport byte by byte, in-process: a script of (bytes written, bytes
answered) pairs stands in for the line (tests/_scripted_dxl.py ``ExpectedSerial``), under
the driver's own PortHandler and the unmodified dynamixel-sdk. Reply timeouts run on a
device clock advanced by every read, so no test waits or depends on the machine's speed.

Literal packets are the ROBOTIS e-Manual's Protocol 2.0 examples (PING and READ of Present
Position to ID 1); the others are built with the project's encoder
(``haptic.virtual.dxl_packet``), which tests/test_dxl_packet.py checks on its own.
"""

from __future__ import annotations

import logging
from contextlib import contextmanager

import pytest
from _scripted_dxl import BYTE_MS, DeviceClock, ExpectedSerial
from dynamixel_sdk import PacketHandler

from haptic.drivers import dxl_registers as reg
from haptic.drivers import dxl_transport as T
from haptic.drivers.dxl_errors import comm_error
from haptic.drivers.dxl_port import port_handler_class
from haptic.errors import ServoCommunicationError, ServoError
from haptic.virtual import dxl_packet as dxl

PING_1 = bytes.fromhex("ff ff fd 00 01 03 00 01 19 4e")
READ_POSITION_1 = bytes.fromhex("ff ff fd 00 01 07 00 02 84 00 04 00 1d 15")
#: Present Position 166
POSITION_166 = bytes.fromhex("ff ff fd 00 01 08 00 55 00 a6 00 00 00 8c c0")
#: the SDK's reply timeout for a 4-parameter READ: its LATENCY_TIMER 16 ms x 2 + 2 ms + bytes
SDK_TIMEOUT_MS = 34.0


def read(servo_id: int, address: int, n: int) -> bytes:
    return dxl.encode_instruction(servo_id, dxl.INST_READ, bytes((address, 0, n, 0)))


def marker(servo_id: int, n: int) -> bytes:
    """The resynchronising READ: Model Number .. (n registers from address 0)."""
    return read(servo_id, 0, n)


def marker_reply(servo_id: int, n: int) -> bytes:
    table = bytearray(n)
    table[reg.ID.address] = servo_id
    return dxl.encode_status(servo_id, 0, bytes(table))


def status(servo_id: int, params: bytes = b"", error: int = 0) -> bytes:
    return dxl.encode_status(servo_id, error, params)


@contextmanager
def scripted(script, *, retries: int = 2, unsynced=()):
    """A Transport on the script; every scripted write must have come by the end."""
    clock = DeviceClock(limit_ms=60_000)
    line = ExpectedSerial(script, clock)

    class Port(port_handler_class()):
        def getCurrentTime(self):
            return clock.now_ms

    port = Port("scripted")
    port.ser, port.is_open, port.baudrate = line, True, 1_000_000
    port.tx_time_per_byte = BYTE_MS

    def error(servo_id, what, result):
        return comm_error(
            servo_id, what, result, where="scripted", virtual=False, tries=retries + 1, baudrate=1
        )

    link = T.Transport(
        port,
        PacketHandler(2.0),
        ids=(1, 2),
        retries=retries,
        stats=T.BusStats(),
        log=logging.getLogger("test"),
        error=error,
    )
    link.unsynced = set(unsynced)
    link.clock = clock
    yield link
    line.assert_done()


def read_position(link) -> list:
    data, err = link.transact(1, "READ Present Position", T.INST_READ, bytes((132, 0, 4, 0)), 4)
    assert err == 0
    return data


def test_a_read_is_framed_as_the_manual_shows_and_its_reply_taken():
    with scripted([(READ_POSITION_1, POSITION_166)]) as link:
        assert read_position(link) == [0xA6, 0, 0, 0]
        assert link.stats == T.BusStats(transactions=1)
    with scripted([(PING_1, status(1, bytes((0x24, 0x04, 46))))]) as link:
        assert link.transact(1, "PING", T.INST_PING, b"", 3) == ([0x24, 0x04, 46], 0)


def test_header_bytes_in_a_reply_are_unstuffed():
    # Present Position FF FF FD 00 comes as FF FF FD FD 00: the value, not a new header
    back = status(1, bytes((0xFF, 0xFF, 0xFD, 0x00)))
    assert bytes((0xFF, 0xFF, 0xFD, 0xFD)) in back[7:]
    with scripted([(READ_POSITION_1, back)]) as link:
        assert read_position(link) == [0xFF, 0xFF, 0xFD, 0x00]


def test_garbage_around_a_reply_is_skipped():
    junk = bytes(range(0x20, 0x60)) + b"\xff\xff\xfd"  # ends in a false start of a header
    with scripted([(READ_POSITION_1, junk + POSITION_166 + b"\x00\xff")]) as link:
        assert read_position(link) == [0xA6, 0, 0, 0]
        assert link.stats.retries == 0


def test_an_out_of_step_servo_is_resynchronised_before_its_transaction():
    # a late PING reply and noise come before the marker's own reply: thrown away, counted
    late = status(1, bytes((0x24, 0x04, 46)))
    script = [
        (marker(1, 8), late + b"\x13\x37" + marker_reply(1, 8)),
        (READ_POSITION_1, POSITION_166),
    ]
    with scripted(script, unsynced={1}) as link:
        assert read_position(link) == [0xA6, 0, 0, 0]
        assert link.unsynced == set()
        assert (link.stats.resyncs, link.stats.stale_replies, link.stats.retries) == (1, 1, 0)


def test_markers_take_turns_in_length_and_must_name_the_servo():
    # a reply of the marker's length whose ID register is not the servo's is no marker
    fake = status(1, bytes(8))  # ID register 0
    script = [
        (marker(1, 8), fake),  # taken as stale; the wait then times out: a failed try
        (marker(1, 9), marker_reply(1, 9)),
        (READ_POSITION_1, POSITION_166),
    ]
    with scripted(script, unsynced={1}) as link:
        assert read_position(link) == [0xA6, 0, 0, 0]
        assert link.stats.resyncs == 2 and link.stats.retries == 1
        assert link.stats.stale_replies == 1 and link.stats.rx_timeouts == 1


def test_retries_are_bounded_and_each_try_waits_out_its_timeout_on_the_device_clock():
    script = [(READ_POSITION_1, None), (marker(1, 8), None), (marker(1, 9), None)]
    with scripted(script, retries=2) as link:
        with pytest.raises(ServoCommunicationError, match="no reply from servo 1 on scripted"):
            read_position(link)
        s = link.stats
        assert (s.transactions, s.retries, s.rx_timeouts, s.resyncs) == (1, 2, 3, 2)
        assert link.unsynced == {1}
        waited = link.clock.now_ms
        assert 3 * SDK_TIMEOUT_MS < waited < 3 * (SDK_TIMEOUT_MS + 5)


def test_a_reply_with_a_bad_crc_is_retried_after_a_resync():
    bad = POSITION_166[:-1] + bytes((POSITION_166[-1] ^ 0x01,))
    script = [
        (READ_POSITION_1, bad),
        (marker(1, 8), marker_reply(1, 8)),
        (READ_POSITION_1, POSITION_166),
    ]
    with scripted(script) as link:
        assert read_position(link) == [0xA6, 0, 0, 0]
        s = link.stats
        assert (s.corrupt_packets, s.retries, s.resyncs, s.rx_timeouts) == (1, 1, 1, 0)


def test_a_servo_that_saw_our_packet_garbled_gets_it_again_without_a_resync():
    script = [
        (READ_POSITION_1, status(1, bytes(4), error=reg.ERR_CRC)),
        (READ_POSITION_1, POSITION_166),
    ]
    with scripted(script) as link:
        assert read_position(link) == [0xA6, 0, 0, 0]
        assert (link.stats.corrupt_packets, link.stats.resyncs) == (1, 0)


def test_a_refusal_is_an_error_at_once_not_a_retry():
    with scripted([(READ_POSITION_1, status(1, bytes(4), error=reg.ERR_ACCESS))]) as link:
        with pytest.raises(ServoError, match="servo 1 on scripted refused READ Present Position"):
            read_position(link)
        assert link.stats.retries == 0


def test_a_reply_of_another_length_or_servo_is_never_taken():
    script = [
        # the servo's reply with 2 parameters to a 4-parameter read: a late reply
        (READ_POSITION_1, status(1, b"\x01\x02")),
        (marker(1, 8), marker_reply(1, 8)),
        # servo 2 answering servo 1's read: skipped, and the wait goes on for servo 1's
        (READ_POSITION_1, status(2, bytes(4)) + POSITION_166),
    ]
    with scripted(script) as link:
        assert read_position(link) == [0xA6, 0, 0, 0]
        assert link.stats.stale_replies == 2 and link.unsynced == {2}


def test_a_babbling_bus_ends_a_wait_after_a_bounded_number_of_packets():
    babble = status(3, bytes(4)) * (T.MAX_PACKETS_PER_WAIT + 10)
    script = [(READ_POSITION_1, babble), (marker(1, 8), marker_reply(1, 8))]
    script.append((READ_POSITION_1, POSITION_166))
    with scripted(script) as link:
        assert read_position(link) == [0xA6, 0, 0, 0]
        assert link.stats.stale_replies == T.MAX_PACKETS_PER_WAIT


def test_an_interrupted_wait_leaves_the_servo_out_of_step_and_the_port_free():
    with scripted([(READ_POSITION_1, None)]) as link:
        link.ph.rxPacket = lambda port, fast: (_ for _ in ()).throw(KeyboardInterrupt)
        with pytest.raises(KeyboardInterrupt):
            read_position(link)
        assert link.unsynced == {1} and link.port.is_using is False


def test_one_retry_helper_for_sync_transactions_too():
    """A busy port is no failure of the servos: no resync, flag cleared; every other failed
    try leaves the servos named out of step; the last result names what failed."""
    with scripted([]) as link:
        results = iter([T.COMM_PORT_BUSY, T.COMM_RX_TIMEOUT, T.COMM_SUCCESS])

        def attempt():
            return next(results), None, "value"

        link.unsynced = set()
        link.resync = lambda i: T.COMM_SUCCESS  # the resync's own bytes are tested above

        seen = []

        def busy_then():
            seen.append(link.port.is_using)
            result, who, value = attempt()
            link.port.is_using = result == T.COMM_PORT_BUSY  # as the SDK leaves it
            return result, who, value

        assert link.with_retries(busy_then, what="SYNC", log_what="SYNC", servos=(1, 2)) == "value"
        assert seen == [False, False, False]  # the busy flag cleared before the next try
        s = link.stats
        assert (s.transactions, s.retries, s.rx_timeouts) == (3, 2, 1)
        with pytest.raises(ServoCommunicationError, match="cannot send to the servos"):
            link.with_retries(
                lambda: (T.COMM_TX_FAIL, None, None),
                what="SYNC WRITE Goal PWM",
                log_what="SYNC WRITE Goal PWM",
                servos=(),
                result=T.COMM_TX_FAIL,
            )
        assert link.stats.transactions == 3 + 3
