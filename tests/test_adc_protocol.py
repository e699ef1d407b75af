"""The ADC board's wire format: CRC, packet layouts, and the streaming decoder."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic.drivers import adc_protocol as p

# The worked example of firmware_notes/adc_protocol.md: seq 258, t 1 000 000 us, counts 2048, 1536.
EXAMPLE_FRAME = bytes.fromhex("a5 5a 80 0a 02 01 40 42 0f 00 00 08 00 06 77 5e")


def crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE written out bit by bit, as the firmware sketch does."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def test_crc_check_value():
    assert p.crc16(b"123456789") == 0x29B1  # the catalogue check value of CRC-16/CCITT-FALSE


@given(st.binary(max_size=80))
def test_crc_matches_bitwise_reference(data):
    assert p.crc16(data) == crc16_bitwise(data)


def test_worked_example_frame():
    assert p.encode_frame(258, 1_000_000, [2048, 1536]) == EXAMPLE_FRAME
    frames = p.FrameDecoder().feed(EXAMPLE_FRAME)
    assert frames == [p.AdcFrame(258, 1_000_000, (2048, 1536))]


def test_command_layouts():
    assert p.encode_command(p.CMD_IDENTIFY) == bytes.fromhex("a5 5a 01 00 3e 2e")
    rate = p.encode_command(p.CMD_SET_RATE, 200.0)
    assert rate[:4] == bytes.fromhex("a5 5a 04 04")
    assert struct.unpack("<I", rate[4:8]) == (200_000,)  # millihertz
    with pytest.raises(ValueError):
        p.encode_command(p.CMD_SET_RATE)
    with pytest.raises(ValueError):
        p.encode_command(p.MSG_DATA)


def test_counters_wrap_on_the_wire():
    frame = p.FrameDecoder().feed(p.encode_frame(65536 + 7, (1 << 32) + 9, [1, 2]))[0]
    assert (frame.seq, frame.t_device_us) == (7, 9)


def test_replies_go_to_messages_not_frames():
    d = p.FrameDecoder()
    stream = (
        p.encode_info("1.2.3", 2, 12, 250.5, True)
        + EXAMPLE_FRAME
        + p.encode_ack(p.CMD_START)
        + p.encode_nak(p.CMD_SET_RATE, p.ERR_RATE_OUT_OF_RANGE)
    )
    assert len(d.feed(stream)) == 1
    info, ack, nak = d.messages
    parsed = p.parse_info(info.payload)
    assert parsed == p.InfoPayload(1, "1.2.3", 2, 12, 250.5, True)
    assert (ack.name, ack.payload) == ("ACK", bytes([p.CMD_START]))
    assert p.NAK.unpack(nak.payload) == (p.CMD_SET_RATE, p.ERR_RATE_OUT_OF_RANGE)


def test_resynchronises_after_garbage():
    d = p.FrameDecoder()
    garbage = b"\x00\xa5\x13\xa5\x5a\xff" + b"hello"  # includes a false sync with an unknown type
    frames = d.feed(garbage + EXAMPLE_FRAME + EXAMPLE_FRAME)
    assert len(frames) == 2
    assert d.garbage_bytes == len(garbage)
    assert d.resyncs == 1
    assert d.crc_errors == 0


def test_rejects_crc_failure_and_keeps_the_next_frame():
    bad = bytearray(EXAMPLE_FRAME)
    bad[8] ^= 0x10
    d = p.FrameDecoder()
    good = p.encode_frame(259, 1_005_000, [2049, 1537])
    frames = d.feed(bytes(bad) + good)
    assert [f.seq for f in frames] == [259]
    assert d.crc_errors == 1
    assert d.garbage_bytes == len(bad)
    assert d.resyncs == 1


def test_false_sync_with_plausible_header_does_not_swallow_frames():
    # A5 5A 80 3C looks like a data header of 60 bytes; the CRC then fails and the real
    # frames inside those 60 bytes are found.
    d = p.FrameDecoder()
    stream = b"\xa5\x5a\x80\x3c" + EXAMPLE_FRAME * 6
    assert len(d.feed(stream)) == 6
    assert d.crc_errors == 1


def test_partial_frame_waits_for_the_rest():
    d = p.FrameDecoder()
    assert d.feed(EXAMPLE_FRAME[:7]) == []
    assert d.garbage_bytes == 0
    assert len(d.feed(EXAMPLE_FRAME[7:])) == 1


def test_odd_data_length_is_a_false_sync():
    body = bytes([p.MSG_DATA, 7]) + b"\x00" * 7
    packet = p.SYNC + body + struct.pack("<H", p.crc16(body))
    d = p.FrameDecoder()
    assert d.feed(packet) == []
    assert d.garbage_bytes == len(packet)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_random_bytes_never_raise(data):
    d = p.FrameDecoder()
    for f in d.feed(data):
        assert 0 <= f.seq < p.SEQ_MODULO
    assert d.garbage_bytes <= len(data)


frames_st = st.lists(
    st.tuples(
        st.integers(0, 0xFFFF),
        st.integers(0, 0xFFFFFFFF),
        st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=8),
    ),
    max_size=12,
)
chunk_st = st.one_of(st.binary(max_size=20), st.sampled_from([b"\xa5", b"\xa5\x5a", b"\x5a"]))


@settings(max_examples=200, deadline=None)
@given(frames_st, st.lists(chunk_st, max_size=13), st.lists(st.integers(0, 400), max_size=20))
def test_any_split_decodes_the_same(frames, garbage, cuts):
    stream = bytearray()
    for i, (seq, t, counts) in enumerate(frames):
        if i < len(garbage):
            stream += garbage[i]
        stream += p.encode_frame(seq, t, counts)
    stream = bytes(stream)
    whole = p.FrameDecoder()
    expected = whole.feed(stream)
    pieces = p.FrameDecoder()
    got = []
    edges = sorted({0, len(stream), *(c for c in cuts if c < len(stream))})
    for a, b in zip(edges, edges[1:], strict=False):
        got += pieces.feed(stream[a:b])
    assert got == expected
    assert (pieces.crc_errors, pieces.garbage_bytes, pieces.resyncs) == (
        whole.crc_errors,
        whole.garbage_bytes,
        whole.resyncs,
    )
    # Byte by byte too: the hardest split.
    single = p.FrameDecoder()
    got1 = [f for i in range(len(stream)) for f in single.feed(stream[i : i + 1])]
    assert got1 == expected


@settings(max_examples=100, deadline=None)
@given(frames_st)
def test_clean_stream_round_trips(frames):
    stream = b"".join(p.encode_frame(s, t, c) for s, t, c in frames)
    d = p.FrameDecoder()
    got = d.feed(stream)
    assert [(f.seq, f.t_device_us, list(f.counts)) for f in got] == frames
    assert (d.crc_errors, d.garbage_bytes, d.resyncs) == (0, 0, 0)


def test_protocol_document_examples_are_what_the_codec_sends():
    """The byte tables of firmware_notes/adc_protocol.md stay true to the code."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "firmware_notes" / "adc_protocol.md").read_text()
    expected = {
        "IDENTIFY": p.encode_command(p.CMD_IDENTIFY),
        "START": p.encode_command(p.CMD_START),
        "STOP": p.encode_command(p.CMD_STOP),
        "SET_RATE 200 Hz": p.encode_command(p.CMD_SET_RATE, 200.0),
        "INFO fw 1.0.0, 2 ch, 12 bit, 200 Hz, idle": p.encode_info("1.0.0", 2, 12, 200.0, False),
        "ACK of START": p.encode_ack(p.CMD_START),
        "NAK of SET_RATE, rate out of range": p.encode_nak(p.CMD_SET_RATE, p.ERR_RATE_OUT_OF_RANGE),
    }
    for name, packet in expected.items():
        assert f"| {name}".ljust(10) in doc
        assert f"`{packet.hex(' ')}`" in doc, name
    assert EXAMPLE_FRAME.hex(" ") in doc
