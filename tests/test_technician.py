"""What a technician expects of the CLI (issue 9, item 5): single keys at collect's prompts,
a calibrate that never writes a rehearsal into the real config and keeps its comments, names
checked before the EP, "did you mean", ``-o`` wherever a command writes.
"""

from __future__ import annotations

import io
import json
import os
import pty
import select
import subprocess
import sys
import termios
import threading
import time

import click
import pytest
from click.testing import CliRunner
from rich.console import Console

from haptic.acquisition.prompt import read_key
from haptic.cli import cli
from haptic.dataset.store import MAX_NAME_CHARS, DatasetStore
from haptic.dataset.synthetic import synthetic_grasp
from haptic.errors import DatasetError, UsageError

HAPTIC = [sys.executable, "-m", "haptic"]


def _run(args, timeout=120, **kw):
    return subprocess.run(HAPTIC + args, capture_output=True, text=True, timeout=timeout, **kw)


# -- single keys on a terminal, lines from a pipe ------------------------------------------------


class _KeysAfterPrompt(io.StringIO):
    """A console file that, once the prompt is shown, 'presses' keys on the terminal."""

    def __init__(self, master: int, keys: bytes, then=None) -> None:
        super().__init__()
        self.master, self.keys, self.then = master, keys, then

    def write(self, s: str) -> int:
        n = super().write(s)
        if "q stops" in s:
            if self.then is not None:  # e.g. Ctrl-C while the prompt waits
                then, self.then = self.then, None
                raise then
            if self.keys:
                os.write(self.master, self.keys)
                self.keys = b""
        return n


def _pty():
    master, slave = pty.openpty()
    return master, slave, os.fdopen(slave, "rb", buffering=0, closefd=False)


def _canonical(fd: int) -> bool:
    lflag = termios.tcgetattr(fd)[3]
    return bool(lflag & termios.ICANON) and bool(lflag & termios.ECHO)


@pytest.mark.parametrize(
    "typed, answer", [(b"r", "r"), (b"Q", "q"), (b"\r", ""), (b"\n", ""), (b"xz\x1b[Ar", "r")]
)
def test_a_key_answers_on_a_terminal_without_enter(typed, answer):
    master, slave, stream = _pty()
    try:
        assert _canonical(slave)
        out = _KeysAfterPrompt(master, typed)
        assert read_key(Console(file=out), "Enter records, q stops: ", stream=stream) == answer
        assert _canonical(slave)  # the terminal is as it was
    finally:
        os.close(master)
        os.close(slave)


def test_keys_pressed_before_the_prompt_do_not_count_and_ctrl_c_restores_the_terminal():
    master, slave, stream = _pty()
    try:
        os.write(master, b"\n")  # pressed during the EP: must not start the next grasp
        # a pty hands bytes to the terminal's input queue asynchronously: wait until it is there
        assert select.select([slave], [], [], 30)[0] == [slave]
        assert (
            read_key(Console(file=_KeysAfterPrompt(master, b"q")), "q stops: ", stream=stream)
            == "q"
        )
        with pytest.raises(KeyboardInterrupt):
            read_key(
                Console(file=_KeysAfterPrompt(master, b"", then=KeyboardInterrupt())),
                "q stops: ",
                stream=stream,
            )
        assert _canonical(slave)
        with pytest.raises(EOFError):  # Ctrl-D: nobody there, like a closed pipe
            read_key(Console(file=_KeysAfterPrompt(master, b"\x04")), "q stops: ", stream=stream)
        assert _canonical(slave)
    finally:
        os.close(master)
        os.close(slave)


def test_a_pipe_still_answers_with_lines():
    r, w = os.pipe()
    os.write(w, b"r\n")
    os.close(w)
    with os.fdopen(r, "r") as stream:
        console = Console(file=io.StringIO())
        import builtins

        orig = builtins.input
        builtins.input = lambda prompt="": stream.readline().rstrip(
            "\n"
        )  # what console.input calls
        try:
            assert read_key(console, "q stops: ", stream=stream) == "r"
        finally:
            builtins.input = orig


class _Stderr(threading.Thread):
    def __init__(self, pipe) -> None:
        super().__init__(daemon=True)
        self.pipe, self.text = pipe, ""

    def run(self) -> None:
        for chunk in iter(
            lambda: self.pipe.read1(4096) if hasattr(self.pipe, "read1") else self.pipe.read(1), b""
        ):
            self.text += chunk.decode("utf-8", "replace")

    def wait_for(self, needle: str, count: int, proc, timeout: float = 180.0) -> None:
        deadline = time.monotonic() + timeout
        while self.text.count(needle) < count:
            if proc.poll() is not None:
                raise AssertionError(f"collect ended early: {self.text}")
            if time.monotonic() > deadline:
                raise AssertionError(f"no prompt {count} within {timeout} s: {self.text[-2000:]}")
            time.sleep(0.05)


