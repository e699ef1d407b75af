"""Config values are finite and sane: NaN, infinities, deep nesting and values that must
agree with each other are one-line ConfigErrors at load time, never a traceback or a grasp.

The CLI cases run ``haptic collect --virtual --config bad.toml``: the virtual rig takes the
EP, timeouts and calibration from that file, so each bad value would otherwise reach an EP.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from haptic.cli import cli
from haptic.config import RigConfig, flatten, load_config, parse_config
from haptic.errors import ConfigError

HAPTIC = [sys.executable, "-m", "haptic"]

#: the Why list of issue 9: each of these passed every range check
WHY_CASES = [
    ("[ep]\nramp_s = nan\n", "ep.ramp_s"),  # an EP that never ends, torque on
    ("[ep]\npwm_max = nan\n", "ep.pwm_max"),  # a grasp with no squeeze written as good
    ("[ep]\ncontrol_hz = nan\n", "ep.control_hz"),
    ("[adc]\nrate_hz = nan\n", "adc.rate_hz"),
    ("[tekscan]\ntimeout_s = nan\n", "tekscan.timeout_s"),
    (
        "[servos]\nleft_zero_deg = nan\n",
        "servos.left_zero_deg",
    ),  # a traceback after the grasp was written
]


@pytest.mark.parametrize(
    "text, key",
    WHY_CASES
    + [
        ("[servos]\nright_zero_deg = -inf\n", "servos.right_zero_deg"),
        ("[ep]\nhold_s = inf\n", "ep.hold_s"),
        ("[adc.left]\ncounts_b = nan\n", "adc.left.counts_b"),
        ("[ep]\napproach_s = -nan\n", "ep.approach_s"),
    ],
)
def test_non_finite_floats_name_file_and_key(tmp_path, text, key):
    p = tmp_path / "rig.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    assert str(p) in msg and key in msg and "\n" not in msg
    assert "finite" in msg or "out of range" in msg


@pytest.mark.parametrize(
    "value",
    [
        "[" * 10_000 + "]" * 10_000,
        "{a = " * 10_000 + "1" + "}" * 10_000,
        "[{a = " * 3000 + "1" + "}]" * 3000,
    ],
)
def test_deep_nesting_is_a_config_error_naming_the_file(tmp_path, value):
    p = tmp_path / "deep.toml"
    p.write_text(f"[ep]\nramp_s = {value}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert str(p) in str(exc.value) and "nested too deeply" in str(exc.value)
    # and the command the issue names: one line, exit 1, no traceback
    r = CliRunner().invoke(cli, ["config", "show", "--config", str(p)])
    assert r.exit_code == 1 and not isinstance(r.exception, RecursionError), r.output
    assert r.output.count("\n") == 1 and str(p) in r.output


@pytest.mark.parametrize(
    "text, fragment",
    [
        (
            "[servos]\nbaudrate = 57600\n",
            "faster than the servo bus can go",
        ),  # 15 ms a step, 10 ms allowed
        ("[servos]\nbaudrate = 9600\n[ep]\ncontrol_hz = 20\n", "at most 11 Hz"),
        (
            "[adc]\nrate_hz = 1000\n",
            "does not fit adc.baudrate",
        ),  # 16-byte frames: 720 Hz at 115200
        ("[adc]\ntimeout_s = 50\n", "adc.timeout_s = 50 s is not shorter than the EP (46 s"),
        (
            "[ep]\nramp_s = 1\napproach_s = 0\n[tekscan]\ntimeout_s = 2\n",
            "tekscan.timeout_s = 2 s is not shorter",
        ),
        ("[adc]\nrate_hz = 1\ntimeout_s = 1\n", "under 2 sample periods"),
        ("[ep]\nramp_s = 0.2\n", "fewer than ep.kinesthetic_steps"),
        ("[adc.right]\ndeg_a = 10\ndeg_b = 10.5\n", "adc.right calibration points are too close"),
        (
            "[adc.left]\ncounts_a = 100\ncounts_b = 100.5\n",
            "adc.left calibration points are too close",
        ),
        ("[ep]\npwm_min = 0.5\npwm_max = 0.5\n", "must be below"),
    ],
)
def test_values_that_must_agree_are_checked_at_load(tmp_path, text, fragment):
    p = tmp_path / "rig.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert fragment in str(exc.value) and str(p) in str(exc.value) and "\n" not in str(exc.value)


def test_agreeing_values_still_load():
    cfg = parse_config(
        "[servos]\nbaudrate = 57600\n[ep]\ncontrol_hz = 50\n"
        "[tekscan]\nenabled = false\ntimeout_s = 60\n"
    )
    assert (
        cfg.ep.control_hz == 50 and cfg.tekscan.timeout_s == 60
    )  # a disabled stream has no timeout to agree
    assert parse_config("[ep]\nramp_s = 1e1\nhold_s = 0\n").ep.ramp_s == 10.0


def test_hostile_strings_and_keys_stay_one_line():
    for text, fragment in [
        ('[servos]\nport = "/dev/tty\\u0000USB0"\n', "control character"),
        ('[tekscan]\nhost = "' + "h" * 5000 + '"\n', "5000 characters"),
        ('"bad\\nkey" = 1\n', "unknown key 'bad\\nkey'"),
        ("[ep]\npwm_min = " + "9" * 400 + "\n", "out of range"),
        ("[ep]\npwm_min = [" + "1, " * 5000 + "1]\n", "has the wrong type"),
    ]:
        with pytest.raises(ConfigError) as exc:
            parse_config(text, "x.toml")
        msg = str(exc.value)
        assert (
            fragment in msg and "\n" not in msg and len(msg) < 400 and msg.startswith("x.toml: ")
        ), msg


@pytest.mark.parametrize(
    "text, key", WHY_CASES + [("[ep]\nramp_s = " + "[" * 10_000 + "]" * 10_000 + "\n", "deep")]
)
def test_collect_refuses_the_bad_config_before_any_grasp(tmp_path, text, key):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    d = tmp_path / "D"
    r = subprocess.run(
        HAPTIC
        + [
            "collect",
            "--object",
            "sponge",
            "--virtual",
            "--grasps",
            "1",
            "--ep-seconds",
            "2",
            "--yes",
            "--out",
            str(d),
            "--config",
            str(bad),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(bad) in lines[0], r.stderr
    assert key in lines[0] or (key == "deep" and "nested too deeply" in lines[0])
    assert not list(d.glob("**/*.h5")) if d.exists() else True


def test_config_init_cannot_write_is_one_line(tmp_path):
    r = CliRunner().invoke(cli, ["config", "init", str(tmp_path / "no" / "such" / "haptic.toml")])
    assert r.exit_code == 1 and "cannot write" in r.output and r.output.count("\n") == 1
    r = CliRunner().invoke(cli, ["config", "init", "-o", str(tmp_path / "h.toml")])
    assert r.exit_code == 0 and load_config(tmp_path / "h.toml") == RigConfig()


# -- random files only ever give a valid config or a ConfigError ---------------------------------

KNOWN_KEYS = sorted(flatten(RigConfig()))

floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 2.2e-308, 0.0, -0.0]),
    st.floats(min_value=-2000, max_value=70000),
)
ints = st.one_of(
    st.integers(), st.integers(min_value=-(10**40), max_value=10**40), st.integers(0, 5_000_000)
)
scalars = st.one_of(floats, ints, st.booleans(), st.text(max_size=40))
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=3)
    ),
    max_leaves=12,
)


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(
            v
        )  # a TOML basic string (a lone surrogate is invalid TOML: a ConfigError too)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"


@st.composite
def rig_files(draw) -> str:
    entries = draw(
        st.lists(
            st.tuples(st.one_of(st.sampled_from(KNOWN_KEYS), st.text(max_size=12)), values),
            max_size=8,
        )
    )
    tables: dict[str, list[str]] = {}
    for dotted, v in entries:
        table, _, key = dotted.rpartition(".")
        tables.setdefault(table, []).append(f"{json.dumps(key)} = {_toml(v)}")
    depth = draw(st.sampled_from([0, 0, 0, 50, 900, 1100, 5000]))
    if depth:
        tables.setdefault("ep", []).append("deep = " + "[" * depth + "]" * depth)
    out = []
    for table, lines in tables.items():
        if table:
            out.append("[" + ".".join(json.dumps(p) for p in table.split(".")) + "]")
        out += lines
    return "\n".join(out) + "\n"


def _loads_or_config_error(text: str) -> None:
    try:
        cfg = parse_config(text, "rand.toml")
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("rand.toml: ")
        return
    for key, v in flatten(cfg).items():
        if isinstance(v, float):
            assert math.isfinite(v), key


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rig_files())
def test_random_rig_files_give_a_config_or_a_config_error(text):
    _loads_or_config_error(text)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_random_text_gives_a_config_or_a_config_error(text):
    _loads_or_config_error(text)


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_in_a_file_give_a_config_or_a_config_error(data):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "haptic.toml"
        p.write_bytes(data)
        try:
            load_config(p)
        except ConfigError as exc:
            assert str(p) in str(exc) and "\n" not in str(exc)
