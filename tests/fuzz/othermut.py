"""Structure-level mutators of model bundles (zip entries and the saved state), Tekscan
ASCII exports (header fields, comments, frame lines, cells) and the ``.mat`` files that
``haptic import lhf`` reads (variables of other names, shapes, types; compression bombs).

Edits of a bundle's saved state need torch; they run in a forked child (see
``campaign._bundle_state_mutant``), never in the fork server itself.
"""

from __future__ import annotations

import io
import random
import struct
import zipfile
import zlib

import numpy as np

from .h5mut import Mutant
from .hostile_text import hostile_text


# --------------------------------------------------------------------------- bundles (zip)
def _entries(data: bytes) -> list[tuple[zipfile.ZipInfo, bytes]]:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        return [(i, z.read(i)) for i in z.infolist()]


def _rezip(entries) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as z:
        for info, payload in entries:
            z.writestr(info, payload)
    return buf.getvalue()


def z_tensor_byte(data: bytes, rng: random.Random) -> Mutant:
    """One byte XORed inside a tensor entry; the zip rewritten, so its CRC-32 is right."""
    entries = _entries(data)
    tensors = [k for k, (i, p) in enumerate(entries) if "/data/" in i.filename and p]
    k = rng.choice(tensors)
    info, payload = entries[k]
    b = bytearray(payload)
    at = rng.randrange(len(b))
    mask = rng.choice((0x01, 0x80, 0xFF))
    b[at] ^= mask
    entries[k] = (info, bytes(b))
    return Mutant(
        _rezip(entries),
        f"{info.filename}: byte {at} xor {mask:#x}, CRC recomputed",
        touches={"payload"},
    )


def z_raw_entry_byte(data: bytes, rng: random.Random) -> Mutant:
    """One byte XORed inside a stored entry in place: the zip's CRC-32 no longer matches."""
    entries = _entries(data)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        infos = [i for i in z.infolist() if i.file_size > 0]
    info = rng.choice(infos)
    # the local header: 30 bytes, then the name and the extra field
    off = info.header_offset
    name_len, extra_len = struct.unpack("<HH", data[off + 26 : off + 30])
    start = off + 30 + name_len + extra_len
    at = start + rng.randrange(info.compress_size)
    b = bytearray(data)
    b[at] ^= 0x01
    del entries
    return Mutant(
        bytes(b), f"{info.filename}: stored byte {at} xor 0x1 (CRC left)", touches={"payload"}
    )


def z_entries(data: bytes, rng: random.Random) -> Mutant:
    entries = _entries(data)
    pick = rng.randrange(4)
    k = rng.randrange(len(entries))
    name = entries[k][0].filename
    before = entries[k][1]
    if pick == 0:
        del entries[k]
        d = f"entry {name} removed"
    elif pick == 1:
        entries.append(entries[k])
        d = f"entry {name} stored twice"
    elif pick == 2:
        other = rng.randrange(len(entries))
        entries[k] = (entries[k][0], entries[other][1])
        d = f"entry {name} holds {entries[other][0].filename}'s bytes"
    else:
        entries[k] = (entries[k][0], b"")
        d = f"entry {name} emptied"
    # a second copy of an entry changes no entry's bytes
    payload = pick == 0 or (pick != 1 and entries[k][1] != before)
    return Mutant(_rezip(entries), d, touches={"payload"} if payload else set())


ZIP_MUTATORS = ((z_tensor_byte, 3), (z_raw_entry_byte, 2), (z_entries, 2))


def bundle_state_edit(rng: random.Random) -> tuple[str, object, str]:
    """(what to edit, the new value or a hostile string, description) for a state edit
    made in a child: ``classes``, ``preset``, ``haptic_version``, ``train_grasp_ids`` or
    ``tensor`` (one weight changed, the state saved again)."""
    target = rng.choice(("classes", "preset", "haptic_version", "train_grasp_ids", "tensor"))
    if target == "tensor":
        return target, rng.choice((1e-3, 1.0, -7.0)), "one weight changed, bundle saved again"
    if target == "haptic_version" and rng.random() < 0.5:
        return target, "9" * 10_000_000, "haptic_version a 10 MB string"
    h = hostile_text(rng)
    return target, h, f"{target} = {h.describe()}"


# --------------------------------------------------------------------------- Tekscan ASCII
HEADER_NUMERIC = (
    "ROWS",
    "COLS",
    "SECONDS_PER_FRAME",
    "ROW_SPACING",
    "COL_SPACING",
    "SENSEL_AREA",
    "START_FRAME",
    "END_FRAME",
    "NOISE_THRESHOLD",
)
HEADER_TEXT = ("SENSOR_TYPE", "UNITS", "TIME", "FILENAME", "VERSION", "SENSITIVITY")
ODD_NUMBERS = (
    "0",
    "-1",
    "1e308",
    "1e400",
    "nan",
    "inf",
    "abc",
    "2000",
    "0x10",
    "1_000",
    "1" * 1000,
    "9" * 30_000 + "x",
    "1." + "0" * 30_000 + "e",
    "12 34",
)


