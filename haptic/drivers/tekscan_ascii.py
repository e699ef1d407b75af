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
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ..errors import FormatError, UsageError
from .tekscan import RAW_SATURATED, Frame

#: keys Tekscan writes in the header; a COMMENTS: block ends at the first line that starts
#: with one of these (or with CALIBRATION...), since the block itself has no terminator
KNOWN_KEYS = frozenset(
    {
        "DATA_TYPE",
        "VERSION",
        "HARDWARE",
        "MAP_VERSION",
        "HW_TYPE",
        "FILENAME",
        "SENSOR_TYPE",
        "ROWS",
        "COLS",
        "ROW_SPACING",
        "COL_SPACING",
        "SENSEL_AREA",
        "NOISE_THRESHOLD",
        "SECONDS_PER_FRAME",
        "MICRO_SECOND",
        "TIME",
        "SENSITIVITY",
        "MAP_INDEX",
        "SUBMAP",
        "START_FRAME",
        "END_FRAME",
        "UNITS",
        "MIRROR_ROW",
        "MIRROR_COL",
        "SATURATION_PRESSURE",
        "SCALE_FACTOR",
        "EXPONENT",
        "ASCII_DATA",
        "COMMENTS",
        "EQUILIBRATION",
        "BODY_WEIGHT",
    }
)

_PRESSURE_TO_KPA = {
    "raw": None,
    "kpa": 1.0,
    "mpa": 1000.0,
    "pa": 0.001,
    "psi": 6.894757293168361,
    "mmhg": 0.13332236842105263,
    "bar": 100.0,
    "atm": 101.325,
    "kg/cm2": 98.0665,
    "g/cm2": 0.0980665,
    "n/cm2": 10.0,
    "n/mm2": 1000.0,
    "n/m2": 0.001,
}
_PRESSURE_NAMES = {
    "raw": "raw",
    "kpa": "kPa",
    "mpa": "MPa",
    "pa": "Pa",
    "psi": "psi",
    "mmhg": "mmHg",
    "bar": "bar",
    "atm": "atm",
    "kg/cm2": "kg/cm2",
    "g/cm2": "g/cm2",
    "n/cm2": "N/cm2",
    "n/mm2": "N/mm2",
    "n/m2": "N/m2",
}
_LENGTH_TO_MM = {
    "mm": 1.0,
    "millimeter": 1.0,
    "millimeters": 1.0,
    "millimetre": 1.0,
    "millimetres": 1.0,
    "cm": 10.0,
    "centimeter": 10.0,
    "centimeters": 10.0,
    "centimetre": 10.0,
    "centimetres": 10.0,
    "in": 25.4,
    "inch": 25.4,
    "inches": 25.4,
    "m": 1000.0,
    "meter": 1000.0,
    "meters": 1000.0,
}
_AREA_TO_MM2 = {"mm2": 1.0, "cm2": 100.0, "in2": 645.16, "sqin": 645.16, "m2": 1e6}

# Every pattern here is unambiguous: at each character at most one way to go on, so a
# failed match backtracks at most once per character (linear time). "\d+\.?\d*" was not:
# on a run of n digits and no match it tried every split of the run, n^2 steps.
_NUMBER = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
#: header and frame numbers longer than this are refused before int() sees them
_MAX_INT_DIGITS = 12
#: a number in the header or a frame line (and a cell named in an error) longer than this is
#: refused before any pattern or float() sees it; Tekscan writes at most ~20 characters
MAX_NUMBER_CHARS = 64
#: the largest frame read: rows and columns each, and sensels in all. Tekscan's grid sensors
#: hold a few thousand sensels (the 6077 of this rig 28 x 50 = 1400, I-Scan 5051 44 x 44 =
#: 1936); tiled walkways and mats reach tens of thousands. 2^18 sensels is ~100 times a
#: 5051 and costs ~3 MB a frame (cells, mask) and ~20 MB while a frame is parsed.
MAX_ROWS = MAX_COLS = 2048
MAX_SENSELS = 2**18
#: the most frames read from one export: over 16 minutes at 100 Hz. Each frame costs ~30 us
#: however small, so a 10 MB file of 1 x 1 frames (10^6 of them) took 30 s; this keeps any
#: export within seconds. A longer recording is exported in parts (I-Scan's frame range).
MAX_FRAMES = 100_000
_NUMBER_RE = re.compile(rf"^{_NUMBER}$", re.ASCII)
_QUANTITY_RE = re.compile(rf"^({_NUMBER})\s*(.*)$", re.ASCII)
_KEY_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)(:?)(?:\s+(.*))?$", re.ASCII)
_FRAME_RE = re.compile(r"^Frame\s+(\d+)\s*(?:,(.*))?$", re.ASCII)
_ELAPSED_RE = re.compile(rf"^({_NUMBER})\s*(?:s|sec|seconds)?$", re.ASCII)
#: characters a row of cells may hold; letters other than B (and e for exponents) mean the
#: row is not data, and keeping them out also keeps numpy from accepting nan/inf/1_0
_BAD_CELL_CHAR = re.compile(r"[^0-9.,Bb+\-eE \t]")
_BAD_FAST_CHAR = re.compile(r"[^0-9.,Bb+\-eE \t\n]")
_UTF8_BOM = b"\xef\xbb\xbf"


