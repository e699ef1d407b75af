"""The Tekscan export reader in bounded time and memory: long numbers, huge frames, the picture.

No timing is asserted: a quadratic parser on a 2 MB field needs hours, so the generous
timeout of the subprocess only catches a hang; memory is the child's peak RSS.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from _peak import LAUNCHER
from click.testing import CliRunner
from test_tekscan_ascii import make_export, some_frames

from haptic.cli import cli
from haptic.drivers import tekscan_ascii as T
from haptic.errors import FormatError

_LONG = "1" * 2_000_000 + "x"

#: (what is replaced, by what): every place the reader parses a number
_PLACES = {
    "seconds_per_frame": ("SECONDS_PER_FRAME 0.01", f"SECONDS_PER_FRAME {_LONG}"),
    "saturation": ("UNITS kPa", f"UNITS kPa\nSATURATION_PRESSURE {_LONG} kPa"),
    "spacing": ("ROW_SPACING 0.127 centimeters", f"ROW_SPACING {_LONG} centimeters"),
    "elapsed": ("Frame 1, 0,", f"Frame 1, {_LONG},"),
    "raw_sum": ("Raw Sum=,,", f"Raw Sum=,,{_LONG}"),
    "frame_number": ("Frame 2,", f"Frame {_LONG},"),
    "cell": ("\nB,", f"\n{_LONG},"),
}

_CHILD = """
import json, sys
from haptic.drivers.tekscan_ascii import summarize
from haptic.errors import FormatError
out = {}
for p in sys.argv[1:]:
    try:
        summarize(p)
        out[p] = "read"
    except FormatError as exc:
        out[p] = str(exc)
print(json.dumps(out))
"""


def test_two_megabyte_numbers_are_refused_in_linear_time_and_bounded_memory(tmp_path):
    text = make_export(tmp_path, some_frames(2, rows=3, cols=3), units="kPa").read_text()
    paths = []
    for name, (old, new) in _PLACES.items():
        assert old in text, name
        p = tmp_path / f"{name}.csv"
        p.write_text(text.replace(old, new, 1))
        paths.append(str(p))
    # generous: a linear parser needs well under a second per file; the quadratic one
    # needed 75 s for 40 000 digits, so 2 000 000 would take days
    peak_file = tmp_path / "peak"  # see tests/_peak.py
    res = subprocess.run(
        [sys.executable, "-c", LAUNCHER, str(peak_file), sys.executable, "-c", _CHILD, *paths],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    got = json.loads(res.stdout)
    for p in paths:
        assert got[p] != "read" and p in got[p] and "\n" not in got[p], (p, got[p][:200])
        assert len(got[p]) < 400  # the error quotes the number clipped, not whole
    peak_bytes = int(peak_file.read_text())
    assert peak_bytes < 1e9


def test_long_numbers_are_named_for_what_they_are(tmp_path):
    text = make_export(tmp_path, some_frames(2, rows=3, cols=3)).read_text()
    p = tmp_path / "spf.csv"
    p.write_text(text.replace("SECONDS_PER_FRAME 0.01", "SECONDS_PER_FRAME 0." + "1" * 100))
    with pytest.raises(FormatError, match=f"at most {T.MAX_NUMBER_CHARS}"):
        T.read_header(p)
    # a long but ordinary number still reads
    p.write_text(text.replace("SECONDS_PER_FRAME 0.01", "SECONDS_PER_FRAME 0.0100000000000"))
    assert T.read_header(p).seconds_per_frame == pytest.approx(0.01)


@pytest.mark.parametrize("rows, cols", [(2000, 2000), (T.MAX_ROWS + 1, 1), (1, T.MAX_COLS + 1)])
def test_a_frame_beyond_the_limits_is_refused_from_the_header(tmp_path, rows, cols):
    text = make_export(tmp_path, some_frames(1, rows=2, cols=2)).read_text()
    p = tmp_path / "huge.csv"
    p.write_text(text.replace("ROWS 2", f"ROWS {rows}").replace("COLS 2", f"COLS {cols}"))
    with pytest.raises(FormatError) as exc:
        T.read_header(p)
    assert "huge.csv" in str(exc.value) and ("ROWS" in str(exc.value) or "COLS" in str(exc.value))
    res = CliRunner().invoke(cli, ["tekscan", "inspect", str(p)])
    assert res.exit_code == 1 and len(res.output.strip().splitlines()) == 1, res.output


def test_a_frame_at_the_limit_is_read_and_pictured_in_blocks(tmp_path):
    rows, cols = 256, T.MAX_SENSELS // 256
    f = np.zeros((rows, cols))
    f[200, 900] = 50.0  # the one hot cell
    f[:, :16] = np.nan  # a masked strip, wider than a block
    p = make_export(tmp_path, [f], name="big.csv")
    res = CliRunner().invoke(cli, ["tekscan", "inspect", str(p)])
    assert res.exit_code == 0, res.output[-2000:]
    lines = res.output.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("(each character")) + 1
    picture = lines[start:]
    picture = picture[: next((i for i, ln in enumerate(picture) if not ln), len(picture))]
    r_step, c_step = -(-rows // 48), -(-cols // 76)
    assert f"{r_step} x {c_step} sensels" in lines[start - 1]
    assert len(picture) == -(-rows // r_step) and {len(ln) for ln in picture} == {
        -(-cols // c_step)
    }
    # the hot cell is the one bright character, in its block; the masked strip is dots
    hot = [(r, c) for r, ln in enumerate(picture) for c, ch in enumerate(ln) if ch == "@"]
    assert hot == [(200 // r_step, 900 // c_step)]
    assert all(ln[0] == "\u00b7" for ln in picture)


def test_an_export_of_more_frames_than_the_reader_takes_is_one_line(tmp_path, monkeypatch):
    p = make_export(tmp_path, some_frames(6, rows=2, cols=2), name="long.csv")
    monkeypatch.setattr(T, "MAX_FRAMES", 5)
    res = CliRunner().invoke(cli, ["tekscan", "inspect", str(p)])
    assert res.exit_code == 1 and len(res.output.strip().splitlines()) == 1, res.output
    assert "long.csv" in res.output and "more than 5 frames" in res.output
    monkeypatch.setattr(T, "MAX_FRAMES", 6)
    assert CliRunner().invoke(cli, ["tekscan", "inspect", str(p)]).exit_code == 0
