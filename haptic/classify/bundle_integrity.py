"""The integrity seal of a model bundle: SHA-256 digests checked before torch.load sees it.

``torch.save`` writes a zip archive whose entries are the pickled index (``data.pkl``) and
one raw entry per tensor storage; nothing in it is checked on load, so a flipped byte in a
weight changes the predictions silently. A sealed bundle adds two things:

* an entry ``<folder>/haptic_integrity.json`` (the folder torch's entries live in) listing,
  for every other entry, its name, size and SHA-256; a damaged entry is named;
* the zip comment ``haptic-bundle-sha256:<hex>``: the SHA-256 of every byte of the file
  before that hex (local headers, padding, the record, the central directory and the end
  record), so a changed byte anywhere is refused, including bytes no entry holds.

:func:`verify` checks, in order, each entry's zip CRC-32 and SHA-256 against the record,
then the whole file against the comment, and raises a one-line :class:`ModelError` naming
the bundle and what does not match. It guards against damage (a bad disk, a truncated copy,
a bit flip), not against someone who edits the file on purpose: they can recompute both.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
import zlib
from pathlib import Path

from ..errors import ModelError

RECORD_NAME = "haptic_integrity.json"
RECORD_FORMAT = "haptic-bundle-integrity"
RECORD_VERSION = 1
COMMENT_PREFIX = b"haptic-bundle-sha256:"
_HEX_CHARS = 64
#: the record of a bundle at the entry limit is ~1.3 MB; a larger one is not ours
_MAX_RECORD_BYTES = 4 * 2**20
_CHUNK_BYTES = 2**20
#: what zipfile raises on a damaged archive
ZIP_ERRORS = (
    zipfile.BadZipFile,
    zipfile.LargeZipFile,
    OSError,
    EOFError,
    ValueError,
    RuntimeError,
    NotImplementedError,
    zlib.error,
)

RESAVE_HINT = (
    "if you trust the file, re-save it with 'haptic model resave {p} -o NEW.pt', or retrain"
)
DAMAGED_HINT = "restore it from a copy, or retrain it with 'haptic train'"


def _folder(names: list[str]) -> str:
    """The folder torch put its entries in (``archive/``), from its data.pkl entry."""
    pkl = next((n for n in names if n == "data.pkl" or n.endswith("/data.pkl")), "data.pkl")
    return pkl[: -len("data.pkl")]


def seal(torch_bytes: bytes) -> bytes:
    """A ``torch.save`` archive with the record entry and the whole-file digest added."""
    buf = io.BytesIO(torch_bytes)
    with zipfile.ZipFile(buf) as z:
        infos = z.infolist()
        entries = [
            {
                "name": i.filename,
                "size": i.file_size,
                "sha256": hashlib.sha256(z.read(i)).hexdigest(),
            }
            for i in infos
        ]
        folder = _folder([i.filename for i in infos])
    record = json.dumps(
        {
            "format": RECORD_FORMAT,
            "version": RECORD_VERSION,
            "algorithm": "sha256",
            "entries": entries,
        },
        indent=0,
        sort_keys=True,
    ).encode("ascii")
    with zipfile.ZipFile(buf, "a") as z:
        # a fixed date keeps two saves of the same bundle byte-identical
        z.writestr(zipfile.ZipInfo(folder + RECORD_NAME, (1980, 1, 1, 0, 0, 0)), record)
        z.comment = COMMENT_PREFIX + b"0" * _HEX_CHARS
    out = bytearray(buf.getvalue())
    out[-_HEX_CHARS:] = hashlib.sha256(out[:-_HEX_CHARS]).hexdigest().encode("ascii")
    return bytes(out)


def is_sealed(p: Path) -> bool:
    """Whether the archive has a record entry or a seal comment (intact or not)."""
    try:
        with zipfile.ZipFile(p) as z:
            return z.comment.startswith(COMMENT_PREFIX) or any(_is_record(n) for n in z.namelist())
    except ZIP_ERRORS:
        return False


def _is_record(name: str) -> bool:
    return name == RECORD_NAME or name.endswith("/" + RECORD_NAME)


def _damaged(p: Path, what: str) -> ModelError:
    return ModelError(f"{p}: the model bundle is damaged ({what})", hint=DAMAGED_HINT)


def _read_record(p: Path, z: zipfile.ZipFile, info: zipfile.ZipInfo) -> list[dict]:
    name = info.filename
    if info.file_size > _MAX_RECORD_BYTES:
        raise _damaged(p, f"its integrity record {name!r} is {info.file_size} bytes")
    try:
        rec = json.loads(z.read(info).decode("ascii"))
    except ZIP_ERRORS as exc:
        raise _damaged(
            p, f"its integrity record {name!r} is unreadable: {_first_line(exc)}"
        ) from None
    if not (
        isinstance(rec, dict)
        and rec.get("format") == RECORD_FORMAT
        and rec.get("version") == RECORD_VERSION
        and rec.get("algorithm") == "sha256"
        and isinstance(rec.get("entries"), list)
        and all(
            isinstance(e, dict)
            and isinstance(e.get("name"), str)
            and type(e.get("size")) is int
            and isinstance(e.get("sha256"), str)
            and len(e["sha256"]) == _HEX_CHARS
            for e in rec["entries"]
        )
    ):
        raise _damaged(p, f"its integrity record {name!r} is not a version-{RECORD_VERSION} record")
    return rec["entries"]


def _first_line(exc: BaseException) -> str:
    text = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)
    return text[:120]


def _entry_sha256(z: zipfile.ZipFile, info: zipfile.ZipInfo) -> tuple[str, int]:
    """SHA-256 and length of an entry as read; zipfile checks its CRC-32 at the end."""
    h = hashlib.sha256()
    n = 0
    with z.open(info) as fh:
        while chunk := fh.read(_CHUNK_BYTES):
            h.update(chunk)
            n += len(chunk)
    return h.hexdigest(), n


def check_crcs(p: Path) -> None:
    """Every entry read once, so zipfile compares it with its CRC-32 (for unsealed bundles)."""
    try:
        with zipfile.ZipFile(p) as z:
            for info in z.infolist():
                try:
                    _entry_sha256(z, info)
                except ZIP_ERRORS as exc:
                    raise _damaged(p, f"entry {info.filename[:80]!r}: {_first_line(exc)}") from None
    except ZIP_ERRORS as exc:
        raise _damaged(p, f"the zip archive is unreadable: {_first_line(exc)}") from None


def verify(p: Path) -> None:
    """The bundle matches its seal; raises :class:`ModelError` naming what does not."""
    try:
        z = zipfile.ZipFile(p)
    except ZIP_ERRORS as exc:
        raise _damaged(p, f"the zip archive is unreadable: {_first_line(exc)}") from None
    with z:
        infos = z.infolist()
        records = [i for i in infos if _is_record(i.filename)]
        if not records and not z.comment.startswith(COMMENT_PREFIX):
            raise ModelError(
                f"{p}: the model bundle carries no integrity record (saved by an earlier "
                "haptic, or the record was removed), so damage could not be detected",
                hint=RESAVE_HINT.format(p=p),
            )
        if len(records) != 1:
            raise _damaged(p, f"the archive holds {len(records)} integrity records, not 1")
        listed = _read_record(p, z, records[0])
        by_name = {i.filename: i for i in infos if i is not records[0]}
        if len(by_name) != len(infos) - 1:
            raise _damaged(p, "the archive names an entry twice")
        names = [e["name"] for e in listed]
        for n in names:
            if n not in by_name:
                raise _damaged(p, f"entry {n[:80]!r} of its integrity record is missing")
        for n in by_name:
            if n not in set(names):
                raise _damaged(p, f"entry {n[:80]!r} is not in its integrity record")
        for e in listed:
            info = by_name[e["name"]]
            where = f"entry {e['name'][:80]!r}"
            try:
                digest, size = _entry_sha256(z, info)
            except ZIP_ERRORS as exc:
                raise _damaged(p, f"{where}: {_first_line(exc)}") from None
            if size != e["size"]:
                raise _damaged(p, f"{where} holds {size} bytes, its record says {e['size']}")
            if digest != e["sha256"]:
                raise _damaged(p, f"{where} does not match its SHA-256")
        comment = z.comment
    _verify_whole(p, comment)


def _verify_whole(p: Path, comment: bytes) -> None:
    hexdigest = comment[len(COMMENT_PREFIX) :]
    if not comment.startswith(COMMENT_PREFIX) or len(hexdigest) != _HEX_CHARS:
        raise _damaged(p, "its zip comment is not the whole-file SHA-256 it was saved with")
    h = hashlib.sha256()
    with open(p, "rb") as fh:
        fh.seek(0, 2)
        left = fh.tell() - _HEX_CHARS
        fh.seek(0)
        while left > 0:
            chunk = fh.read(min(_CHUNK_BYTES, left))
            if not chunk:
                break
            h.update(chunk)
            left -= len(chunk)
        tail = fh.read()
    if tail != hexdigest or h.hexdigest().encode("ascii") != hexdigest:
        raise _damaged(
            p,
            "the zip headers or directory differ from what was saved "
            "(the whole-file SHA-256 does not match)",
        )
