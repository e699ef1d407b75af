"""What the lines of a Tekscan ASCII export look like: keys, units, numbers, limits, and
the values the reader makes of them (:class:`AsciiHeader`, :class:`AsciiFrame`).

Shared by the header parser (:mod:`.tekscan_ascii_header`) and the frame reader
(:mod:`.tekscan_ascii`); no I/O here.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass

import numpy as np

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
