"""Tekscan ASCII movie exports ("Save ASCII", frame data) from I-Scan, F-Scan and kin.

The layout::

    KEY value                      header lines, up to ASCII_DATA @@ (unknown keys are kept)
    COMMENTS:                      optional multi-line block, ends at the next known key
    ASCII_DATA @@
    Frame 1, 0,, 12/2/2019 6:21:52.34PM,,,Raw Sum=,,310      (or a bare "Frame 1")
    B,B,5,0,...                    ROWS lines of COLS cells; B = outside the sensor map
    ...
    @@                             end of data

The reader streams: the header is parsed on open and frames are yielded one at a time
(whole rows converted by numpy), so a long movie never sits in memory twice. Anything that
does not fit the layout raises :class:`~haptic.errors.FormatError` naming the line and what
was expected; nothing is skipped or guessed.

Units: cells stay in the file's units (raw counts, kPa, MPa, psi, ...); spacings are
normalised to mm and sensel areas to mm^2. The frame time is the per-frame elapsed time
where the frame line carries one, else ``(N - START_FRAME) * SECONDS_PER_FRAME``. A frame's
``Raw Sum`` is checked against its cells when the units are raw (for calibrated units the
raw counts are not in the file, so it is reported but cannot be checked).
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ..errors import FormatError, UsageError
from .tekscan_ascii_header import HeaderParsing
from .tekscan_ascii_syntax import (  # noqa: F401 (the export's names, importable from here)
    _BAD_CELL_CHAR,
    _BAD_FAST_CHAR,
    _ELAPSED_RE,
    _FRAME_RE,
    _MAX_INT_DIGITS,
    _NUMBER_RE,
    _UTF8_BOM,
    KNOWN_KEYS,
    MAX_COLS,
    MAX_NUMBER_CHARS,
    MAX_ROWS,
    MAX_SENSELS,
    AsciiFrame,
    AsciiHeader,
    HeaderEntry,
    _clip,
    _looks_like_row,
    _parse_cells,
)

#: the most frames read from one export: over 16 minutes at 100 Hz. Each frame costs ~30 us
#: however small, so a 10 MB file of 1 x 1 frames (10^6 of them) took 30 s; this keeps any
#: export within seconds. A longer recording is exported in parts (I-Scan's frame range).
MAX_FRAMES = 100_000


class TekscanAsciiReader(HeaderParsing):
    """Streams the frames of one export: ``with TekscanAsciiReader(p) as r: for f in r: ...``.

    The header is read (and validated) on construction. ``strict_raw_sum=True`` turns a
    Raw Sum mismatch into a FormatError instead of ``raw_sum_ok=False`` on the frame.
    """

    def __init__(self, path: str | os.PathLike, *, strict_raw_sum: bool = False) -> None:
        self.path = str(path)
        self.strict_raw_sum = strict_raw_sum
        try:
            raw = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        except OSError as exc:
            raise FormatError(f"cannot open: {exc.strerror or exc}", path=self.path) from None
        head = raw.read(3)
        raw.seek(0 if head != _UTF8_BOM else 3)
        # Tekscan writes Windows ANSI; 'replace' keeps an odd byte in a FILENAME from
        # becoming a UnicodeDecodeError. newline=None reads CRLF, LF and CR alike.
        enc = "utf-8" if head == _UTF8_BOM else "cp1252"
        self._fh = io.TextIOWrapper(raw, encoding=enc, errors="replace", newline=None)
        self._lineno = 0
        self._iterated = False
        self._first_number: int | None = None
        try:
            self.header = self._read_header()
        except BaseException:
            self.close()
            raise

    # -- plumbing -----------------------------------------------------------------------

    def __enter__(self) -> TekscanAsciiReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._fh.close()

    def _next_line(self) -> str | None:
        line = self._fh.readline()
        if not line:
            return None
        self._lineno += 1
        return line.strip()

    def _error(self, message: str, line: int | None = None, hint: str | None = None) -> FormatError:
        return FormatError(
            message, path=self.path, line=self._lineno if line is None else line, hint=hint
        )

    def __iter__(self) -> Iterator[AsciiFrame]:
        if self._iterated:
            raise RuntimeError("a TekscanAsciiReader can be iterated once; open the file again")
        self._iterated = True
        h = self.header
        count = 0
        prev_number: int | None = None
        while True:
            text = self._next_line()
            if text is None:
                what = (
                    "'Frame N' or the closing '@@'"
                    if prev_number is None
                    else f"the closing '@@' after frame {prev_number}"
                )
                raise self._error(
                    f"file ends without {what} (truncated export?)", line=self._lineno + 1
                )
            bare = text.rstrip(", \t")
            if not bare:
                continue
            if bare == "@@":
                self._finish(prev_number)
                return
            m = _FRAME_RE.match(bare)
            if not m:
                where = (
                    "after the header"
                    if prev_number is None
                    else f"after the {h.rows} rows of frame {prev_number}"
                )
                found = (
                    "a row of cells (too many rows?)"
                    if _looks_like_row(text)
                    else repr(_clip(text))
                )
                raise self._error(f"expected 'Frame N' or '@@' {where}, found {found}")
            if len(m.group(1)) > _MAX_INT_DIGITS:
                raise self._error(
                    f"frame number {_clip(m.group(1))!r} has more than {_MAX_INT_DIGITS} digits"
                )
            number = int(m.group(1))
            if prev_number is None and h.start_frame is not None and number != h.start_frame:
                raise self._error(f"first frame is {number} but START_FRAME is {h.start_frame}")
            if prev_number is not None and number <= prev_number:
                raise self._error(
                    f"frame {number} follows frame {prev_number}: frame numbers must increase"
                )
            if h.end_frame is not None and number > h.end_frame:
                raise self._error(f"frame {number} is past END_FRAME {h.end_frame}")
            count += 1
            if count > MAX_FRAMES:
                raise self._error(
                    f"more than {MAX_FRAMES} frames (the most this reader takes)",
                    hint="export the recording in parts (I-Scan: File > Save As ASCII, a frame range)",
                )
            frame = self._read_frame(number, self._lineno, m.group(2))
            prev_number = number
            yield frame

    def _finish(self, last: int | None) -> None:
        h = self.header
        at = self._lineno
        if last is None:
            raise self._error(
                "the data holds no frame",
                hint="expected 'Frame N' lines between 'ASCII_DATA @@' and '@@'",
            )
        if h.end_frame is not None and last != h.end_frame:
            raise self._error(f"data ends at frame {last} but END_FRAME is {h.end_frame}", line=at)
        while (text := self._next_line()) is not None:
            if text.strip(","):
                raise self._error(f"unexpected text after the closing '@@': {_clip(text)!r}")

    def _read_frame(self, number: int, line: int, fields_text: str | None) -> AsciiFrame:
        h = self.header
        elapsed, abs_time, raw_sum = self._frame_fields(fields_text)
        values = self._read_cells(number)
        masked = np.isnan(values)
        values[masked] = 0.0
        mask = ~masked
        ok = None
        if raw_sum is not None and h.units == "raw":
            total = float(values.sum())
            ok = abs(total - raw_sum) <= 0.5
            if not ok and self.strict_raw_sum:
                raise self._error(
                    f"frame {number}: Raw Sum is {raw_sum:g} but the cells sum to {total:g}",
                    line=line,
                )
        if elapsed is not None:
            t_s = elapsed
        elif h.seconds_per_frame is not None:
            base = (
                h.start_frame
                if h.start_frame is not None
                else number
                if self._first_number is None
                else self._first_number
            )
            t_s = (number - base) * h.seconds_per_frame
        else:
            raise self._error(
                f"frame {number} has no elapsed time and the header no SECONDS_PER_FRAME", line=line
            )
        if self._first_number is None:
            self._first_number = number
        return AsciiFrame(
            index=number,
            t_s=t_s,
            cells=values,
            mask=mask,
            line=line,
            elapsed_s=elapsed,
            abs_time=abs_time,
            raw_sum=raw_sum,
            raw_sum_ok=ok,
        )

    def _read_cells(self, number: int) -> np.ndarray:
        """The ROWS lines of a frame as (rows, cols) float64, NaN for B cells."""
        h = self.header
        readline = self._fh.readline
        lines = [readline() for _ in range(h.rows)]
        first = self._lineno + 1
        want = h.cols - 1
        # Fast path, the whole frame at once: every row has the right number of commas and
        # only cell characters, and numpy reads exactly rows*cols finite numbers or NaNs.
        if lines[-1] and all(line.count(",") == want for line in lines):
            joined = "".join(lines)
            if not _BAD_FAST_CHAR.search(joined):
                text = joined.replace("\n", ",").replace("B", "nan").replace("b", "nan")
                values = _parse_cells(text, h.rows * h.cols)
                if (
                    values is not None
                    and values.size == h.rows * h.cols
                    and not np.isinf(values).any()
                ):
                    self._lineno += h.rows
                    return values.reshape(h.rows, h.cols)
        return self._read_cells_slowly(number, lines, first)

    def _read_cells_slowly(self, number: int, lines: list[str], first: int) -> np.ndarray:
        """Row by row, to accept padded rows and to name the exact line of a fault."""
        h = self.header
        rows: list[str] = []
        for r, raw in enumerate(lines):
            self._lineno = first + r
            text = raw.strip()
            if not raw or not text.strip(",") or text.startswith(("@@", "Frame")):
                found = (
                    "the end of the file"
                    if not raw
                    else repr(_clip(text))
                    if text
                    else "a blank line"
                )
                raise self._error(
                    f"frame {number}: expected row {r + 1} of {h.rows} ({h.cols} cells), found {found}"
                )
            if text.endswith(","):
                text = text.rstrip(", \t")
            n = text.count(",") + 1
            if n != h.cols:
                raise self._error(
                    f"frame {number}, row {r + 1}: expected {h.cols} cells, found {n}"
                )
            rows.append(text)
        joined = ",".join(rows)
        if not _BAD_CELL_CHAR.search(joined):
            try:
                values = np.array(
                    joined.replace("B", "nan").replace("b", "nan").split(","), dtype=np.float64
                )
                if not np.isinf(values).any():
                    return values.reshape(h.rows, h.cols)
            except ValueError:
                pass
        self._raise_bad_cell(number, rows, first)
        raise AssertionError("unreachable")  # pragma: no cover

    def _frame_fields(self, text: str | None) -> tuple[float | None, str | None, float | None]:
        if text is None:
            return None, None, None
        fields = [f.strip() for f in text.split(",")]
        elapsed = None
        if fields[0]:
            if len(fields[0]) > MAX_NUMBER_CHARS:
                raise self._error(
                    f"frame line: the elapsed time field has {len(fields[0])} characters "
                    f"(at most {MAX_NUMBER_CHARS})"
                )
            m = _ELAPSED_RE.match(fields[0])
            if not m:
                raise self._error(
                    f"frame line: expected the elapsed time in seconds after 'Frame N,', "
                    f"found {_clip(fields[0])!r}"
                )
            elapsed = float(m.group(1))
            if not math.isfinite(elapsed):
                raise self._error(
                    f"frame line: elapsed time {_clip(fields[0])!r} is not a finite number"
                )
        abs_time = fields[2] if len(fields) > 2 and fields[2] else None
        raw_sum = None
        for i, f in enumerate(fields):
            if f.lower().replace(" ", "").startswith("rawsum"):
                after = f.split("=", 1)[1].strip() if "=" in f else ""
                if not after:
                    after = next((g for g in fields[i + 1 :] if g), "")
                if after:
                    if len(after) > MAX_NUMBER_CHARS or not _NUMBER_RE.match(after):
                        raise self._error(
                            f"frame line: Raw Sum must be a number, found {_clip(after)!r}"
                        )
                    raw_sum = float(after)
                break
        return elapsed, abs_time, raw_sum

    def _raise_bad_cell(self, number: int, rows: list[str], first_line: int) -> None:
        for r, row in enumerate(rows):
            for c, tok in enumerate(row.split(",")):
                t = tok.strip()
                if t in ("B", "b") or (
                    len(t) <= MAX_NUMBER_CHARS and _NUMBER_RE.match(t) and math.isfinite(float(t))
                ):
                    continue
                raise self._error(
                    f"frame {number}, row {r + 1}, cell {c + 1}: expected a number or B, "
                    f"found {_clip(tok)!r}",
                    line=first_line + r,
                )
        raise self._error(
            f"frame {number}: a cell is not a number", line=first_line
        )  # pragma: no cover


def read_header(path: str | os.PathLike) -> AsciiHeader:
    with TekscanAsciiReader(path) as r:
        return r.header


def iter_frames(path: str | os.PathLike, *, strict_raw_sum: bool = False) -> Iterator[AsciiFrame]:
    """The frames of an export, streamed; the file is closed when the iterator ends."""
    with TekscanAsciiReader(path, strict_raw_sum=strict_raw_sum) as r:
        yield from r


@dataclass(frozen=True)
class AsciiMovie:
    """A whole export in arrays: ``cells`` (n, rows, cols), ``mask`` (n, rows, cols)."""

    header: AsciiHeader
    numbers: np.ndarray  #: (n,) int64 frame numbers
    t_s: np.ndarray  #: (n,) float64
    cells: np.ndarray
    mask: np.ndarray
    raw_sums: np.ndarray  #: (n,) float64, NaN where a frame has no Raw Sum


def read_movie(path: str | os.PathLike) -> AsciiMovie:
    with TekscanAsciiReader(path) as r:
        frames = list(r)
        h = r.header
    return AsciiMovie(
        header=h,
        numbers=np.array([f.index for f in frames], dtype=np.int64),
        t_s=np.array([f.t_s for f in frames], dtype=np.float64),
        cells=np.stack([f.cells for f in frames]),
        mask=np.stack([f.mask for f in frames]),
        raw_sums=np.array(
            [np.nan if f.raw_sum is None else f.raw_sum for f in frames], dtype=np.float64
        ),
    )


@dataclass
class AsciiSummary:
    """What ``haptic tekscan inspect`` reports, gathered in one streaming pass."""

    header: AsciiHeader
    frames: int = 0
    first_frame: int | None = None
    last_frame: int | None = None
    first_t_s: float | None = None
    last_t_s: float | None = None
    frames_with_elapsed: int = 0
    total: float = 0.0
    max_cell: float = 0.0
    masked_cells: int | None = None
    mask_constant: bool = True
    missing_frames: int = 0
    saturated_cells: int = 0  #: cell readings at or above the saturation value, all frames
    raw_sums_given: int = 0
    raw_sum_mismatches: list[int] = field(default_factory=list)
    peak: AsciiFrame | None = None  #: the frame with the largest total
    shown: AsciiFrame | None = None  #: the frame asked for with ``frame=``

    @property
    def raw_sum_ok(self) -> bool | None:
        if self.raw_sums_given == 0 or self.header.units != "raw":
            return None
        return not self.raw_sum_mismatches

    @property
    def duration_s(self) -> float | None:
        if self.first_t_s is None or self.last_t_s is None:
            return None
        return self.last_t_s - self.first_t_s

    def to_dict(self) -> dict:
        h = self.header
        return {
            "path": h.path,
            "frames": self.frames,
            "rows": h.rows,
            "cols": h.cols,
            "units": h.units,
            "units_label": h.units_label,
            "sensor_type": h.sensor_type,
            "start_frame": h.start_frame,
            "end_frame": h.end_frame,
            "first_frame": self.first_frame,
            "last_frame": self.last_frame,
            "missing_frames": self.missing_frames,
            "seconds_per_frame": h.seconds_per_frame,
            "duration_s": self.duration_s,
            "time_source": "elapsed"
            if self.frames_with_elapsed == self.frames and self.frames
            else "seconds_per_frame"
            if self.frames_with_elapsed == 0
            else "mixed",
            "masked_cells": self.masked_cells,
            "mask_constant": self.mask_constant,
            "total": self.total,
            "max_cell": self.max_cell,
            "saturation": h.saturation,
            "saturated_cells": self.saturated_cells if h.saturation is not None else None,
            "raw_sum_ok": self.raw_sum_ok,
            "raw_sums_given": self.raw_sums_given,
            "raw_sum_mismatches": self.raw_sum_mismatches,
            "peak_frame": None if self.peak is None else self.peak.index,
            "peak_total": None if self.peak is None else self.peak.total,
            "row_spacing_mm": h.row_spacing_mm,
            "col_spacing_mm": h.col_spacing_mm,
            "sensel_area_mm2": h.sensel_area_mm2,
            "saturation_pressure": h.saturation_pressure,
            "calibration": h.calibration,
            "comments": h.comments,
            "header": {e.key: e.value for e in h.entries},
        }


def summarize(path: str | os.PathLike, *, frame: int | None = None) -> AsciiSummary:
    """One pass over an export; ``frame`` also keeps that frame number for display."""
    with TekscanAsciiReader(path) as r:
        s = AsciiSummary(header=r.header)
        sat = r.header.saturation
        first_mask: bytes | None = None
        peak_total = -math.inf
        for f in r:
            s.frames += 1
            if s.first_frame is None:
                s.first_frame, s.first_t_s = f.index, f.t_s
                first_mask = f.mask.tobytes()  # every frame has the header's shape
                s.masked_cells = int(f.mask.size - f.mask.sum())
            elif s.last_frame is not None:
                s.missing_frames += f.index - s.last_frame - 1
            if s.mask_constant and first_mask != f.mask.tobytes():
                s.mask_constant = False
            s.last_frame, s.last_t_s = f.index, f.t_s
            if f.elapsed_s is not None:
                s.frames_with_elapsed += 1
            total = f.total
            s.total += total
            if f.mask.any():
                s.max_cell = max(s.max_cell, float(f.cells[f.mask].max()))
            if sat is not None:
                s.saturated_cells += int(np.count_nonzero((f.cells >= sat) & f.mask))
            if f.raw_sum is not None:
                s.raw_sums_given += 1
                if f.raw_sum_ok is False:
                    s.raw_sum_mismatches.append(f.index)
            if total > peak_total:
                peak_total, s.peak = total, f
            if frame is not None and f.index == frame:
                s.shown = f
    if frame is not None and s.shown is None:
        raise UsageError(
            f"{path} has no frame {frame} (its frames run {s.first_frame}..{s.last_frame})"
        )
    return s


__all__ = [
    "AsciiFrame",
    "AsciiHeader",
    "AsciiMovie",
    "AsciiSummary",
    "HeaderEntry",
    "KNOWN_KEYS",
    "TekscanAsciiReader",
    "iter_frames",
    "read_header",
    "read_movie",
    "summarize",
]
