"""The Tekscan ASCII export reader: the shared real fixture and generated variants."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from haptic.cli import cli
from haptic.drivers.tekscan_ascii import TekscanAsciiReader, read_header, read_movie, summarize
from haptic.errors import FormatError


def make_export(
    tmp_path: Path,
    frames: list[np.ndarray],
    *,
    name: str = "x.csv",
    bare: bool = False,
    units: str | None = "raw",
    start: int = 1,
    spf: float | None = 0.01,
    elapsed: list[float] | None = None,
    raw_sums: list[float] | None = None,
    extra_header: list[str] = (),
    spacing: str = "0.127 centimeters",
    newline: str = "\n",
    end_frame: int | None = None,
) -> Path:
    """An export in Tekscan's layout; NaN cells are written as B."""
    rows, cols = frames[0].shape
    lines = [
        "DATA_TYPE MOVIE",
        "VERSION Tekscan Pressure Measurement System 7.00-22",
        "SENSOR_TYPE 6077",
        f"ROWS {rows}",
        f"COLS {cols}",
        f"ROW_SPACING {spacing}",
        f"COL_SPACING {spacing}",
    ]
    if spf is not None:
        lines.append(f"SECONDS_PER_FRAME {spf}")
    lines += [
        f"START_FRAME {start}",
        f"END_FRAME {end_frame if end_frame is not None else start + len(frames) - 1}",
    ]
    if units is not None:
        lines.append(f"UNITS {units}")
    lines += list(extra_header) + ["ASCII_DATA @@", ""]
    for i, f in enumerate(frames):
        n = start + i
        if bare:
            lines.append(f"Frame {n}")
        else:
            t = elapsed[i] if elapsed is not None else i * (spf or 0.01)
            s = raw_sums[i] if raw_sums is not None else np.nansum(f)
            lines.append(f"Frame {n}, {t:g},, 12/2/2019 6:21:52.34PM,,,Raw Sum=,,{s:g}")
        for r in range(rows):
            lines.append(",".join("B" if np.isnan(v) else f"{v:g}" for v in f[r]))
        lines.append("")
    lines.append("@@")
    p = tmp_path / name
    p.write_bytes((newline.join(lines) + newline).encode("cp1252"))
    return p


def some_frames(
    n: int = 3, rows: int = 4, cols: int = 5, *, seed: int = 0, integer: bool = True
) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        f = (
            rng.integers(0, 256, size=(rows, cols)).astype(float)
            if integer
            else np.round(rng.uniform(0, 500, (rows, cols)), 3)
        )
        f[0, 0] = np.nan
        f[-1, -1] = np.nan
        out.append(f)
    return out


# -- the real I-Scan export --------------------------------------------------------------


def test_fixture_against_a_naive_reading(iscan_fixture):
    # An independent, deliberately simple reading of the same file to compare against.
    naive_total, frames, masked_first, elapsed, raw_sums, sums = 0.0, 0, None, [], [], []
    cur = None
    for line in iscan_fixture.read_text().splitlines():
        if line.startswith("Frame"):
            frames += 1
            parts = line.split(",")
            elapsed.append(float(parts[1]))
            raw_sums.append(float(parts[-1]))
            cur = 0.0
            sums.append(0.0)
        elif cur is not None and line and line[0] in "B0123456789":
            cells = line.split(",")
            if frames == 1:
                masked_first = (masked_first or 0) + cells.count("B")
            v = sum(float(c) for c in cells if c != "B")
            naive_total += v
            sums[-1] += v
    s = summarize(iscan_fixture)
    d = s.to_dict()
    assert d["frames"] == frames
    assert (d["rows"], d["cols"]) == (28, 28)
    assert d["total"] == pytest.approx(naive_total)
    assert d["masked_cells"] == masked_first
    assert d["duration_s"] == pytest.approx(elapsed[-1] - elapsed[0])
    assert d["raw_sum_ok"] is (sums == raw_sums)
    assert d["units"] == "raw" and d["sensor_type"] == "6900"
    assert d["row_spacing_mm"] == pytest.approx(1.27)
    assert d["start_frame"] == 1 and d["end_frame"] == frames


def test_fixture_frames_are_masked_not_zero(iscan_fixture):
    with TekscanAsciiReader(iscan_fixture) as r:
        f = next(iter(r))
    assert f.index == 1 and f.t_s == 0.0
    assert not f.mask[0, 0] and f.cells[0, 0] == 0.0
    assert f.mask[2, 2] and f.cells[2, 2] == 5.0  # first numeric cell of the file
    assert f.raw_sum_ok is True and f.raw_sum == f.total


