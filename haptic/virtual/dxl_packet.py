"""Dynamixel Protocol 2.0 packets: CRC-16, byte stuffing, encoding and a streaming parser.

Wire format (ROBOTIS e-manual, "Protocol 2.0")::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM... | CRC_L CRC_H      (instruction)
    FF FF FD 00 | ID | LEN_L LEN_H | 55   | ERR | PARAM... | CRC_L CRC_H (status)

LEN counts INST, the (stuffed) parameters and the CRC. Wherever ``FF FF FD`` would appear
after the header, an extra ``FD`` is inserted ("byte stuffing"); the CRC (polynomial 0x8005,
initial value 0, not reflected) is computed over the stuffed packet from the header on.

:class:`PacketParser` takes bytes in arbitrary chunks and gives back whole packets. On
garbage it never raises anything but :class:`PacketError`, and every call makes progress,
so a caller can catch the error and go on reading.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC
INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
#: the longest LEN accepted; longer ones are taken for noise (the SDK's own buffers are 1 KiB)
MAX_LENGTH = 1024


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0), as the e-manual's ``update_crc``."""
    table = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) ^ table[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in the part after LEN."""
    if b"\xff\xff\xfd" not in body:
        return bytes(body)
    out = bytearray()
    for i, b in enumerate(body):
        out.append(b)
        if b == 0xFD and i >= 2 and body[i - 1] == 0xFF and body[i - 2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Undo :func:`stuff`: drop the ``FD`` that follows every ``FF FF FD``."""
    if b"\xff\xff\xfd\xfd" not in body:
        return bytes(body)
    out = bytearray()
    i = 0
    n = len(body)
    while i < n:
        b = body[i]
        out.append(b)
        if (
            b == 0xFD
            and len(out) >= 3
            and out[-2] == 0xFF
            and out[-3] == 0xFF
            and i + 1 < n
            and body[i + 1] == 0xFD
        ):
            i += 1
        i += 1
    return bytes(out)


def encode(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A whole packet: header, id, length, instruction, stuffed params, CRC."""
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([servo_id & 0xFF, length & 0xFF, length >> 8])
    pkt = head + body
    crc = crc16(pkt)
    return pkt + bytes([crc & 0xFF, crc >> 8])


def encode_instruction(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    return encode(servo_id, instruction, params)


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    return encode(servo_id, INST_STATUS, bytes([error & 0xFF]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    servo_id: int
    instruction: int
    params: bytes  #: unstuffed; for a status packet, what follows the error byte

    error: int | None = None  #: the status packet's error byte, None for an instruction

    @property
    def is_status(self) -> bool:
        return self.instruction == INST_STATUS


class PacketError(ValueError):
    """A packet arrived whole but is unusable (bad CRC, impossible length).

    ``servo_id`` is the id in its header (a servo answers a CRC error only when it is the
    addressee); ``reason`` is "crc" or "length". The bad bytes are already consumed.
    """

    def __init__(self, message: str, *, servo_id: int | None, reason: str) -> None:
        super().__init__(message)
        self.servo_id = servo_id
        self.reason = reason


class PacketParser:
    """Reassembles packets from a byte stream.

    ``feed(data)`` stores bytes; ``next_packet()`` returns the next whole packet, None while
    one is incomplete, or raises :class:`PacketError` for a bad one (then carries on from
    the byte after it). Bytes before a header are skipped, as a servo does.
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> None:
        self._buf += data

    @property
    def pending(self) -> int:
        """Bytes held: a packet in progress, or noise not yet discarded."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget a partial packet (a servo does after an inter-byte timeout)."""
        self._buf.clear()

    def packets(self) -> list[Packet]:
        """Every whole good packet now available; bad ones are dropped silently."""
        out = []
        while True:
            try:
                p = self.next_packet()
            except PacketError:
                continue
            if p is None:
                return out
            out.append(p)

    def next_packet(self) -> Packet | None:
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a possible header prefix at the end for the next feed
                keep = 0
                for k in (3, 2, 1):
                    if len(buf) >= k and bytes(buf[-k:]) == HEADER[:k]:
                        keep = k
                        break
                del buf[: len(buf) - keep]
                return None
            if start:
                del buf[:start]
            if len(buf) < 7:
                return None
            servo_id = buf[4]
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > MAX_LENGTH:
                del buf[:1]  # not a real header: resynchronise on the next one
                raise PacketError(
                    f"impossible packet length {length}", servo_id=servo_id, reason="length"
                )
            total = 7 + length
            if len(buf) < total:
                return None
            raw = bytes(buf[:total])
            del buf[:total]
            crc = raw[-2] | (raw[-1] << 8)
            if crc16(raw[:-2]) != crc:
                raise PacketError(
                    f"CRC mismatch in a packet for id {servo_id}", servo_id=servo_id, reason="crc"
                )
            body = unstuff(raw[7:-2])
            instruction = body[0]
            if instruction == INST_STATUS:
                if len(body) < 2:
                    raise PacketError(
                        "status packet without an error byte", servo_id=servo_id, reason="length"
                    )
                return Packet(servo_id, instruction, body[2:], error=body[1])
            return Packet(servo_id, instruction, body[1:])