def test_collect_on_a_terminal_takes_single_keys(tmp_path):
    d = tmp_path / "D"
    master, slave = pty.openpty()
    proc = None
    try:
        proc = subprocess.Popen(
            HAPTIC
            + [
                "collect",
                "--object",
                "sponge",
                "--virtual",
                "--grasps",
                "3",
                "--ep-seconds",
                "1",
                "--out",
                str(d),
                "--json",
                "--seed",
                "2",
            ],
            stdin=slave,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        err = _Stderr(proc.stderr)
        err.start()
        prompt = "stops: "  # one word: rich may wrap the prompt line anywhere between words
        err.wait_for(prompt, 1, proc)
        os.write(master, b"\n\n")  # Enter records grasp 1; the second Enter is typed ahead
        err.wait_for(prompt, 2, proc)
        os.write(master, b"r")  # no Enter: grasp 1 again
        err.wait_for(prompt, 3, proc)
        os.write(master, b"q")  # no Enter: stop
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0, err.text
        summary = json.loads(out)
        # one grasp (the typed-ahead Enter was discarded at the next prompt), recorded again
        assert len(summary["written"]) == 1 and len(summary["rerecorded"]) == 1, summary
        assert summary["stopped"] == "stopped by the operator"
        assert _canonical(slave)  # collect left the terminal as it found it
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        os.close(master)
        os.close(slave)


# -- names checked before the EP ------------------------------------------------------------------


def test_a_long_object_label_is_refused_before_the_rig_starts(tmp_path):
    d = tmp_path / "D"
    r = _run(
        [
            "collect",
            "--object",
            "x" * 300,
            "--virtual",
            "--grasps",
            "1",
            "--ep-seconds",
            "2",
            "--yes",
            "--out",
            str(d),
        ]
    )
    assert r.returncode == 2, r.stderr
    assert (
        r.stderr.count("\n") == 1
        and f"at most {MAX_NAME_CHARS}" in r.stderr
        and "Traceback" not in r.stderr
    )
    assert "checking the rig" not in r.stdout + r.stderr  # nothing started, no EP run
    assert not list(d.glob("**/*.h5")) if d.exists() else True
    res = CliRunner().invoke(
        cli,
        [
            "collect",
            "--object",
            "sponge",
            "--operator",
            "o" * 101,
            "--virtual",
            "--yes",
            "--out",
            str(d),
        ],
    )
    assert res.exit_code == 2 and "--operator: the operator is 101 characters long" in res.output


def test_the_store_and_the_session_refuse_long_names_before_writing(tmp_path):
    store = DatasetStore(tmp_path / "D")
    g = synthetic_grasp("y" * (MAX_NAME_CHARS + 1))
    with pytest.raises(DatasetError, match="at most 100"):
        store.write(g)
    store.write(synthetic_grasp("y" * MAX_NAME_CHARS))  # the limit itself fits a file name
    from haptic.acquisition.profile import EpProfile
    from haptic.acquisition.session import run_session
    from haptic.config import EpConfig, RigConfig

    with pytest.raises(DatasetError, match="the operator is"):  # before any device is opened
        run_session(
            RigConfig(),
            store,
            label="sponge",
            grasps=1,
            profile=EpProfile.from_config(EpConfig()),
            source="virtual",
            operator="o" * 500,
            yes=True,
        )


# -- did you mean ---------------------------------------------------------------------------------


def test_a_typo_in_the_object_says_did_you_mean(tmp_path):
    res = CliRunner().invoke(
        cli, ["collect", "--object", "spnge", "--virtual", "--yes", "--out", str(tmp_path)]
    )
    assert (
        res.exit_code == 2 and "did you mean sponge" in res.output and "sponge_tube" in res.output
    )
    from haptic.virtual.catalog import get_object

    with pytest.raises(UsageError, match="did you mean tennis_ball"):
        get_object("tenis_ball")
    with pytest.raises(UsageError) as exc:
        get_object("zzzz")
    assert "did you mean" not in str(exc.value)
    res = CliRunner().invoke(cli, ["rig", "check", "--virtual", "--fault", "adc.stuk=1"])
    assert res.exit_code == 2 and "did you mean stuck" in res.output
    from haptic.config import parse_config
    from haptic.errors import ConfigError

    with pytest.raises(ConfigError, match="did you mean baudrate"):
        parse_config("[servos]\nbaud = 1000000\n")


# -- -o wherever a command writes -----------------------------------------------------------------

#: options that name what a command writes
WRITE_OPTIONS = {"--out", "--output", "--write", "--report"}


def _commands(group: click.Group, prefix: str = ""):
    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, f"{prefix}{name} ")
        else:
            yield prefix + name, cmd


def test_every_command_that_writes_takes_dash_o():
    writers = {}
    for name, cmd in _commands(cli):
        for p in cmd.params:
            # a path that must already exist is read (view --report shows what evaluate wrote)
            reads = isinstance(p.type, click.Path) and p.type.exists
            if isinstance(p, click.Option) and WRITE_OPTIONS & set(p.opts) and not reads:
                writers[name] = p.opts
    assert {
        "collect",
        "calibrate",
        "config init",
        "evaluate",
        "train",
        "import lhf",
        "pack",
        "show",
    } <= set(writers)
    missing = {n: opts for n, opts in writers.items() if "-o" not in opts}
    assert not missing, missing