def test_fixture_json_from_cli(iscan_fixture):
    res = CliRunner().invoke(cli, ["tekscan", "inspect", str(iscan_fixture), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    for key in (
        "frames",
        "rows",
        "cols",
        "units",
        "sensor_type",
        "start_frame",
        "end_frame",
        "seconds_per_frame",
        "duration_s",
        "masked_cells",
        "total",
        "raw_sum_ok",
    ):
        assert key in d
    assert d["total"] == summarize(iscan_fixture).total


# -- generated variants ---------------------------------------------------------------------


def test_round_trip_cells_mask_and_times(tmp_path):
    frames = some_frames(4)
    m = read_movie(make_export(tmp_path, frames, elapsed=[0, 0.011, 0.019, 0.032]))
    assert m.cells.shape == (4, 4, 5)
    np.testing.assert_array_equal(m.mask, ~np.isnan(np.stack(frames)))
    np.testing.assert_array_equal(m.cells, np.nan_to_num(np.stack(frames)))
    # the per-frame elapsed time wins over the nominal SECONDS_PER_FRAME
    np.testing.assert_allclose(m.t_s, [0, 0.011, 0.019, 0.032])


def test_bare_frame_lines_use_seconds_per_frame_and_start_frame(tmp_path):
    s = summarize(make_export(tmp_path, some_frames(3), bare=True, start=5, spf=0.02))
    assert s.first_frame == 5 and s.last_frame == 7
    assert s.duration_s == pytest.approx(0.04)
    assert s.raw_sum_ok is None and s.to_dict()["time_source"] == "seconds_per_frame"
    with TekscanAsciiReader(
        make_export(tmp_path, some_frames(3), bare=True, start=5, spf=0.02)
    ) as r:
        assert [(f.index, round(f.t_s, 6)) for f in r] == [(5, 0.0), (6, 0.02), (7, 0.04)]


def test_bare_frames_without_seconds_per_frame_are_an_error(tmp_path):
    p = make_export(tmp_path, some_frames(2), bare=True, spf=None)
    with pytest.raises(FormatError, match="no elapsed time"):
        summarize(p)


@pytest.mark.parametrize(
    "units,label", [("KPa", "kPa"), ("MPa", "MPa"), ("PSI", "psi"), ("raw", "raw")]
)
def test_units(tmp_path, units, label):
    h = read_header(make_export(tmp_path, some_frames(1), units=units))
    assert h.units == label and h.units_label == units


def test_kpa_with_saturation_pressure(tmp_path):
    frames = some_frames(2, integer=False)
    frames[1][1, 1] = 862.0
    p = make_export(tmp_path, frames, units="KPa", extra_header=["SATURATION_PRESSURE 862 KPa"])
    s = summarize(p)
    assert s.header.saturation == 862.0
    assert s.saturated_cells == 1
    # Raw Sums are counts; in kPa they cannot be compared with the cells
    assert s.raw_sum_ok is None and s.raw_sums_given == 2


def test_saturation_pressure_in_other_units_is_converted(tmp_path):
    h = read_header(
        make_export(
            tmp_path, some_frames(1), units="KPa", extra_header=["SATURATION_PRESSURE 125 PSI"]
        )
    )
    assert h.saturation == pytest.approx(125 * 6.894757, rel=1e-6)
    h = read_header(
        make_export(tmp_path, some_frames(1), units="PSI", extra_header=["SATURATION_PRESSURE 100"])
    )
    assert h.saturation == 100.0


@pytest.mark.parametrize(
    "spacing,mm",
    [
        ("0.127 centimeters", 1.27),
        ("1.27 mm", 1.27),
        ("0.05 inches", 1.27),
        ("2 millimeters", 2.0),
        ("0.1 in", 2.54),
    ],
)
def test_spacing_normalised_to_mm(tmp_path, spacing, mm):
    h = read_header(make_export(tmp_path, some_frames(1), spacing=spacing))
    assert h.row_spacing_mm == pytest.approx(mm) and h.col_spacing_mm == pytest.approx(mm)


def test_unknown_spacing_unit_is_an_error(tmp_path):
    with pytest.raises(FormatError, match="unit 'furlongs'") as e:
        read_header(make_export(tmp_path, some_frames(1), spacing="3 furlongs"))
    assert e.value.line == 6


def test_crlf_reads_like_lf(tmp_path):
    frames = some_frames(3)
    a = read_movie(make_export(tmp_path, frames, name="lf.csv"))
    b = read_movie(make_export(tmp_path, frames, name="crlf.csv", newline="\r\n"))
    assert (tmp_path / "crlf.csv").read_bytes().count(b"\r\n") > 10
    np.testing.assert_array_equal(a.cells, b.cells)
    np.testing.assert_array_equal(a.t_s, b.t_s)


def test_comments_block_unknown_keys_and_calibration_kept(tmp_path):
    extra = [
        "VersaPogoFsx 0",
        "MY_LAB_KEY some value",
        "COMMENTS:",
        "finger 3, sponge",
        "second line",
        "CALIBRATION_POINT_1 40.5 N",
        "SCALE_FACTOR 0.25",
        "NOISE_THRESHOLD 3",
    ]
    h = read_header(make_export(tmp_path, some_frames(1), extra_header=extra))
    assert h.comments == "finger 3, sponge\nsecond line"
    assert h.get("MY_LAB_KEY") == "some value" and h.get("VersaPogoFsx") == "0"
    assert h.calibration == {"CALIBRATION_POINT_1": "40.5 N", "SCALE_FACTOR": "0.25"}
    assert h.get("NOISE_THRESHOLD") == "3"


def test_raw_sum_mismatch_is_reported_and_strict_raises(tmp_path):
    frames = some_frames(3)
    sums = [float(np.nansum(f)) for f in frames]
    sums[1] += 7
    p = make_export(tmp_path, frames, raw_sums=sums)
    s = summarize(p)
    assert s.raw_sum_ok is False and s.raw_sum_mismatches == [2]
    with pytest.raises(FormatError, match="Raw Sum") as e:
        list(TekscanAsciiReader(p, strict_raw_sum=True))
    assert (
        e.value.line
        == (tmp_path / "x.csv")
        .read_text()
        .splitlines()
        .index(
            next(
                line
                for line in (tmp_path / "x.csv").read_text().splitlines()
                if line.startswith("Frame 2")
            )
        )
        + 1
    )


def test_spreadsheet_padding_with_commas_is_tolerated(tmp_path):
    p = make_export(tmp_path, some_frames(2))
    padded = "\n".join(line + ",,," if line else line for line in p.read_text().splitlines()) + "\n"
    q = tmp_path / "padded.csv"
    q.write_text(padded)
    np.testing.assert_array_equal(read_movie(p).cells, read_movie(q).cells)


# -- malformed files: the line and what was expected -----------------------------------------


def _edit(p: Path, lineno: int, new: str | None) -> Path:
    lines = p.read_text().splitlines()
    if new is None:
        del lines[lineno - 1]
    else:
        lines[lineno - 1] = new
    p.write_text("\n".join(lines) + "\n")
    return p


def _line_of(p: Path, prefix: str) -> int:
    return next(
        i for i, line in enumerate(p.read_text().splitlines(), 1) if line.startswith(prefix)
    )


def _error(p: Path) -> FormatError:
    with pytest.raises(FormatError) as e:
        summarize(p)
    assert e.value.path == str(p)
    return e.value


def test_missing_cell_names_the_line(tmp_path):
    p = make_export(tmp_path, some_frames(2))
    row = _line_of(p, "Frame 2") + 2
    _edit(p, row, ",".join(p.read_text().splitlines()[row - 1].split(",")[:-1]))
    e = _error(p)
    assert e.line == row and "expected 5 cells, found 4" in str(e)


def test_extra_cell_names_the_line(tmp_path):
    p = make_export(tmp_path, some_frames(2))
    row = _line_of(p, "Frame 1") + 3
    _edit(p, row, p.read_text().splitlines()[row - 1] + ",7")
    e = _error(p)
    assert e.line == row and "found 6" in str(e)


def test_missing_row(tmp_path):
    p = make_export(tmp_path, some_frames(2))
    row = _line_of(p, "Frame 1") + 4
    _edit(p, row, None)
    e = _error(p)
    assert e.line == row and "expected row 4 of 4" in str(e)


def test_extra_row(tmp_path):
    p = make_export(tmp_path, some_frames(2))
    row = _line_of(p, "Frame 1") + 4
    lines = p.read_text().splitlines()
    lines.insert(row, lines[row - 1])
    p.write_text("\n".join(lines) + "\n")
    e = _error(p)
    assert e.line == row + 1 and "too many rows" in str(e)


def test_bad_cell(tmp_path):
    p = make_export(tmp_path, some_frames(2))
    row = _line_of(p, "Frame 2") + 1
    cells = p.read_text().splitlines()[row - 1].split(",")
    cells[2] = "12x"
    _edit(p, row, ",".join(cells))
    e = _error(p)
    assert e.line == row and "cell 3" in str(e) and "'12x'" in str(e)


@pytest.mark.parametrize("token", ["nan", "inf", "1_0", "", "1.2.3", "--4"])
def test_cells_numpy_would_accept_or_reject_are_all_format_errors(tmp_path, token):
    p = make_export(tmp_path, some_frames(1))
    row = _line_of(p, "Frame 1") + 2
    cells = p.read_text().splitlines()[row - 1].split(",")
    cells[1] = token
    _edit(p, row, ",".join(cells))
    assert _error(p).line == row


def test_truncated_file(tmp_path):
    p = make_export(tmp_path, some_frames(3))
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-4]) + "\n")
    e = _error(p)
    assert "expected row" in str(e) and e.line == len(lines) - 3
    p.write_text("\n".join(lines[:-1]) + "\n")
    assert "closing '@@'" in str(_error(p))


