"""What a MATLAB .mat file declares, read before any variable's data is decompressed.

A compressed (v7) .mat file inflates each variable from its own zlib stream, and zlib
inflates up to ~1000:1: a 1 MB file can hold a 1 GB variable. ``scipy.io.loadmat`` inflates
the variable it is asked for whole, and even ``scipy.io.whosmat`` inflates 128 KB blocks of
input at once (up to ~128 MB each). So this module walks the file's top-level elements
itself, inflates at most :data:`HEAD_BYTES` of each to read its name, class and dimensions,
and inflates the wanted variable in bounded steps, counting and discarding, until it is
known to fit ``max_bytes``. Only then does the importer hand the file to scipy.

Format: MATLAB's "MAT-File Format" (level 5): a 128-byte header whose last two bytes are
``IM`` (little-endian) or ``MI``, then tagged elements; a variable is a ``miMATRIX``
element, or a ``miCOMPRESSED`` element holding one zlib-compressed ``miMATRIX``. A v7.3
file is HDF5 with a 512-byte header; v4 files have no header and are never compressed.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

#: the largest .mat file read (the published grasps are ~31 KB; a 16 MB file is no grasp)
MAX_MAT_FILE_BYTES = 16 * 2**20
#: bytes inflated from each element to read its header (name, class, dimensions)
HEAD_BYTES = 4096
#: bytes inflated per step, then discarded, while sizing the wanted variable
_STEP_BYTES = 64 * 2**10
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"

MI_INT8, MI_INT32, MI_UINT32, MI_MATRIX, MI_COMPRESSED = 1, 5, 6, 14, 15
#: mxClass codes of the array-flags subelement
MX_CLASSES = {
    1: "cell",
    2: "struct",
    3: "object",
    4: "char",
    5: "sparse",
    6: "double",
    7: "single",
    8: "int8",
    9: "uint8",
    10: "int16",
    11: "uint16",
    12: "int32",
    13: "uint32",
    14: "int64",
    15: "uint64",
}

NUMERIC_CLASSES = frozenset(MX_CLASSES[k] for k in range(6, 16))


@dataclass(frozen=True)
class Declared:
    name: str
    shape: tuple[int, ...]
    mclass: str  #: MATLAB's class: double, single, char, cell, ...
    #: bytes the variable's element holds once inflated, counted up to ``max_bytes`` + 1
    inflated_bytes: int


class MatError(ValueError):
    """The file is not a .mat file this module can walk (the reason is the message)."""


def mat_version(head: bytes) -> str:
    if len(head) >= 520 and head[512:520] == _HDF5_MAGIC:
        return "7.3"
    if len(head) >= 128 and head[126:128] in (b"IM", b"MI"):
        return "5"
    return "4"


def declared_variable(path: Path, var: str, max_bytes: int) -> Declared | None:
    """``var`` as a level 5 file declares it (None when absent), having inflated at most
    ``HEAD_BYTES`` of every other variable and ``max_bytes`` + a step of ``var``."""
    with open(path, "rb") as fh:
        head = fh.read(128)
        if len(head) < 128 or head[126:128] not in (b"IM", b"MI"):
            raise MatError("not a level 5 .mat file")
        end = "<" if head[126:128] == b"IM" else ">"
        size = fh.seek(0, 2)
        pos = 128
        while pos + 8 <= size:
            fh.seek(pos)
            mdtype, nbytes = struct.unpack(end + "II", fh.read(8))
            if pos + 8 + nbytes > size:
                raise MatError(f"an element at byte {pos} runs past the end of the file")
            if mdtype == MI_COMPRESSED:
                found = _compressed(fh, nbytes, end, var, max_bytes)
            elif mdtype == MI_MATRIX:
                body = fh.read(min(nbytes, HEAD_BYTES))
                found = _matrix(struct.pack(end + "II", mdtype, nbytes) + body, end, 8 + nbytes)
            else:
                found = None
            if found is not None and found.name == var:
                return found
            pos += 8 + nbytes
    return None


def _compressed(fh, nbytes: int, end: str, var: str, max_bytes: int) -> Declared | None:
    d = zlib.decompressobj()
    head, total, left = b"", 0, nbytes
    found: Declared | None = None
    while True:
        if d.unconsumed_tail:
            chunk = d.decompress(d.unconsumed_tail, _STEP_BYTES)
        elif left > 0 and not d.eof:
            data = fh.read(min(left, _STEP_BYTES))
            left -= len(data)
            try:
                chunk = d.decompress(data, _STEP_BYTES)
            except zlib.error as exc:
                raise MatError(f"a compressed variable is damaged ({exc})") from None
        else:
            break
        total += len(chunk)
        if found is None:
            head += chunk[: HEAD_BYTES - len(head)]
            if len(head) >= HEAD_BYTES or d.eof or (left == 0 and not d.unconsumed_tail):
                found = _matrix(head, end, None)
                if found is None or found.name != var:
                    return found  # another variable: its data is never inflated
        if total > max_bytes:
            break
    if found is None:
        found = _matrix(head, end, None)
    if found is None:
        return None
    return Declared(found.name, found.shape, found.mclass, total)


def _elements(buf: bytes, pos: int, end: str):
    """(mdtype, data, next position) of the subelement at ``pos``, small format included."""
    if pos + 8 > len(buf):
        raise MatError("a variable's header is cut short")
    first, second = struct.unpack(end + "II", buf[pos : pos + 8])
    if first >> 16:  # small data element: type and size in one word, data in the next
        n = first >> 16
        return first & 0xFFFF, buf[pos + 4 : pos + 4 + min(n, 4)], pos + 8
    data = buf[pos + 8 : pos + 8 + second]
    if len(data) < second:
        raise MatError("a variable's header is cut short")
    return first, data, pos + 8 + (second + 7) // 8 * 8


def _matrix(buf: bytes, end: str, inflated: int | None) -> Declared | None:
    """Name, class and dimensions from the start of a ``miMATRIX`` element."""
    if len(buf) < 8:
        return None
    mdtype, nbytes = struct.unpack(end + "II", buf[:8])
    if mdtype != MI_MATRIX:
        raise MatError(f"a compressed element holds type {mdtype}, not a variable")
    if nbytes == 0:
        return None
    t, flags, pos = _elements(buf, 8, end)
    if t != MI_UINT32 or len(flags) < 4:
        raise MatError("a variable has no array flags")
    mclass = MX_CLASSES.get(struct.unpack(end + "I", flags[:4])[0] & 0xFF, "unknown")
    t, dims, pos = _elements(buf, pos, end)
    if t != MI_INT32 or len(dims) % 4:
        raise MatError("a variable has no dimensions")
    shape = struct.unpack(end + f"{len(dims) // 4}i", dims)
    t, name, pos = _elements(buf, pos, end)
    if t != MI_INT8:
        raise MatError("a variable has no name")
    total = inflated if inflated is not None else 8 + nbytes
    return Declared(name.decode("latin-1"), tuple(shape), mclass, total)