def _lines(data: bytes) -> list[str]:
    return data.decode("cp1252").split("\r\n")


def _join(lines: list[str]) -> bytes:
    return "\r\n".join(lines).encode("cp1252", "replace")


def _key_line(lines: list[str], key: str) -> int | None:
    for i, ln in enumerate(lines):
        if ln.split(" ", 1)[0] == key:
            return i
    return None


def t_header_number(data: bytes, rng: random.Random) -> Mutant:
    lines = _lines(data)
    key = rng.choice(HEADER_NUMERIC)
    value = rng.choice(ODD_NUMBERS)
    i = _key_line(lines, key)
    unit = " centimeters" if "SPACING" in key else ""
    lines[i] = f"{key} {value}{unit}"
    shown = value if len(value) < 20 else f"{value[:8]}... ({len(value)} chars)"
    return Mutant(_join(lines), f"{key} {shown}{unit}")


def t_header_text(data: bytes, rng: random.Random) -> Mutant:
    lines = _lines(data)
    h = hostile_text(rng)
    where = rng.choice((*HEADER_TEXT, "COMMENTS", "CALIBRATION", "NEWKEY"))
    if where == "COMMENTS":
        i = lines.index("COMMENTS:") + 1
        lines[i] = h.value
    elif where == "CALIBRATION":
        i = _key_line(lines, "CALIBRATION_POINT_1")
        lines[i] = f"CALIBRATION_POINT_1 {h.value}"
    elif where == "NEWKEY":
        lines.insert(3, f"MY_KEY {h.value}")
    else:
        lines[_key_line(lines, where)] = f"{where} {h.value}"
    return Mutant(_join(lines), f"{where}: {h.describe()}", h)


def t_big_grid(data: bytes, rng: random.Random) -> Mutant:
    """``ROWS n COLS n`` with one frame that fits it."""
    n = rng.choice((300, 2000))
    lines = _lines(data)
    head = lines[: lines.index("ASCII_DATA @@") + 2]
    head[_key_line(head, "ROWS")] = f"ROWS {n}"
    head[_key_line(head, "COLS")] = f"COLS {n}"
    head[_key_line(head, "END_FRAME")] = "END_FRAME 1"
    row = ",".join(["0"] * n)
    body = ["Frame 1, 0,, 12/2/2019 6:21:52.34PM,,,Raw Sum=,,0"] + [row] * n + ["", "@@", ""]
    return Mutant(_join(head + body), f"ROWS {n} COLS {n}, one frame")


def t_frame_line(data: bytes, rng: random.Random) -> Mutant:
    lines = _lines(data)
    frames = [i for i, ln in enumerate(lines) if ln.startswith("Frame ")]
    i = rng.choice(frames)
    value = rng.choice(ODD_NUMBERS)
    part = rng.randrange(3)
    fields = lines[i].split(",")
    if part == 0:
        lines[i] = f"Frame {value}," + ",".join(fields[1:])
        d = "frame number"
    elif part == 1:
        fields[1] = " " + value
        lines[i] = ",".join(fields)
        d = "elapsed time"
    else:
        fields[-1] = value
        lines[i] = ",".join(fields)
        d = "Raw Sum"
    shown = value if len(value) < 20 else f"{value[:8]}... ({len(value)} chars)"
    return Mutant(_join(lines), f"line {i + 1}: {d} {shown}")


def t_cell(data: bytes, rng: random.Random) -> Mutant:
    lines = _lines(data)
    rows = [i for i, ln in enumerate(lines) if ln and ln[0] in "B0123456789" and "," in ln]
    i = rng.choice(rows)
    cells = lines[i].split(",")
    c = rng.randrange(len(cells))
    value = rng.choice(ODD_NUMBERS + ("", "B,B", "b", "-0", "+5", "1e5", " 3 "))
    cells[c] = value
    lines[i] = ",".join(cells)
    shown = value if len(value) < 20 else f"{value[:8]}... ({len(value)} chars)"
    return Mutant(_join(lines), f"line {i + 1} cell {c}: {shown!r}")