def test_frame_numbers_checked_against_header(tmp_path):
    p = make_export(tmp_path, some_frames(2), start=5)
    _edit(p, _line_of(p, "START_FRAME"), "START_FRAME 4")
    e = _error(p)
    assert e.line == _line_of(p, "Frame 5") and "START_FRAME is 4" in str(e)
    p = make_export(tmp_path, some_frames(2), end_frame=3)
    e = _error(p)
    assert "END_FRAME is 3" in str(e) and e.line == _line_of(p, "@@")


def test_header_problems(tmp_path):
    p = make_export(tmp_path, some_frames(1))
    _edit(p, _line_of(p, "ROWS"), None)
    e = _error(p)
    assert "no ROWS" in str(e) and e.line == _line_of(p, "ASCII_DATA")
    p = make_export(tmp_path, some_frames(1))
    _edit(p, _line_of(p, "COLS"), "COLS many")
    assert _error(p).line == 5
    p = make_export(tmp_path, some_frames(1))
    _edit(p, _line_of(p, "ASCII_DATA"), None)
    assert "before 'ASCII_DATA @@'" in str(_error(p))
    p = make_export(tmp_path, some_frames(1))
    _edit(p, _line_of(p, "UNITS"), "UNITS furlongs")
    assert "UNITS 'furlongs'" in str(_error(p))
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    assert "ends inside the header" in str(_error(empty))


