"""Protocol 2.0 group instructions as the servo side parses and answers them.

BULK READ (0x92) and FAST BULK READ (0x9A) carry ``[ID, ADDR_L, ADDR_H, LEN_L, LEN_H]`` per
servo; BULK WRITE (0x93) ``[ID, ADDR_L, ADDR_H, LEN_L, LEN_H, DATA...]``; FAST SYNC READ
(0x8A) is SYNC READ's ``[ADDR_L, ADDR_H, LEN_L, LEN_H, ID...]``. A BULK READ is answered by
one ordinary status packet per servo, in the order of the request; the two FAST reads by
ONE status packet with ID 0xFE in which every servo in turn appends
``[ERR, ID, DATA..., CRC_L, CRC_H]``, the last one's CRC being the packet's own (e-manual,
"Fast Sync Read"). Each servo's CRC runs over the packet from its header to that servo's
data, as the chain of servos computes it on the wire. The fast packet is not byte-stuffed:
the SDK reads it without unstuffing.
"""

from __future__ import annotations

from collections.abc import Iterator

from .dxl_packet import BROADCAST_ID, HEADER, INST_STATUS, crc16

INST_FAST_BULK_READ = 0x9A


def bulk_read_items(params: bytes) -> Iterator[tuple[int, int, int]]:
    """(id, address, length) per 5-byte entry; a malformed tail is ignored, as by a servo."""
    for i in range(0, len(params) - len(params) % 5, 5):
        p = params[i : i + 5]
        yield p[0], p[1] | p[2] << 8, p[3] | p[4] << 8


def bulk_write_items(params: bytes) -> Iterator[tuple[int, int, bytes]]:
    """(id, address, data) per entry; stops at the first entry that runs past the packet."""
    i = 0
    while i + 5 <= len(params):
        sid, addr, length = (
            params[i],
            params[i + 1] | params[i + 2] << 8,
            params[i + 3] | params[i + 4] << 8,
        )
        data = params[i + 5 : i + 5 + length]
        if length == 0 or len(data) < length:
            return
        yield sid, addr, bytes(data)
        i += 5 + length


def fast_reply(blocks: list[tuple[int, int, bytes]]) -> bytes:
    """The one status packet of a FAST read: ``blocks`` is (id, error, data) per servo."""
    body_len = sum(len(d) + 4 for _, _, d in blocks)  # ERR ID DATA CRC per servo
    length = 1 + body_len  # INST + blocks (the last CRC is the packet's)
    out = bytearray(HEADER + bytes([BROADCAST_ID, length & 0xFF, length >> 8, INST_STATUS]))
    for sid, err, data in blocks:
        out += bytes([err & 0xFF, sid]) + data
        crc = crc16(out)
        out += bytes([crc & 0xFF, crc >> 8])
    return bytes(out)
