import subprocess
import sys

from click.testing import CliRunner

from haptic import __version__
from haptic.cli import cli


def test_help_and_version():
    r = CliRunner().invoke(cli, ["--help"])
    assert r.exit_code == 0 and "exploratory procedure" in r.output
    r = CliRunner().invoke(cli, ["--version"])
    assert r.exit_code == 0 and __version__ in r.output


def test_error_is_one_line_exit_1(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[servos]\nleft_id = 999\n")
    p = subprocess.run(
        [sys.executable, "-m", "haptic", "config", "show", "--config", str(bad)],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "servos.left_id" in p.stderr


def test_debug_shows_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[servos]\nleft_id = 999\n")
    p = subprocess.run(
        [sys.executable, "-m", "haptic", "--debug", "config", "show", "--config", str(bad)],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 1 and "Traceback" in p.stderr


def test_usage_error_exit_2():
    r = CliRunner().invoke(cli, ["config", "show", "--nope"])
    assert r.exit_code == 2