def test_text_after_the_end(tmp_path):
    p = make_export(tmp_path, some_frames(1))
    p.write_text(p.read_text() + "\nsomething else\n")
    e = _error(p)
    assert "after the closing '@@'" in str(e) and e.line == len(p.read_text().splitlines())


def test_cli_names_the_line_in_one_error_line(tmp_path):
    p = make_export(tmp_path, some_frames(2))
    row = _line_of(p, "Frame 2") + 2
    _edit(p, row, "1,2")
    res = CliRunner().invoke(cli, ["tekscan", "inspect", str(p)])
    assert res.exit_code == 1
    assert f"{p}:{row}:" in res.output and "Traceback" not in res.output


def test_cli_rich_summary_and_frame_option(tmp_path):
    p = make_export(tmp_path, some_frames(3))
    res = CliRunner().invoke(cli, ["tekscan", "inspect", str(p), "--frame", "2"])
    assert res.exit_code == 0, res.output
    assert "frame 2 at t" in res.output and "Raw Sum" in res.output
    res = CliRunner().invoke(cli, ["tekscan", "inspect", str(p), "--frame", "2", "--json"])
    cells = json.loads(res.output)["frame"]["cells"]
    assert cells[0][0] is None and len(cells) == 4 and len(cells[0]) == 5
    res = CliRunner().invoke(cli, ["tekscan", "inspect", str(p), "--frame", "9"])
    assert res.exit_code == 2 and "no frame 9" in res.output


# -- fuzzing: whatever the bytes, a FormatError or a result, never another exception -----------

_GOOD = None