@dataclass(frozen=True)
class HeaderEntry:
    key: str
    value: str
    line: int


@dataclass(frozen=True)
class AsciiHeader:
    """The header of an export; every line is kept in ``entries``, unknown keys included."""

    path: str
    entries: tuple[HeaderEntry, ...]
    rows: int
    cols: int
    units: str  #: normalised: raw, kPa, MPa, psi, mmHg, ...
    units_label: str | None  #: as written in the file (None: no UNITS line, raw assumed)
    sensor_type: str | None
    start_frame: int | None
    end_frame: int | None
    seconds_per_frame: float | None
    row_spacing_mm: float | None
    col_spacing_mm: float | None
    sensel_area_mm2: float | None
    saturation_pressure: float | None  #: SATURATION_PRESSURE in the file's units
    comments: str
    calibration: dict[str, str]
    data_line: int  #: line of ASCII_DATA @@

    def get(self, key: str, default: str | None = None) -> str | None:
        for e in self.entries:
            if e.key == key:
                return e.value
        return default

    @property
    def saturation(self) -> float | None:
        """The cell value at which a sensel saturates, in the file's units (None: unknown)."""
        return float(RAW_SATURATED) if self.units == "raw" else self.saturation_pressure


@dataclass(frozen=True)
class AsciiFrame(Frame):
    """A :class:`Frame` (``index`` = the export's frame number) plus its frame line's fields."""

    line: int = 0  #: line number of the "Frame N" line
    elapsed_s: float | None = None
    abs_time: str | None = None
    raw_sum: float | None = None
    #: the Raw Sum matches the cells (None: no Raw Sum, or units not raw so not checkable)
    raw_sum_ok: bool | None = None


