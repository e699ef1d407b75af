"""Wire format of the potentiometer ADC board (see ``firmware_notes/adc_protocol.md``).

A pure codec, no I/O: the pyserial driver and the virtual board both use it, so the two
sides cannot drift apart. Every packet, in both directions, is

    SYNC (A5 5A) | TYPE u8 | LEN u8 | PAYLOAD (LEN bytes) | CRC-16/CCITT-FALSE u16

little-endian, the CRC over TYPE, LEN and PAYLOAD. :class:`FrameDecoder` turns an
arbitrary byte stream into data frames (returned) and other messages (queued), and never
raises on any input.
"""

from __future__ import annotations

import binascii
import struct
from collections import deque
from dataclasses import dataclass

SYNC = b"\xa5\x5a"
HEADER_SIZE = 4  #: SYNC + TYPE + LEN
CRC_SIZE = 2
MAX_PAYLOAD = 64  #: longest payload either side sends; a longer LEN is a false sync
PROTOCOL_VERSION = 1
#: replies (INFO/ACK/NAK) kept for the host to pick up: a command waits for one reply at a
#: time, so a few dozen is ample, and a board flooding ACKs cannot grow memory without end
MAX_QUEUED_MESSAGES = 64

# Packet types: host -> board commands have the high bit clear, board -> host messages set.
CMD_IDENTIFY = 0x01
CMD_START = 0x02
CMD_STOP = 0x03
CMD_SET_RATE = 0x04
MSG_DATA = 0x80
MSG_INFO = 0x81
MSG_ACK = 0x82
MSG_NAK = 0x83
COMMANDS = (CMD_IDENTIFY, CMD_START, CMD_STOP, CMD_SET_RATE)
MESSAGES = (MSG_DATA, MSG_INFO, MSG_ACK, MSG_NAK)
TYPE_NAMES = {
    CMD_IDENTIFY: "IDENTIFY",
    CMD_START: "START",
    CMD_STOP: "STOP",
    CMD_SET_RATE: "SET_RATE",
    MSG_DATA: "DATA",
    MSG_INFO: "INFO",
    MSG_ACK: "ACK",
    MSG_NAK: "NAK",
}

# NAK error codes.
ERR_UNKNOWN_COMMAND = 1
ERR_BAD_LENGTH = 2
ERR_RATE_OUT_OF_RANGE = 3
ERROR_NAMES = {
    ERR_UNKNOWN_COMMAND: "unknown command",
    ERR_BAD_LENGTH: "wrong payload length",
    ERR_RATE_OUT_OF_RANGE: "rate out of range",
}

# Payload layouts (struct formats, little-endian).
DATA_HEAD = struct.Struct("<HI")  #: seq u16, t_us u32; then one u16 count per channel
INFO = struct.Struct(
    "<BBBBBBIB"
)  #: protocol, fw major/minor/patch, channels, bits, rate_mhz, streaming
SET_RATE = struct.Struct("<I")  #: rate in millihertz
ACK = struct.Struct("<B")  #: the acknowledged command type
NAK = struct.Struct("<BB")  #: the refused command type, error code
SEQ_MODULO = 1 << 16
CLOCK_MODULO = 1 << 32