def _good_text(tmp_path_factory) -> str:
    global _GOOD
    if _GOOD is None:
        _GOOD = make_export(
            tmp_path_factory.mktemp("fuzz"), some_frames(2, rows=3, cols=3)
        ).read_text()
    return _GOOD


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.text(
        alphabet=st.sampled_from(list("Frame 0123456789,.B@\n\r-eROWSCOL_ASCIIDAT:")), max_size=400
    )
)
def test_fuzz_random_text(tmp_path, text):
    p = tmp_path / "fuzz.csv"
    p.write_text(text, encoding="cp1252", errors="replace")
    try:
        summarize(p)
    except FormatError:
        pass


@settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_fuzz_mutated_valid_file(tmp_path, tmp_path_factory, data):
    good = _good_text(tmp_path_factory)
    text = good
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(text)))
        op = data.draw(st.sampled_from(["del", "ins", "dup"]))
        if op == "del":
            text = text[:i] + text[i + data.draw(st.integers(1, 20)) :]
        elif op == "ins":
            text = text[:i] + data.draw(st.text(max_size=5)) + text[i:]
        else:
            text = text[:i] + text[i : i + 30] + text[i:]
    p = tmp_path / "fuzz.csv"
    p.write_bytes(text.encode("utf-8", errors="replace"))
    try:
        summarize(p)
    except FormatError:
        pass


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_random_bytes(tmp_path_factory, blob):
    p = tmp_path_factory.mktemp("bytes") / "b.csv"
    p.write_bytes(blob)
    try:
        summarize(p)
    except FormatError:
        pass


_HEADER_KEYS = [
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
    "COMMENTS:",
    "ASCII_DATA",
    "Frame",
    "B,B",
]


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.tuples(st.sampled_from(_HEADER_KEYS), st.text(max_size=12)), max_size=8), st.data()
)
def test_fuzz_header_values_of_any_unicode(tmp_path_factory, pairs, data):
    good = _good_text(tmp_path_factory).splitlines()
    for key, value in pairs:
        i = data.draw(st.integers(0, len(good)))
        good.insert(i, f"{key} {value}")
    p = tmp_path_factory.mktemp("hdr") / "h.csv"
    p.write_text("\n".join(good) + "\n", encoding="utf-8", errors="surrogatepass")
    try:
        summarize(p)
    except FormatError:
        pass


# -- huge numbers: Python's int() refuses strings over 4300 digits with its own ValueError ------

_HUGE = "9" * 5000


@pytest.mark.parametrize(
    "old, new",
    [
        ("ROWS 3", f"ROWS {_HUGE}"),
        ("COLS 3", f"COLS {_HUGE}"),
        ("START_FRAME 1", f"START_FRAME {_HUGE}"),
        ("END_FRAME 2", f"END_FRAME {_HUGE}"),
        ("SECONDS_PER_FRAME 0.01", f"SECONDS_PER_FRAME {_HUGE}"),
        ("SECONDS_PER_FRAME 0.01", f"SECONDS_PER_FRAME 0.{_HUGE}"),
        ("Frame 1,", f"Frame {_HUGE},"),
        ("Frame 2,", f"Frame {_HUGE},"),
        ("Frame 1, 0,", f"Frame 1, {_HUGE},"),
        ("Raw Sum=,,", f"Raw Sum=,,{_HUGE}"),
    ],
)
def test_5000_digit_numbers_are_format_errors(tmp_path, old, new):
    text = make_export(tmp_path, some_frames(2, rows=3, cols=3)).read_text()
    assert old in text
    p = tmp_path / "huge.csv"
    p.write_text(text.replace(old, new, 1))
    try:
        summarize(p)
    except FormatError as exc:
        assert "huge.csv" in str(exc) and "\n" not in str(exc)
    res = CliRunner().invoke(cli, ["tekscan", "inspect", str(p)])
    assert res.exit_code in (0, 1), res.output
    assert "Traceback" not in res.output and "4300" not in res.output
    if res.exit_code == 1:
        assert "huge.csv" in res.output


def test_5000_digit_cell_is_not_a_crash(tmp_path):
    frames = some_frames(2, rows=3, cols=3)
    text = make_export(tmp_path, frames).read_text()
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("Frame 1")) + 2
    lines[i] = _HUGE + lines[i][lines[i].index(",") :]
    p = tmp_path / "cell.csv"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError):
        read_movie(p)
