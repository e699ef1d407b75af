"""Byte-level mutators: each takes the good file's bytes and a seeded ``random.Random`` and
returns ``(mutant bytes, description)``. The description alone, with the seed file, says
what was done (offsets, lengths, values), so a finding can be read without a hex editor."""

from __future__ import annotations

import random

#: where HDF5 keeps the sizes and addresses a reader trusts: the superblock and the
#: signatures of its global heap, local heap, B-tree, symbol table and object header blocks
HDF5_SIGNATURES = (b"\x89HDF", b"GCOL", b"HEAP", b"TREE", b"SNOD", b"OHDR", b"OCHK", b"FRHP")
#: a zip's local and central headers and its end record (model bundles are torch zips)
ZIP_SIGNATURES = (b"PK\x03\x04", b"PK\x01\x02", b"PK\x05\x06", b"PK\x06\x06")
#: values that sit on the edge of a field's range
INTERESTING = (0, 1, 2, 0x7F, 0x80, 0xFF, 0x7FFF, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF, 2**40, 2**63 - 1)
BLOCK = 4096


def bit_flips(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    b = bytearray(data)
    n = rng.choice((1, 2, 8, 100))
    where = sorted(rng.randrange(len(b)) for _ in range(n))
    for i in where:
        b[i] ^= 1 << rng.randrange(8)
    return bytes(b), f"{n} bit flips at {where[:4]}{'...' if n > 4 else ''}"


def byte_run(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    b = bytearray(data)
    n = rng.choice((1, 4, 16, 64, 512))
    at = rng.randrange(len(b))
    value = rng.choice((0x00, 0xFF, 0x41, rng.randrange(256)))
    b[at : at + n] = bytes([value]) * len(b[at : at + n])
    return bytes(b), f"{n} bytes of {value:#04x} at {at}"


def zero_block(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    b = bytearray(data)
    k = rng.randrange(max(1, (len(b) + BLOCK - 1) // BLOCK))
    b[k * BLOCK : (k + 1) * BLOCK] = bytes(len(b[k * BLOCK : (k + 1) * BLOCK]))
    return bytes(b), f"4 KiB block {k} zeroed (bytes {k * BLOCK}..{(k + 1) * BLOCK})"


def truncate(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    at = rng.choice((0, 1, 8, rng.randrange(len(data)), len(data) - 1, len(data) // 2))
    return data[:at], f"truncated to {at} of {len(data)} bytes"


def splice(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    n = rng.choice((8, 64, 512, 4096))
    a, at = rng.randrange(len(data)), rng.randrange(len(data))
    chunk = data[a : a + n]
    if rng.random() < 0.5:
        out = data[:at] + chunk + data[at:]
        return out, f"{len(chunk)} bytes from {a} inserted at {at}"
    b = bytearray(data)
    b[at : at + len(chunk)] = chunk[: len(b) - at]
    return bytes(b), f"{len(chunk)} bytes from {a} copied over {at}"


def _signature_offsets(data: bytes, sigs: tuple[bytes, ...]) -> list[tuple[bytes, int]]:
    out = []
    for sig in sigs:
        i = data.find(sig)
        while i != -1 and len(out) < 4096:
            out.append((sig, i))
            i = data.find(sig, i + 1)
    return out


def interesting_int(data: bytes, rng: random.Random, sigs=HDF5_SIGNATURES) -> tuple[bytes, str]:
    """An edge value written little-endian into the fields after a structure's signature."""
    hits = _signature_offsets(data, sigs)
    if not hits:
        return bit_flips(data, rng)
    sig, i = rng.choice(hits)
    width = rng.choice((1, 2, 4, 8))
    value = rng.choice(INTERESTING) & ((1 << (8 * width)) - 1)
    off = i + rng.randrange(4, 48)
    b = bytearray(data)
    b[off : off + width] = value.to_bytes(width, "little")[: max(0, len(b) - off)]
    return bytes(b), f"{value:#x} ({width} bytes) at {off} ({sig!r}+{off - i})"


def interesting_int_zip(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    return interesting_int(data, rng, ZIP_SIGNATURES)


GENERIC = (bit_flips, byte_run, zero_block, truncate, splice)


def mutate_bytes(data: bytes, rng: random.Random, *, kind: str) -> tuple[bytes, str]:
    """One byte-level mutation fitting the container (``kind``: hdf5, zip, text or mat)."""
    pool = list(GENERIC)
    if kind == "hdf5":
        pool += [interesting_int] * 3
    elif kind == "zip":
        pool += [interesting_int_zip] * 2
    elif kind == "mat":
        pool += [_mat_tag_int] * 2
    fn = rng.choice(pool)
    out, what = fn(data, rng)
    return out, f"{fn.__name__}: {what}"


def _mat_tag_int(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """An edge value in the first data element's tag, array flags, dimensions or name
    (a MAT v5 file: a 128-byte header, then 8-byte-aligned tagged elements)."""
    if len(data) < 136:
        return bit_flips(data, rng)
    off = 128 + 4 * rng.randrange(12)
    width = 4
    value = rng.choice(INTERESTING) & 0xFFFFFFFF
    b = bytearray(data)
    b[off : off + width] = value.to_bytes(width, "little")
    return bytes(b), f"{value:#x} at {off} (MAT element header)"