def t_lines(data: bytes, rng: random.Random) -> Mutant:
    lines = _lines(data)
    i = rng.randrange(len(lines))
    pick = rng.randrange(4)
    if pick == 0:
        del lines[i]
        d = f"line {i + 1} removed"
    elif pick == 1:
        lines.insert(i, lines[i])
        d = f"line {i + 1} doubled"
    elif pick == 2:
        lines = [ln for ln in lines if ln != "@@"]
        d = "end marker @@ removed"
    else:
        j = rng.randrange(len(lines))
        lines[i], lines[j] = lines[j], lines[i]
        d = f"lines {i + 1} and {j + 1} swapped"
    return Mutant(_join(lines), d)


TEKSCAN_MUTATORS = (
    (t_header_number, 3),
    (t_header_text, 3),
    (t_big_grid, 1),
    (t_frame_line, 2),
    (t_cell, 2),
    (t_lines, 2),
)


# --------------------------------------------------------------------------- .mat files
def _savemat_bytes(variables: dict, **kw) -> bytes:
    import scipy.io

    buf = io.BytesIO()
    scipy.io.savemat(buf, variables, **kw)
    return buf.getvalue()


def _mat_bomb(name: str, dims: tuple[int, ...]) -> bytes:
    """A MAT v5 file whose one double array of ``dims`` (zeros) is stored compressed: the
    file is about a thousandth of what it inflates to."""
    nbytes = 8 * int(np.prod(dims))
    flags = struct.pack("<II", 6, 8) + struct.pack("<II", 6, 0)  # miUINT32: mxDOUBLE_CLASS
    dimdata = struct.pack(f"<{len(dims)}i", *dims)
    dimdata += b"\0" * (-len(dimdata) % 8)
    dim_el = struct.pack("<II", 5, 4 * len(dims)) + dimdata
    nm = name.encode()
    name_el = struct.pack("<II", 1, len(nm)) + nm + b"\0" * (-len(nm) % 8)
    real_tag = struct.pack("<II", 9, nbytes)
    body_len = len(flags) + len(dim_el) + len(name_el) + len(real_tag) + nbytes
    head = struct.pack("<II", 14, body_len) + flags + dim_el + name_el + real_tag
    comp = zlib.compressobj(9)
    parts = [comp.compress(head)]
    block = bytes(1 << 20)
    left = nbytes
    while left:
        n = min(left, len(block))
        parts.append(comp.compress(block[:n]))
        left -= n
    parts.append(comp.flush())
    payload = b"".join(parts)
    header = b"MATLAB 5.0 MAT-file, fuzz bomb".ljust(116) + b"\0" * 8 + struct.pack("<H", 0x0100)
    header += b"IM"
    return header + struct.pack("<II", 15, len(payload)) + payload


def mat_variable(rel: str, rng: random.Random) -> Mutant:
    """A new file in place of ``rel`` (a kinesthetic or tactile file of the tree)."""
    tactile = rel.startswith("Tactile")
    var = "frames2" if tactile else "datos2"
    shape = (50, 28, 21) if tactile else (4, 41)
    r = np.random.default_rng(rng.randrange(2**32))
    good = r.random(shape)
    pick = rng.randrange(13)
    if pick == 0:
        v, d = {var + "x": good}, f"variable renamed {var}x"
    elif pick == 1:
        cut = (shape[0] - 1, *shape[1:])
        v, d = {var: r.random(cut)}, f"{var} shape {cut}"
    elif pick == 2:
        v, d = {var: good.reshape(-1)}, f"{var} flattened"
    elif pick == 3:
        v, d = {var: "not numbers"}, f"{var} a string"
    elif pick == 4:
        v, d = {var: good + 1j}, f"{var} complex"
    elif pick == 5:
        v, d = {var: np.full(shape, np.nan)}, f"{var} all NaN"
    elif pick == 6:
        v, d = {var: np.full(shape, np.inf)}, f"{var} all inf"
    elif pick == 7:
        v, d = {var: np.array([good, good], dtype=object)}, f"{var} a cell array"
    elif pick == 8:
        v, d = {var: {"a": good}}, f"{var} a struct"
    elif pick == 9:
        v, d = {var: (good * 255).astype(np.int8)}, f"{var} int8"
    elif pick == 10:
        v, d = {var: -good * 1000}, f"{var} negative"
    elif pick == 11:
        h = hostile_text(rng)
        v, d = {var: good, h.token: h.value[:1000]}, f"extra variable holding {h.describe()}"
    else:
        k = rng.choice((10, 1000, 5000))  # 5000: over 1 GB inflated
        dims = (50, 28, 21 * k) if tactile else (4, 41 * k * 150)
        return Mutant(_mat_bomb(var, dims), f"{var} {dims} zeros, compressed (bomb)")
    return Mutant(_savemat_bytes(v, do_compression=rng.random() < 0.5), d)
