"""The Tekscan bridge's wire protocol: its messages, their encoder and a streaming decoder.

Both ends use it: the Linux client (:mod:`.tekscan_bridge`) and the reference bridge
(``firmware_notes/tekscan_bridge/bridge_windows.py``), so both encode the same bytes;
``firmware_notes/tekscan_bridge.md`` documents them byte by byte. No I/O here.

Every message, both directions, little-endian::

    magic "TK" | version u8 | type u8 | length u32 | seq u32 | t_us u64 | payload | crc32 u32

``length`` counts the payload only; the CRC-32 (zlib/IEEE) covers everything before it.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC = b"TK"
PROTOCOL_VERSION = 1
HEADER = struct.Struct("<2sBBIIQ")  #: magic, version, type, payload length, seq, t_us
CRC = struct.Struct("<I")
HEADER_SIZE, CRC_SIZE = HEADER.size, CRC.size  # 20, 4

MSG_HELLO = 1  #: bridge -> client, on connect: what the sensor is
MSG_FRAME = 2  #: bridge -> client: one tactile image
MSG_START = 3  #: client -> bridge: start streaming frames
MSG_STOP = 4  #: client -> bridge: stop streaming
MSG_ERROR = 5  #: bridge -> client: UTF-8 text, the bridge cannot serve frames
MSG_BUSY = 6  #: bridge -> client, instead of HELLO: UTF-8 text, who holds the sensor
MSG_CLIENT = 7  #: client -> bridge, after HELLO: UTF-8 text, who this client is
TYPE_NAMES = {
    MSG_HELLO: "HELLO",
    MSG_FRAME: "FRAME",
    MSG_START: "START",
    MSG_STOP: "STOP",
    MSG_ERROR: "ERROR",
    MSG_BUSY: "BUSY",
    MSG_CLIENT: "CLIENT",
}

HELLO_HEAD = struct.Struct("<HHf")  #: rows, cols, frame rate (Hz); then two u8-length UTF-8 strings
FRAME_HEAD = struct.Struct("<HH")  #: rows, cols; then rows*cols uint8 cells, row-major
MAX_SIDE = 1024
#: the longest payload of each type; a longer length field is a false magic, not a message
MAX_PAYLOAD = {
    MSG_HELLO: HELLO_HEAD.size + 2 * 256,
    MSG_FRAME: FRAME_HEAD.size + MAX_SIDE * MAX_SIDE,
    MSG_START: 0,
    MSG_STOP: 0,
    MSG_ERROR: 4096,
    MSG_BUSY: 4096,
    MSG_CLIENT: 255,
}
SEQ_MODULO = 1 << 32


# -- codec ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class BridgeHello:
    rows: int
    cols: int
    frame_rate_hz: float
    sensor_type: str
    bridge_version: str


@dataclass(frozen=True)
class Message:
    type: int
    seq: int
    t_us: int
    payload: bytes


def encode_message(msg_type: int, payload: bytes = b"", *, seq: int = 0, t_us: int = 0) -> bytes:
    head = HEADER.pack(MAGIC, PROTOCOL_VERSION, msg_type, len(payload), seq % SEQ_MODULO, t_us)
    body = head + payload
    return body + CRC.pack(zlib.crc32(body))


def _short_str(text: str) -> bytes:
    b = text.encode("utf-8")[:255]
    return bytes([len(b)]) + b


def encode_hello(hello: BridgeHello, *, t_us: int = 0) -> bytes:
    payload = (
        HELLO_HEAD.pack(hello.rows, hello.cols, hello.frame_rate_hz)
        + _short_str(hello.sensor_type)
        + _short_str(hello.bridge_version)
    )
    return encode_message(MSG_HELLO, payload, t_us=t_us)


def encode_frame(seq: int, t_us: int, cells) -> bytes:
    """A FRAME from (rows, cols) uint8 cells (a numpy array, or any 2-D sequence of 0..255)."""
    a = np.asarray(cells)
    if a.ndim != 2 or not (0 < a.shape[0] <= MAX_SIDE and 0 < a.shape[1] <= MAX_SIDE):
        raise ValueError(f"cells must be (rows, cols) with 1..{MAX_SIDE} each, got shape {a.shape}")
    if a.dtype != np.uint8:
        if a.size and (a.min() < 0 or a.max() > 255):
            raise ValueError("cells must be 0..255")
        a = a.astype(np.uint8)
    payload = FRAME_HEAD.pack(a.shape[0], a.shape[1]) + np.ascontiguousarray(a).tobytes()
    return encode_message(MSG_FRAME, payload, seq=seq, t_us=t_us)


def encode_start() -> bytes:
    return encode_message(MSG_START)


def encode_stop() -> bytes:
    return encode_message(MSG_STOP)


def encode_error(text: str, *, t_us: int = 0) -> bytes:
    return encode_message(MSG_ERROR, text.encode("utf-8")[: MAX_PAYLOAD[MSG_ERROR]], t_us=t_us)


def encode_busy(text: str, *, t_us: int = 0) -> bytes:
    return encode_message(MSG_BUSY, text.encode("utf-8")[: MAX_PAYLOAD[MSG_BUSY]], t_us=t_us)


def encode_client(text: str) -> bytes:
    return encode_message(MSG_CLIENT, text.encode("utf-8")[: MAX_PAYLOAD[MSG_CLIENT]])


def parse_hello(payload: bytes) -> BridgeHello:
    """ValueError when the payload is not a HELLO."""
    rows, cols, rate = HELLO_HEAD.unpack_from(payload)
    i = HELLO_HEAD.size
    strings = []
    for _ in range(2):
        n = payload[i]
        strings.append(payload[i + 1 : i + 1 + n].decode("utf-8", errors="replace"))
        if len(payload) < i + 1 + n:
            raise ValueError("HELLO string runs past the payload")
        i += 1 + n
    if i != len(payload) or not (0 < rows <= MAX_SIDE and 0 < cols <= MAX_SIDE) or not rate >= 0:
        raise ValueError("HELLO fields out of range")
    return BridgeHello(rows, cols, float(rate), strings[0], strings[1])


def parse_frame(payload: bytes) -> np.ndarray:
    """(rows, cols) uint8 cells; ValueError when the payload is not a FRAME."""
    rows, cols = FRAME_HEAD.unpack_from(payload)
    if len(payload) != FRAME_HEAD.size + rows * cols or rows == 0 or cols == 0:
        raise ValueError("FRAME length does not match rows x cols")
    return np.frombuffer(payload, dtype=np.uint8, offset=FRAME_HEAD.size).reshape(rows, cols)


class BridgeDecoder:
    """Turns a byte stream into :class:`Message` s; never raises on any input.

    Bytes that are not a message (a false magic, a CRC failure, a length out of range) are
    skipped one at a time until the next magic, and counted: ``corrupt`` messages (a CRC or
    layout failure after a plausible header) and ``garbage_bytes`` (everything skipped).
    ``frame_payload`` (set once the HELLO is known) tightens the length check of FRAMEs, so
    a corrupted length field is caught at once instead of waiting for bytes that never come.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.corrupt = 0
        self.garbage_bytes = 0
        self.wrong_version: int | None = None  #: a well-formed message of another protocol version
        self.frame_payload: int | None = None

    def feed(self, data: bytes) -> list[Message]:
        buf = self._buf
        buf += data
        out: list[Message] = []
        while True:
            start = buf.find(MAGIC)
            if start < 0:
                keep = 1 if buf.endswith(MAGIC[:1]) else 0
                self.garbage_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                return out
            if start:
                self.garbage_bytes += start
                del buf[:start]
            if len(buf) < HEADER_SIZE:
                return out
            _, version, mtype, length, seq, t_us = HEADER.unpack_from(buf)
            limit = MAX_PAYLOAD.get(mtype, 4096 if version != PROTOCOL_VERSION else -1)
            if (
                mtype == MSG_FRAME
                and self.frame_payload is not None
                and version == PROTOCOL_VERSION
            ):
                limit = self.frame_payload if length == self.frame_payload else -1
            if length > limit:
                self._skip(buf)
                continue
            end = HEADER_SIZE + length
            if len(buf) < end + CRC_SIZE:
                return out
            (crc,) = CRC.unpack_from(buf, end)
            if zlib.crc32(memoryview(buf)[:end]) != crc:
                self._skip(buf)
                continue
            payload = bytes(buf[HEADER_SIZE:end])
            if version != PROTOCOL_VERSION:
                self.wrong_version = version
                del buf[: end + CRC_SIZE]
                continue
            del buf[: end + CRC_SIZE]
            out.append(Message(mtype, seq, t_us, payload))

    def _skip(self, buf: bytearray) -> None:
        self.corrupt += 1
        self.garbage_bytes += 1
        del buf[:1]