def test_collect_takes_o_as_its_out(tmp_path):
    res = CliRunner().invoke(cli, ["collect", "--help"])
    assert "-o, --out, --output DIRECTORY" in res.output


# -- calibrate never writes a rehearsal unasked, and keeps the file's comments --------------------

COMMENTED = """# Lab rig B: described by hand, keep these notes
[servos]
left_zero_deg = 0.0  # zero measured 2026-03-01

[adc.left]
deg_b = 90   # the old 90 deg gauge
"""


def test_calibrate_virtual_writes_nothing_unless_told(tmp_path):
    real = tmp_path / "haptic.toml"
    real.write_text(COMMENTED)
    r = _run(["calibrate", "--virtual", "--yes", "--json"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["written"] is None and "deg_b = 45.0" in out["diff"]
    assert real.read_text() == COMMENTED and not (tmp_path / "haptic.toml.bak").exists()
    # asked at the prompt (Enter, Enter for the two steps): y writes it there
    r = _run(["calibrate", "--virtual"], cwd=tmp_path, input="\n\ny\n")
    assert r.returncode == 0, r.stderr
    shown = " ".join(r.stdout.split())  # rich wraps long lines
    assert "Write the virtual rig's calibration into" in shown and "? [y/N]" in shown
    assert "written to" in r.stdout and "deg_b = 45.0   # the old 90 deg gauge" in real.read_text()


def test_the_write_prompt_defaults_and_a_closed_stdin_means_no(monkeypatch):
    from haptic.commands.collect import _ask_yes_no

    console = Console(file=io.StringIO())
    for typed, default, want in (
        ("", False, False),
        ("", True, True),
        ("y", False, True),
        ("no", True, False),
    ):
        monkeypatch.setattr(console, "input", lambda prompt, typed=typed: typed)
        assert _ask_yes_no(console, "Write? [y/N] ", default=default) is want

    def closed(prompt):
        raise EOFError

    monkeypatch.setattr(console, "input", closed)
    assert _ask_yes_no(console, "Write? [Y/n] ", default=True) is False


def test_calibrate_edits_the_file_in_place_keeping_comments(tmp_path):
    target = tmp_path / "rig.toml"
    target.write_text(COMMENTED)
    r = _run(["calibrate", "--virtual", "--yes", "-o", str(target), "--json"])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["written"] == str(target)
    text = target.read_text()
    assert text.startswith("# Lab rig B: described by hand, keep these notes\n[servos]\n")
    assert (
        "left_zero_deg = 0.0  # zero measured 2026-03-01" in text
        or "# zero measured 2026-03-01" in text
    )
    assert "deg_b = 45.0   # the old 90 deg gauge" in text
    assert (tmp_path / "rig.toml.bak").read_text() == COMMENTED
    # the diff names exactly what changed, and the file loads with the new values
    assert (
        "-deg_b = 90   # the old 90 deg gauge" in out["diff"]
        and "+deg_b = 45.0   # the old 90 deg gauge" in out["diff"]
    )
    from haptic.config import load_config

    cfg = load_config(target)
    assert cfg.adc.left.deg_b == 45.0 and cfg.adc.right.deg_b == 45.0
    assert cfg.adc.right.counts_b == pytest.approx(512 + (3584 - 512) / 2, abs=3)


def test_edit_toml_keeps_every_other_byte_and_refuses_what_it_cannot_follow():
    from haptic.config import edit_toml, parse_config
    from haptic.errors import ConfigError

    text = COMMENTED + "\n[adc]   # the board\nrate_hz = 200\n"
    new = edit_toml(
        text, {"adc.left.deg_b": 45.0, "adc.right.counts_a": 600.0, "servos.right_zero_deg": 1.5}
    )
    assert new.startswith(
        COMMENTED.replace("deg_b = 90 ", "deg_b = 45.0 ").split("\n[adc.left]")[0]
    )
    assert (
        "deg_b = 45.0   # the old 90 deg gauge" in new
        and "[adc]   # the board\nrate_hz = 200\n" in new
    )
    cfg = parse_config(new)
    assert (cfg.adc.left.deg_b, cfg.adc.right.counts_a, cfg.servos.right_zero_deg) == (
        45.0,
        600.0,
        1.5,
    )
    with pytest.raises(ConfigError, match="cannot change adc.left.deg_b in place"):
        edit_toml("[adc]\nleft = {deg_b = 90.0}\n", {"adc.left.deg_b": 45.0}, "inline.toml")
    with pytest.raises(
        ConfigError, match="calibration points are too close"
    ):  # a failed calibration
        edit_toml("", {"adc.left.counts_a": 512.0, "adc.left.counts_b": 512.5}, "x.toml")


def test_calibrate_help_names_the_rules():
    text = CliRunner().invoke(cli, ["calibrate", "--help"]).output
    assert "-o, --write" in text and "comments" in text
