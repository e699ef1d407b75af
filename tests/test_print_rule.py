"""One rule for printing: text from a file, a device or a command line is shown, never obeyed.

Hostile strings (rich markup, a terminal escape, a carriage return, 10,000 characters) go in
as labels, session ids, operators, sources, a bundle's class names and preset, a Tekscan
export's sensor type, comments and calibration, a config value and command-line values;
every printing command must exit as documented, print no traceback, show the text literally
(``[/]``, ``\\x1b[2J``) and never pass a control character to the terminal.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
from _classify_toy import toy_arrays, write_dataset
from click.testing import CliRunner

from haptic.cli import cli
from haptic.text import clean, markup, one_line, unsafe_char

MARKUP = ["[/]", "[bold]x", "[red]OK[/red]", "[link=http://example.org]here"]
ESC = "\x1b[2J"
LONG = "y" * 10_000
#: what no output may hold: ESC, CR, NUL, a bidi override
RAW = ("\x1b", "\r", "\x00", "\u202e")


def _clean_output(text: str) -> None:
    assert "Traceback" not in text, text[-2000:]
    for ch in RAW:
        assert ch not in text, (ch, text[-2000:])


def _run(args, code=0):
    res = CliRunner().invoke(cli, [str(a) for a in args])
    out = res.stdout + res.stderr
    assert res.exception is None or isinstance(res.exception, SystemExit), out[-2000:]
    assert res.exit_code == code, (args, res.exit_code, out[-2000:])
    _clean_output(out)
    return out


def _set_attrs(path: Path, **attrs) -> None:
    with h5py.File(path, "r+") as f:
        for k, v in attrs.items():
            f.attrs[k] = v


@pytest.fixture(scope="module")
def tiny_preset():
    from _hostile import _tiny_preset

    return _tiny_preset()


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    """A dataset whose labels, session ids and operators are markup or 10,000 characters long
    (printable: every reader takes them), one whose label holds control characters (no reader
    takes it), and a pack of the first."""
    root = tmp_path_factory.mktemp("print")
    d = root / "markup"
    a = toy_arrays(3, 3, seed=2)
    write_dataset(a, d)
    labels = {"obj0": MARKUP[0], "obj1": MARKUP[1], "obj2": LONG}
    files = sorted(d.glob("*.h5"))
    for i, p in enumerate(files):
        with h5py.File(p, "r") as f:
            old = f.attrs["label"]
            old = old.decode() if isinstance(old, bytes) else str(old)
        _set_attrs(
            p,
            label=labels[old],
            session_id=MARKUP[2] if i % 2 else LONG,
            operator=MARKUP[3],
        )
    ctl = root / "control"
    write_dataset(toy_arrays(2, 2, seed=4), ctl)
    for p, label in zip(
        sorted(ctl.glob("*.h5")), [ESC, "a\rb", "c1\x9b", "\u202eevil"], strict=True
    ):
        _set_attrs(p, label=label, session_id=ESC)
    packed = root / "markup.h5"
    _run(["pack", d, "-o", packed])
    return {"root": root, "dir": d, "ctl": ctl, "pack": packed}


@pytest.fixture(scope="module")
def bundle(hostile, tiny_preset):
    """A bundle trained on the markup labels, and a copy whose preset and haptic version are
    hostile text (10 MB of it)."""
    import torch
    from _sealed import torch_save_sealed

    from haptic.classify import presets

    mp = pytest.MonkeyPatch()
    mp.setattr(presets, "get_preset", lambda name: tiny_preset)
    # a bundle holds names of at most 4096 characters: the long label is cut for this one
    src = hostile["root"] / "bundle-data"
    shutil.copytree(hostile["dir"], src)
    for p in src.glob("*.h5"):
        with h5py.File(p, "r") as f:
            long = len(str(f.attrs["label"])) > 4096
        if long:
            _set_attrs(p, label=LONG[:4000])
    try:
        good = hostile["root"] / "m.pt"
        _run(["train", src, "-o", good])
    finally:
        mp.undo()
    st = torch.load(good, weights_only=True)
    st["preset"] = "[/]" + ESC
    st["haptic_version"] = ESC + "[bold]" + "9" * 4000  # just under the load limit
    forged = hostile["root"] / "forged.pt"
    torch_save_sealed(st, forged)
    st["haptic_version"] = "9" * 10_000_000  # over it: refused before anything prints it
    huge = hostile["root"] / "huge.pt"
    torch_save_sealed(st, huge)
    return good, forged, huge


# --------------------------------------------------------------------------- the helper
def test_clean_escapes_controls_and_shortens():
    assert clean("[/]") == "[/]"
    assert clean(ESC) == "\\x1b[2J"
    assert clean("a\rb\nc\td") == "a\\rb\\nc\\td"
    assert clean("\x00\x7f\x9b\u202e\u2066") == "\\x00\\x7f\\x9b\\u202e\\u2066"
    short = clean(LONG)
    assert short.startswith("y" * 200) and short.endswith("... (10000 characters)")
    assert len(short) < 250
    assert clean("ok é ü 物") == "ok é ü 物"  # printable text stays as it is
    assert unsafe_char("fine") is None and unsafe_char("a\u202eb") == "\u202e"
    assert one_line("a\n  b\r c") == "a b\\r c"


def test_markup_is_shown_literally():
    from rich.console import Console

    con = Console(record=True, width=200, color_system=None)
    for s in [*MARKUP, ESC, "\\[/]", "x\\"]:
        con.print(f"[bold]{markup(s)}[/]")
    text = con.export_text()
    for s in MARKUP:
        assert s in text
    assert "\\x1b[2J" in text and "\x1b" not in text


# --------------------------------------------------------------------------- dataset commands
def test_info_shows_labels_sessions_and_grasps_literally(hostile):
    for target in (hostile["dir"], hostile["pack"]):
        out = _run(["info", target, "--grasps"])
        assert MARKUP[0] in out and MARKUP[1] in out
        assert "(10000 characters)" in out and LONG not in out
    out = _run(["info", hostile["ctl"], "--grasps"])
    assert "\\x1b[2J" in out


def test_validate_flags_control_characters_in_names(hostile):
    out = _run(["validate", hostile["ctl"], "--all"], code=1)
    assert "[name.control]" in out and "\\x1b" in out and "\\x9b" in out and "\\u202e" in out
    out = _run(["validate", hostile["dir"]])  # markup and length are not errors
    assert "name.control" not in out


def test_show_draws_a_long_markup_label(hostile, tmp_path):
    files = sorted(hostile["dir"].glob("*.h5"))
    for p in (files[0], files[-1]):  # "[/]" and the 10,000-character label
        out = _run(["show", hostile["dir"], p.name, "-o", tmp_path / "g.png"])
        assert (tmp_path / "g.png").stat().st_size > 0
        assert "(10000 characters)" in out or "[/]" in out
    _run(["show", hostile["pack"], "", "-o", tmp_path / "p.png"])
    out = _run(["show", hostile["dir"], ESC, "-o", tmp_path / "x.png"], code=1)
    assert "\\x1b[2J" in out
    out = _run(["show", hostile["ctl"], "-o", tmp_path / "c.png"])  # drawn, named escaped
    assert "\\x1b[2J" in out


def test_figure_titles_are_shortened_and_not_mathtext(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from haptic.dataset.figure import grasp_figure
    from haptic.dataset.synthetic import synthetic_grasp

    titles = []
    suptitle = Figure.suptitle

    def recorded(self, t, **kw):
        titles.append(t)
        return suptitle(self, t, **kw)

    monkeypatch.setattr(Figure, "suptitle", recorded)
    g = synthetic_grasp("obj", seed=0, ep_s=1.0)
    g.label = r"$\frac{$" + "z" * 500_000  # mathtext that does not parse, and very long
    g.session_id = ESC
    assert grasp_figure(g, tmp_path / "f.png").stat().st_size > 0
    (title,) = titles
    assert len(title) < 400 and "(500008 characters)" in title and "\\x1b[2J" in title


def test_pack_export_and_clean_print_plain_lines(hostile, tmp_path):
    out = _run(["pack", hostile["ctl"], "-o", tmp_path / "c.h5"], code=1)
    assert "name.control" in out
    out = _run(["pack", hostile["ctl"], "-o", tmp_path / "c.h5", "--skip-invalid"], code=1)
    _run(["clean", hostile["dir"]])
    out = _run(["export", hostile["dir"], "-o", tmp_path / "e"], code=1)  # not a folder name
    assert "[/]" in out or "[bold]x" in out
    src = tmp_path / "lhf"
    (src / "Kinesthetic-Data" / f"a{ESC}[bold]_").mkdir(parents=True)
    (src / "Tactile_Data_Norm").mkdir()
    out = _run(["import", "lhf", src, "-o", tmp_path / "imported"])
    assert "a\\x1b[2J[bold]_" in out


# --------------------------------------------------------------------------- classify commands
def test_predict_shows_labels_and_class_names_literally(hostile, bundle):
    good, _ = bundle
    for target in (hostile["dir"], hostile["pack"]):
        out = _run(["predict", good, target])
        assert MARKUP[0] in out and MARKUP[1] in out
        assert LONG not in out
    out = _run(["predict", good, hostile["ctl"]], code=1)
    assert "name.control" in out


def test_model_info_shows_the_bundle_text_literally_and_quickly(bundle):
    good, forged, huge = bundle
    out = _run(["model", "info", good])
    assert MARKUP[0] in out and MARKUP[1] in out and "(4000 characters)" in out
    out = _run(["model", "info", forged])
    assert "[/]\\x1b[2J" in out and "(4010 characters)" in out
    assert len(out) < 5000  # the long version string is shortened, not printed whole
    out = _run(["model", "info", huge], code=1)
    assert len(out.strip().splitlines()) == 1 and "haptic_version" in out


def test_train_refuses_a_label_longer_than_a_bundle_holds(hostile, tmp_path):
    out = _run(["train", hostile["dir"], "-o", tmp_path / "m.pt"], code=1)
    assert len(out.strip().splitlines()) == 1 and "4096" in out
    assert not (tmp_path / "m.pt").exists()


def test_evaluate_prints_labels_literally(hostile, tiny_preset, monkeypatch):
    from haptic.classify import presets

    monkeypatch.setattr(presets, "get_preset", lambda name: tiny_preset)
    out = _run(["evaluate", hostile["dir"], "--repeats", "1", "--test-share", "0.4"])
    assert "lowest recall" in out and ("[/]" in out or "[bold]x" in out)


# --------------------------------------------------------------------------- other printers
def test_tekscan_inspect_shows_the_export_text_literally(tmp_path):
    lines = [
        "DATA_TYPE MOVIE",
        f"SENSOR_TYPE [/]{ESC}",
        "ROWS 2",
        "COLS 2",
        "SECONDS_PER_FRAME 0.1",
        "START_FRAME 1",
        "END_FRAME 1",
        "UNITS raw",
        "COMMENTS:",
        f"[red]OK[/red] {ESC} " + "c" * 10_000,
        f"CALIBRATION_POINT_1 [bold]40 {ESC}",
        "ASCII_DATA @@",
        "",
        "Frame 1, 0,, 12/2/2019 6:21:52.34PM,,,Raw Sum=,,10",
        "1,2",
        "3,4",
        "",
        "@@",
    ]
    p = tmp_path / "x.csv"
    p.write_bytes(("\n".join(lines) + "\n").encode("cp1252"))
    out = _run(["tekscan", "inspect", p])
    assert "[/]\\x1b[2J" in out and "[red]OK[/red]" in out and "[bold]40" in out
    assert "characters)" in out


def test_config_show_and_command_line_values(tmp_path):
    cfg = tmp_path / "h.toml"
    cfg.write_text('[tekscan]\nhost = "[/][bold]x"\n', encoding="utf-8")
    out = _run(["config", "show", "--config", cfg])
    assert "[/][bold]x" in out
    cfg.write_text('[tekscan]\nhost = "[/]\\u001b[2J"\n', encoding="utf-8")
    out = _run(["config", "show", "--config", cfg], code=1)  # refused, in one line
    assert out.count("\n") == 1
    # values typed on the command line, refused
    out = _run(["collect", "--object", ESC, "--virtual", "--yes", "-o", tmp_path / "d"], code=2)
    assert "\\x1b" in out
    out = _run(["info", tmp_path / ("[/]" + ESC)], code=2)
    assert "[/]" in out
    out = _run(["info", tmp_path / ("[bold]" + ESC + LONG)], code=2)
    assert "[bold]\\x1b[2J" in out
    out = _run(["model", "info", tmp_path / ("[bold]" + ESC)], code=1)
    assert "[bold]\\x1b[2J" in out


def test_rig_check_table_and_live_view_show_device_text_literally():
    from rich.console import Console

    from haptic.acquisition.live import LiveView
    from haptic.acquisition.profile import EpProfile
    from haptic.acquisition.rig_check import CheckResult
    from haptic.acquisition.session import new_summary, print_summary
    from haptic.commands import _render

    con = Console(record=True, width=160, color_system=None)
    from haptic.config import RigConfig

    profile = EpProfile.from_config(RigConfig().ep)
    view = LiveView(con, profile, f"{MARKUP[0]}{ESC}: grasp 1/2", rates_hz={})
    con.print(view)
    s = new_summary(MARKUP[0] + ESC, 2)
    s.stopped = f"[bold]stopped {ESC}"
    print_summary(con, s, Path("[/]out"))
    text = con.export_text()
    assert "[/]\\x1b[2J: grasp 1/2" in text and "[bold]stopped \\x1b[2J" in text
    _clean_output(text)

    results = [CheckResult("tekscan", "sensor", "fail", f"[/]{ESC}", "[red]OK[/red]")]
    capture = Console(record=True, width=160, color_system=None)
    import rich.console

    mp = pytest.MonkeyPatch()
    mp.setattr(rich.console, "Console", lambda *a, **k: capture)
    try:
        _render.print_check_table(f"rig {ESC}", results, False)
    finally:
        mp.undo()
    text = capture.export_text()
    assert "[/]\\x1b[2J" in text and "[red]OK[/red]" in text
    _clean_output(text)


def test_log_lines_show_file_text_escaped(monkeypatch, capsys):
    import logging

    from haptic.log import setup

    monkeypatch.setenv("HAPTIC_LOG", "")
    root = logging.getLogger("haptic")
    before, level = list(root.handlers), root.level
    try:
        setup(1)
        logging.getLogger("haptic.test").info("skipped %s: %s", ESC + "[/]", "line\r\nend")
    finally:
        for h in [h for h in root.handlers if h not in before]:
            root.removeHandler(h)
        root.setLevel(level)
    err = capsys.readouterr().err
    assert "skipped \\x1b[2J[/]: line\\r\\nend" in err
    _clean_output(err)


# --------------------------------------------------------------------------- a real terminal
def test_a_real_process_never_writes_control_characters(hostile):
    """Outside click's runner: the bytes that reach the terminal (here, pipes)."""
    exe = Path(sys.executable).with_name("haptic")
    for args, code in (
        (["validate", hostile["ctl"], "--all"], 1),
        (["info", hostile["ctl"], "--grasps"], 0),
        (["show", hostile["dir"], ESC], 1),
    ):
        p = subprocess.run(
            [str(exe), *map(str, args)], capture_output=True, timeout=300, env=dict(os.environ)
        )
        out = p.stdout + p.stderr
        assert p.returncode == code, out[-2000:]
        assert b"Traceback" not in out and b"\x1b" not in out and b"\r" not in out
        assert b"\\x1b[2J" in out


# --------------------------------------------------------------------------- parallel workers
def _noisy(preset):
    """Unpickled in a worker: what a library printing to stdout there does."""
    print("}")
    sys.stdout.flush()
    os.write(1, b"}\n")
    return preset


class _Noisy:
    def __init__(self, preset) -> None:
        self.preset = preset

    def __reduce__(self):
        return (_noisy, (self.preset,))


def test_a_worker_never_writes_into_the_parents_stdout(tiny_preset, capfd):
    """``evaluate --jobs N --json`` prints one JSON object on stdout: a worker's output
    (Python's or a C library's, on fd 1) must not land in it."""
    from haptic.classify.parallel import run_local
    from haptic.classify.protocol import SplitPlan, SplitSpec

    a = toy_arrays(2, 3, seed=1)
    plan = SplitPlan(a, SplitSpec("paper", train_per_class=2))
    reps = run_local(a, _Noisy(tiny_preset), plan, [0], jobs=1, threads=1)
    assert len(reps) == 1
    out, err = capfd.readouterr()
    assert "}" not in out
    assert err.count("}") >= 2  # shown, on stderr
