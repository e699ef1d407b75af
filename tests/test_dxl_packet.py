"""Protocol 2.0 codec: the e-manual's example packets, byte stuffing, the streaming parser."""

from __future__ import annotations

import pytest
from dynamixel_sdk import PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic.virtual import dxl_packet as dp


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# Example packets of the ROBOTIS e-manual, "Protocol 2.0" (instruction and status examples)
EMANUAL = [
    # (bytes, id, instruction, params, error)
    ("FF FF FD 00 01 03 00 01 19 4E", 1, dp.INST_PING, "", None),
    ("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D", 1, dp.INST_STATUS, "06 04 26", 0),
    ("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15", 1, dp.INST_READ, "84 00 04 00", None),
    ("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0", 1, dp.INST_STATUS, "A6 00 00 00", 0),
    (
        "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89",
        1,
        dp.INST_WRITE,
        "74 00 00 02 00 00",
        None,
    ),
    ("FF FF FD 00 01 04 00 55 00 A1 0C", 1, dp.INST_STATUS, "", 0),
    ("FF FF FD 00 01 03 00 08 2F 4E", 1, dp.INST_REBOOT, "", None),
    (
        "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA",
        0xFE,
        dp.INST_SYNC_READ,
        "84 00 04 00 01 02",
        None,
    ),
    ("FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE", 2, dp.INST_STATUS, "1F 08 00 00", 0),
    (
        "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",
        0xFE,
        dp.INST_SYNC_WRITE,
        "74 00 04 00 01 96 00 00 00 02 AA 00 00 00",
        None,
    ),
]


@pytest.mark.parametrize("raw,servo_id,inst,params,error", EMANUAL)
def test_emanual_examples_encode_and_parse(raw, servo_id, inst, params, error):
    raw_b = h(raw)
    if error is None:
        assert dp.encode_instruction(servo_id, inst, h(params)) == raw_b
    else:
        assert dp.encode_status(servo_id, error, h(params)) == raw_b
    parser = dp.PacketParser()
    parser.feed(raw_b)
    pkt = parser.next_packet()
    assert pkt == dp.Packet(servo_id, inst, h(params), error=error)
    assert parser.next_packet() is None
    assert parser.pending == 0


def test_crc_is_the_sdk_crc():
    sdk = PacketHandler(2.0)
    for raw, *_ in EMANUAL:
        b = list(h(raw))
        assert dp.crc16(bytes(b[:-2])) == sdk.updateCRC(0, b, len(b) - 2) == b[-2] | b[-1] << 8


def test_byte_stuffing_matches_the_sdk():
    # params that contain the header sequence FF FF FD must get an extra FD
    params = h("74 00 FF FF FD 00 FF FF FD FD")
    ours = dp.encode_instruction(1, dp.INST_WRITE, params)
    sdk = PacketHandler(2.0)
    pkt = [0] * 7 + [dp.INST_WRITE] + list(params) + [0, 0]
    pkt[4], pkt[5], pkt[6] = 1, (len(params) + 3) & 0xFF, (len(params) + 3) >> 8
    stuffed = sdk.addStuffing(pkt)
    stuffed[0:4] = [0xFF, 0xFF, 0xFD, 0x00]
    n = (stuffed[5] | stuffed[6] << 8) + 7
    crc = sdk.updateCRC(0, stuffed, n - 2)
    stuffed[n - 2], stuffed[n - 1] = crc & 0xFF, crc >> 8
    assert ours == bytes(stuffed[:n])
    assert ours.count(h("FF FF FD FD")) == 2  # one stuffed FD per header-like run
    parser = dp.PacketParser()
    parser.feed(ours)
    assert parser.next_packet().params == params


def test_stuff_unstuff_roundtrip_edge_cases():
    for body in [b"", h("FF FF FD"), h("FF FF FD FD"), h("FF FF FF FD"), h("FD FF FF FD 00")]:
        assert dp.unstuff(dp.stuff(body)) == body
        assert h("FF FF FD") not in dp.stuff(body).replace(h("FF FF FD FD"), b"")


def test_bad_crc_raises_packet_error_then_parser_continues():
    bad = bytearray(h("FF FF FD 00 01 03 00 01 19 4E"))
    bad[-1] ^= 1
    parser = dp.PacketParser()
    parser.feed(bytes(bad) + h("FF FF FD 00 01 03 00 08 2F 4E"))
    with pytest.raises(dp.PacketError) as exc:
        parser.next_packet()
    assert exc.value.reason == "crc" and exc.value.servo_id == 1
    assert parser.next_packet().instruction == dp.INST_REBOOT


def test_garbage_before_a_packet_is_skipped_and_partial_packets_wait():
    parser = dp.PacketParser()
    raw = h("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")
    parser.feed(h("00 13 FF FF 37") + raw[:5])
    assert parser.next_packet() is None
    parser.feed(raw[5:])
    assert parser.next_packet().params == h("84 00 04 00")


def test_impossible_length_is_a_packet_error():
    parser = dp.PacketParser()
    parser.feed(h("FF FF FD 00 01 FF FF 01 02 03"))
    with pytest.raises(dp.PacketError) as exc:
        parser.next_packet()
    assert exc.value.reason == "length"


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=64), max_size=12))
def test_fuzz_random_bytes_raise_only_packet_error(chunks):
    parser = dp.PacketParser()
    for chunk in chunks:
        parser.feed(chunk)
        for _ in range(10_000):  # every call makes progress; this bound is never reached
            try:
                if parser.next_packet() is None:
                    break
            except dp.PacketError:
                continue
        else:
            pytest.fail("parser made no progress")


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 253),
            st.sampled_from([1, 2, 3, 0x55, 0x82, 0x83]),
            st.binary(max_size=40),
        ),
        min_size=1,
        max_size=5,
    ),
    st.binary(max_size=20).filter(lambda b: 0xFF not in b),
    st.integers(1, 7),
)
def test_fuzz_packets_survive_noise_and_any_chunking(packets, noise, chunk):
    stream = noise + b"".join(dp.encode(i, inst, params) for i, inst, params in packets)
    parser = dp.PacketParser()
    got = []
    for k in range(0, len(stream), chunk):
        parser.feed(stream[k : k + chunk])
        got += parser.packets()
    want = []
    for i, inst, params in packets:
        if inst == dp.INST_STATUS:
            if not params:
                continue  # a status packet needs its error byte; this one is rightly refused
            want.append(dp.Packet(i, inst, params[1:], error=params[0]))
        else:
            want.append(dp.Packet(i, inst, params))
    assert got == want
