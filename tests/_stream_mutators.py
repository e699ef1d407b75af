"""Seeded byte-stream mutations for the device fuzz tests (tests/test_device_stream_fuzz.py).

Each mutator takes the valid bytes and a ``random.Random`` and returns new bytes; the same
seed gives the same mutant, so a failing case is reproduced from its seed alone. The
device-specific mutations (re-encoded packets with a valid checksum) live beside the
harness of each device; these are the blind ones any stream can get.
"""

from __future__ import annotations

import random
from collections.abc import Callable


def flip_bits(data: bytes, rng: random.Random, n_max: int = 3) -> bytes:
    """1..n_max bits flipped at random positions (distinct bits, so none cancels out)."""
    if not data:
        return data
    out = bytearray(data)
    bits = rng.sample(range(8 * len(out)), min(rng.randint(1, n_max), 8 * len(out)))
    for bit in bits:
        out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def truncate(data: bytes, rng: random.Random) -> bytes:
    """A strict prefix: a message cut off by a crash or a pulled cable."""
    return data[: rng.randrange(len(data))] if data else data


def garbage(rng: random.Random, n_max: int = 48) -> bytes:
    return rng.randbytes(rng.randint(1, n_max))


def prefix_garbage(data: bytes, rng: random.Random) -> bytes:
    return garbage(rng) + data


def suffix_garbage(data: bytes, rng: random.Random) -> bytes:
    return data + garbage(rng)


def insert_garbage(data: bytes, rng: random.Random) -> bytes:
    i = rng.randint(0, len(data))
    return data[:i] + garbage(rng) + data[i:]


def delete_span(data: bytes, rng: random.Random) -> bytes:
    if not data:
        return data
    i = rng.randrange(len(data))
    return data[:i] + data[i + rng.randint(1, 16) :]


def duplicate_span(data: bytes, rng: random.Random) -> bytes:
    """A span of the stream repeated where it ends (a retransmitted chunk)."""
    if not data:
        return data
    i = rng.randrange(len(data))
    j = min(len(data), i + rng.randint(1, 64))
    return data[:j] + data[i:j] + data[j:]


def zero_block(data: bytes, rng: random.Random) -> bytes:
    if not data:
        return data
    i = rng.randrange(len(data))
    n = rng.randint(1, 32)
    return data[:i] + bytes(min(n, len(data) - i)) + data[i + n :]


def set_byte(data: bytes, rng: random.Random) -> bytes:
    """One byte replaced by an edge value (0x00, 0xFF, the sync bytes of either protocol)."""
    if not data:
        return data
    out = bytearray(data)
    out[rng.randrange(len(out))] = rng.choice((0x00, 0xFF, 0xFD, 0xA5, 0x5A, 0x54, 0x4B, 0x80))
    return bytes(out)


BLIND: dict[str, Callable[[bytes, random.Random], bytes]] = {
    "flip_bits": flip_bits,
    "truncate": truncate,
    "prefix_garbage": prefix_garbage,
    "suffix_garbage": suffix_garbage,
    "insert_garbage": insert_garbage,
    "delete_span": delete_span,
    "duplicate_span": duplicate_span,
    "zero_block": zero_block,
    "set_byte": set_byte,
}


#: mutations of the packet order: an earlier packet sent again later (a replayed buffer),
#: two packets swapped
REORDER = ("replay_packet", "swap_packets")


def mutate_stream(packets: list[bytes], plan: list[tuple[int, str, int]]) -> bytes:
    """The packets joined, with ``(packet index, mutator name, seed)`` applied to each named
    packet (an index past the end is the stream's tail: garbage appended)."""
    out = list(packets)
    for index, name, seed in plan:
        rng = random.Random(seed)
        if index >= len(out):
            out.append(garbage(rng))
        elif name == "replay_packet":
            out.insert(rng.randint(index + 1, len(out)), out[index])
        elif name == "swap_packets":
            j = rng.randrange(len(out))
            out[index], out[j] = out[j], out[index]
        else:
            out[index] = BLIND[name](out[index], rng)
    return b"".join(out)


def chunked(data: bytes, rng: random.Random, max_chunk: int = 97) -> list[bytes]:
    """The stream cut at random points, as reads of a port return it."""
    out, i = [], 0
    while i < len(data):
        n = rng.randint(1, max_chunk)
        out.append(data[i : i + n])
        i += n
    return out