_TYPES = frozenset(COMMANDS + MESSAGES)
_CRC_INIT = 0xFFFF


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection); check("123456789") = 0x29B1."""
    # binascii.crc_hqx is this exact polynomial, in C: about 50x faster than a Python loop.
    return binascii.crc_hqx(data, _CRC_INIT)


@dataclass(frozen=True)
class AdcFrame:
    """One sample of every channel, as the board sent it (counters still wrap)."""

    seq: int  #: u16 frame counter
    t_device_us: int  #: u32 board clock (micros())
    counts: tuple[int, ...]  #: one raw ADC count per channel


@dataclass(frozen=True)
class Message:
    """A packet other than a data frame: a command (board side) or a reply (host side)."""

    type: int
    payload: bytes

    @property
    def name(self) -> str:
        return TYPE_NAMES.get(self.type, f"0x{self.type:02X}")


@dataclass(frozen=True)
class InfoPayload:
    protocol_version: int
    firmware_version: str
    channels: int
    resolution_bits: int
    rate_hz: float
    streaming: bool


def encode_packet(type_: int, payload: bytes = b"") -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = bytes((type_, len(payload))) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


def encode_frame(seq: int, t_device_us: int, counts) -> bytes:
    """A DATA packet; ``seq`` and ``t_device_us`` wrap as on the board."""
    counts = [int(c) for c in counts]
    payload = DATA_HEAD.pack(seq % SEQ_MODULO, t_device_us % CLOCK_MODULO)
    payload += struct.pack(f"<{len(counts)}H", *counts)
    return encode_packet(MSG_DATA, payload)


def encode_command(cmd: int, rate_hz: float | None = None) -> bytes:
    """A host -> board command; SET_RATE needs ``rate_hz``."""
    if cmd == CMD_SET_RATE:
        if rate_hz is None:
            raise ValueError("SET_RATE needs rate_hz")
        return encode_packet(cmd, SET_RATE.pack(rate_to_mhz(rate_hz)))
    if cmd not in COMMANDS:
        raise ValueError(f"0x{cmd:02X} is not a command")
    return encode_packet(cmd)


def encode_info(
    firmware_version: str, channels: int, resolution_bits: int, rate_hz: float, streaming: bool
) -> bytes:
    major, minor, patch = (int(p) for p in firmware_version.split("."))
    return encode_packet(
        MSG_INFO,
        INFO.pack(
            PROTOCOL_VERSION,
            major,
            minor,
            patch,
            channels,
            resolution_bits,
            rate_to_mhz(rate_hz),
            int(streaming),
        ),
    )


def encode_ack(cmd: int) -> bytes:
    return encode_packet(MSG_ACK, ACK.pack(cmd))


def encode_nak(cmd: int, error: int) -> bytes:
    return encode_packet(MSG_NAK, NAK.pack(cmd, error))


def rate_to_mhz(rate_hz: float) -> int:
    mhz = round(rate_hz * 1000)
    if not 0 <= mhz < 1 << 32:
        raise ValueError(f"rate {rate_hz} Hz does not fit the protocol")
    return mhz


def parse_info(payload: bytes) -> InfoPayload:
    """INFO payload; a longer payload (a later protocol version) keeps its known prefix."""
    if len(payload) < INFO.size:
        raise ValueError(f"INFO payload of {len(payload)} bytes, expected {INFO.size}")
    proto, major, minor, patch, channels, bits, rate_mhz, streaming = INFO.unpack_from(payload)
    return InfoPayload(
        proto, f"{major}.{minor}.{patch}", channels, bits, rate_mhz / 1000.0, bool(streaming)
    )


class FrameDecoder:
    """Streaming decoder: ``feed(bytes)`` returns the complete data frames found so far.

    Other valid packets (INFO, ACK, NAK, or commands on the board side) are appended to
    :attr:`messages`. Bytes that are not part of a valid packet are skipped, counted in
    :attr:`garbage_bytes`; a packet whose CRC fails is counted in :attr:`crc_errors` and the
    search restarts one byte after its sync; :attr:`resyncs` counts the times a valid packet
    was found again after bytes had been skipped. The outcome does not depend on how the
    stream is split into ``feed`` calls.
    """

    def __init__(
        self,
        max_payload: int = MAX_PAYLOAD,
        max_messages: int = MAX_QUEUED_MESSAGES,
        *,
        any_type: bool = False,
    ) -> None:
        self.max_payload = max_payload
        #: board side: a packet of a type this codec does not know is still a packet, so the
        #: board can refuse it (NAK "unknown command") as the firmware does
        self.any_type = any_type
        #: bounded: when full the oldest message goes (counted in :attr:`messages_dropped`)
        self.messages: deque[Message] = deque(maxlen=max_messages)
        self.messages_dropped = 0
        self.frames = 0
        self.crc_errors = 0
        self.resyncs = 0
        self.garbage_bytes = 0
        self._buf = bytearray()
        self._lost = False  #: bytes were skipped since the last valid packet

    def reset(self) -> None:
        """Forget buffered bytes (after reopening the port); the counters stay."""
        self._buf.clear()
        self._lost = False

    def feed(self, data: bytes) -> list[AdcFrame]:
        buf = self._buf
        buf += data
        n = len(buf)
        pos = 0
        out: list[AdcFrame] = []
        sync0 = SYNC[0]
        while True:
            i = buf.find(SYNC, pos)
            if i < 0:
                # Keep a trailing first sync byte: its partner may come in the next feed.
                keep = n - 1 if n > pos and buf[n - 1] == sync0 else n
                self._skip(keep - pos)
                pos = keep
                break
            if i > pos:
                self._skip(i - pos)
                pos = i
            if n - i < HEADER_SIZE:
                break
            type_ = buf[i + 2]
            length = buf[i + 3]
            if (
                (type_ not in _TYPES and not self.any_type)
                or length > self.max_payload
                or (type_ == MSG_DATA and (length < DATA_HEAD.size or length % 2))
            ):
                self._skip(1)  # a false sync: the real one, if any, comes later
                pos = i + 1
                continue
            end = i + HEADER_SIZE + length + CRC_SIZE
            if n < end:
                break
            crc = buf[end - 2] | (buf[end - 1] << 8)
            if crc16(memoryview(buf)[i + 2 : end - 2]) != crc:
                self.crc_errors += 1
                self._skip(1)
                pos = i + 1
                continue
            if self._lost:
                self.resyncs += 1
                self._lost = False
            start = i + HEADER_SIZE
            if type_ == MSG_DATA:
                seq, t_us = DATA_HEAD.unpack_from(buf, start)
                nch = (length - DATA_HEAD.size) // 2
                counts = struct.unpack_from(f"<{nch}H", buf, start + DATA_HEAD.size)
                out.append(AdcFrame(seq, t_us, counts))
            else:
                if len(self.messages) == self.messages.maxlen:
                    self.messages_dropped += 1
                self.messages.append(Message(type_, bytes(buf[start : start + length])))
            pos = end
        if pos:
            del buf[:pos]
        self.frames += len(out)
        return out

    def _skip(self, n: int) -> None:
        if n > 0:
            self.garbage_bytes += n
            self._lost = True