class TekscanAsciiReader:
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

    # -- header ---------------------------------------------------------------------------

    def _read_header(self) -> AsciiHeader:
        entries: list[HeaderEntry] = []
        comments: list[str] = []
        in_comments = False
        while True:
            text = self._next_line()
            if text is None:
                raise self._error(
                    "file ends inside the header: expected 'ASCII_DATA @@'",
                    line=max(self._lineno, 1),
                    hint="is this a Tekscan ASCII export (Save ASCII, frame data)?",
                )
            bare = text.rstrip(",").strip()  # a spreadsheet round-trip pads lines with commas
            if in_comments:
                first = bare.split(None, 1)[0].rstrip(":") if bare else ""
                if not (first in KNOWN_KEYS or first.startswith("CALIBRATION")):
                    comments.append(text)
                    continue
                in_comments = False
            if not bare:
                continue
            if bare.upper().startswith("COMMENTS:") or bare.upper() == "COMMENTS":
                rest = bare.split(":", 1)[1].strip() if ":" in bare else ""
                if rest:
                    comments.append(rest)
                entries.append(HeaderEntry("COMMENTS", rest, self._lineno))
                in_comments = True
                continue
            m = _KEY_RE.match(bare)
            if not m:
                raise self._error(
                    f"expected a 'KEY value' header line or 'ASCII_DATA @@', found {_clip(text)!r}"
                )
            key, value = m.group(1), (m.group(3) or "").strip()
            if key == "Frame":
                raise self._error(
                    "found a frame before 'ASCII_DATA @@' ended the header",
                    hint="the export lacks its 'ASCII_DATA @@' line",
                )
            if key == "ASCII_DATA":
                if value != "@@":
                    raise self._error(f"expected 'ASCII_DATA @@', found {_clip(text)!r}")
                return self._build_header(entries, comments, self._lineno)
            entries.append(HeaderEntry(key, value, self._lineno))

    def _build_header(
        self, entries: list[HeaderEntry], comments: list[str], data_line: int
    ) -> AsciiHeader:
        by_key: dict[str, HeaderEntry] = {}
        for e in entries:
            prev = by_key.get(e.key)
            if prev is not None and prev.value != e.value and e.key in _PARSED_KEYS:
                raise self._error(
                    f"{e.key} given twice ({prev.value!r} on line {prev.line}, {e.value!r} here)",
                    line=e.line,
                )
            by_key.setdefault(e.key, e)

        def need_int(key: str, lo: int, hi: int) -> int:
            e = by_key.get(key)
            if e is None:
                raise self._error(
                    f"header has no {key} line (needed to read the frames)", line=data_line
                )
            return self._int(e, lo, hi)

        rows, cols = need_int("ROWS", 1, MAX_ROWS), need_int("COLS", 1, MAX_COLS)
        if rows * cols > MAX_SENSELS:
            raise self._error(
                f"ROWS {rows} x COLS {cols} is {rows * cols} sensels a frame, more than this "
                f"reader takes ({MAX_SENSELS}; Tekscan sensors hold a few thousand)",
                line=by_key["COLS"].line,
            )
        start = self._int(by_key["START_FRAME"], 0, 2**31) if "START_FRAME" in by_key else None
        end = self._int(by_key["END_FRAME"], 0, 2**31) if "END_FRAME" in by_key else None
        if start is not None and end is not None and end < start:
            raise self._error(
                f"END_FRAME {end} is before START_FRAME {start}", line=by_key["END_FRAME"].line
            )
        spf = None
        if "SECONDS_PER_FRAME" in by_key:
            spf = self._quantity(
                by_key["SECONDS_PER_FRAME"], {"": 1.0, "s": 1.0, "sec": 1.0, "seconds": 1.0}
            )
            if not spf > 0:
                raise self._error(
                    "SECONDS_PER_FRAME must be > 0", line=by_key["SECONDS_PER_FRAME"].line
                )

        units, label = "raw", None
        if "UNITS" in by_key:
            e = by_key["UNITS"]
            label = e.value
            norm = _unit_key(e.value)
            if norm not in _PRESSURE_NAMES:
                raise self._error(
                    f"UNITS {e.value!r} is not a unit this reader knows",
                    line=e.line,
                    hint="known: " + ", ".join(_PRESSURE_NAMES.values()),
                )
            units = _PRESSURE_NAMES[norm]

        row_mm = (
            self._quantity(by_key["ROW_SPACING"], _LENGTH_TO_MM)
            if "ROW_SPACING" in by_key
            else None
        )
        col_mm = (
            self._quantity(by_key["COL_SPACING"], _LENGTH_TO_MM)
            if "COL_SPACING" in by_key
            else None
        )
        area = (
            self._quantity(by_key["SENSEL_AREA"], _AREA_TO_MM2) if "SENSEL_AREA" in by_key else None
        )

        sat = None
        if "SATURATION_PRESSURE" in by_key:
            sat = self._saturation(by_key["SATURATION_PRESSURE"], units)

        calibration = {
            e.key: e.value
            for e in entries
            if e.key.upper().startswith(("CALIBRATION", "CAL_"))
            or e.key in ("SCALE_FACTOR", "EXPONENT")
        }
        sensor = by_key["SENSOR_TYPE"].value if "SENSOR_TYPE" in by_key else None
        return AsciiHeader(
            path=self.path,
            entries=tuple(entries),
            rows=rows,
            cols=cols,
            units=units,
            units_label=label,
            sensor_type=sensor or None,
            start_frame=start,
            end_frame=end,
            seconds_per_frame=spf,
            row_spacing_mm=row_mm,
            col_spacing_mm=col_mm,
            sensel_area_mm2=area,
            saturation_pressure=sat,
            comments="\n".join(comments).strip(),
            calibration=calibration,
            data_line=data_line,
        )

    def _int(self, e: HeaderEntry, lo: int, hi: int) -> int:
        v = e.value.split()[0] if e.value.split() else ""
        # the length test first: int() of a 5000-digit string raises Python's own ValueError
        if (
            not (v.isascii() and v.isdigit())
            or len(v) > _MAX_INT_DIGITS
            or not (lo <= int(v) <= hi)
        ):
            raise self._error(
                f"{e.key} must be a whole number in {lo}..{hi}, found {_clip(e.value)!r}",
                line=e.line,
            )
        return int(v)

    def _quantity_match(self, e: HeaderEntry) -> re.Match | None:
        m = _QUANTITY_RE.match(e.value)
        if m and len(m.group(1)) > MAX_NUMBER_CHARS:
            raise self._error(
                f"{e.key}: a number of {len(m.group(1))} characters (at most {MAX_NUMBER_CHARS})",
                line=e.line,
            )
        return m

    def _quantity(self, e: HeaderEntry, units: dict[str, float]) -> float:
        m = self._quantity_match(e)
        if not m:
            raise self._error(
                f"{e.key}: expected a number and a unit, found {_clip(e.value)!r}", line=e.line
            )
        unit = _unit_key(m.group(2))
        if unit not in units:
            known = ", ".join(sorted(k for k in units if k))
            raise self._error(
                f"{e.key}: unit {m.group(2)!r} is not known", line=e.line, hint=f"known: {known}"
            )
        value = float(m.group(1)) * units[unit]
        if not math.isfinite(value):
            raise self._error(f"{e.key}: {e.value!r} is not a finite number", line=e.line)
        return value

    def _saturation(self, e: HeaderEntry, units: str) -> float | None:
        m = self._quantity_match(e)
        if not m:
            raise self._error(
                f"SATURATION_PRESSURE: expected a number (and unit), found {_clip(e.value)!r}",
                line=e.line,
            )
        value, unit = float(m.group(1)), _unit_key(m.group(2))
        if not math.isfinite(value):
            raise self._error(
                f"SATURATION_PRESSURE {e.value!r} is not a finite number", line=e.line
            )
        if not unit:
            return value  # in the file's own units
        if unit not in _PRESSURE_TO_KPA or unit == "raw":
            raise self._error(
                f"SATURATION_PRESSURE: unit {m.group(2)!r} is not a pressure unit", line=e.line
            )
        to_kpa = _PRESSURE_TO_KPA[_unit_key(units)]
        if to_kpa is None:
            return value * _PRESSURE_TO_KPA[unit]  # raw file: kept in kPa, only informative
        return value * _PRESSURE_TO_KPA[unit] / to_kpa

    # -- frames ---------------------------------------------------------------------------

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


