"""The header of a Tekscan ASCII export: its KEY value lines up to ``ASCII_DATA @@``,
checked and turned into an :class:`~.tekscan_ascii_syntax.AsciiHeader`.

A part of :class:`~.tekscan_ascii.TekscanAsciiReader` (its header half), which supplies
the line source (``_next_line``, ``_lineno``) and the error (``_error``, naming the file
and line).
"""

from __future__ import annotations

import math
import re

from .tekscan_ascii_syntax import (
    _AREA_TO_MM2,
    _KEY_RE,
    _LENGTH_TO_MM,
    _MAX_INT_DIGITS,
    _PARSED_KEYS,
    _PRESSURE_NAMES,
    _PRESSURE_TO_KPA,
    _QUANTITY_RE,
    KNOWN_KEYS,
    MAX_COLS,
    MAX_NUMBER_CHARS,
    MAX_ROWS,
    MAX_SENSELS,
    AsciiHeader,
    HeaderEntry,
    _clip,
    _unit_key,
)


class HeaderParsing:
    """The header methods of the reader (see the module's docstring)."""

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