_PARSED_KEYS = frozenset(
    {
        "ROWS",
        "COLS",
        "START_FRAME",
        "END_FRAME",
        "SECONDS_PER_FRAME",
        "UNITS",
        "ROW_SPACING",
        "COL_SPACING",
        "SENSEL_AREA",
        "SATURATION_PRESSURE",
    }
)


#: frames of at most this many cells are parsed from a list of tokens: for them the
#: per-frame cost (the warnings context fromstring needs) outweighs numpy's fast parse,
#: and a file of tiny frames holds the most frames per byte
_SMALL_FRAME_CELLS = 64


def _parse_cells(text: str, n_cells: int) -> np.ndarray | None:
    """The comma-separated cells of a frame (NaN for B), or None where numpy cannot read
    them all (the caller then reads row by row and names the fault)."""
    if n_cells <= _SMALL_FRAME_CELLS:
        try:
            return np.array(text.removesuffix(",").split(","), dtype=np.float64)
        except ValueError:
            return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # numpy: "unmatched data"
        try:
            return np.fromstring(text, sep=",")
        except ValueError:
            return None


def _unit_key(text: str) -> str:
    return (
        text.strip()
        .lower()
        .replace(" ", "")
        .replace("^2", "2")
        .replace("\u00b2", "2")
        .replace(".", "")
    )


def _clip(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _looks_like_row(text: str) -> bool:
    return "," in text and not _BAD_CELL_CHAR.search(text)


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
