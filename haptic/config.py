"""The rig description: ``haptic.toml`` loaded into typed, validated dataclasses.

Lookup order for the file: ``--config`` on the command line, then ``$HAPTIC_CONFIG``,
then ``./haptic.toml``, then ``<user config dir>/haptic/haptic.toml``. Missing keys take
their defaults; unknown keys, wrong types and out-of-range values are errors that name
the file, the key and what is allowed. Every value remembers where it came from, which
``haptic config show`` prints.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import reprlib
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_type_hints

from .drivers.dxl_registers import PWM_FULL_SCALE
from .errors import ConfigError, did_you_mean

ENV_VAR = "HAPTIC_CONFIG"
FILE_NAME = "haptic.toml"

#: every value in an error message is shown this short, so that a hostile file (a huge
#: string, an array nested thousands deep) still gives a one-line message
_SHOW = reprlib.Repr()
_SHOW.maxstring, _SHOW.maxother, _SHOW.maxlevel, _SHOW.maxlist, _SHOW.maxdict = 60, 60, 2, 4, 4
#: longest string value: a serial port or a host name is far shorter; a longer one is a mistake
MAX_STRING_CHARS = 1024


def _opt(
    default: Any,
    help: str,
    *,
    min: float | None = None,
    max: float | None = None,
    choices: tuple | None = None,
) -> Any:
    return field(
        default=default, metadata={"help": help, "min": min, "max": max, "choices": choices}
    )


@dataclass(frozen=True)
class ServoConfig:
    """The Dynamixel XL430-W250 bus of the two actuated fingers."""

    port: str | None = _opt(
        None,
        "serial port of the U2D2 / USB-RS485 adapter, e.g. /dev/ttyUSB0, "
        "or virtual:// for the virtual twin (docs/devices.md)",
    )
    baudrate: int = _opt(
        1_000_000,
        "bus baud rate (the servos' Baud Rate register must match)",
        choices=(9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000),
    )
    left_id: int = _opt(1, "Dynamixel id of the left actuated finger", min=0, max=252)
    right_id: int = _opt(2, "Dynamixel id of the right actuated finger", min=0, max=252)
    pwm_limit: int = _opt(
        PWM_FULL_SCALE,
        f"PWM Limit register (36) written at set-up, {PWM_FULL_SCALE} = 100 %",
        min=0,
        max=PWM_FULL_SCALE,
    )
    retries: int = _opt(
        3, "retries of one transaction after an RX timeout or corrupt packet", min=0, max=20
    )
    left_zero_deg: float = _opt(
        0.0, "left servo reading (deg) with the finger fully open", min=-1e6, max=1e6
    )
    right_zero_deg: float = _opt(
        0.0, "right servo reading (deg) with the finger fully open", min=-1e6, max=1e6
    )

    @property
    def ids(self) -> tuple[int, int]:
        return (self.left_id, self.right_id)


@dataclass(frozen=True)
class ChannelCalibration:
    """Two-point calibration of one potentiometer: counts at two known angles."""

    counts_a: float = _opt(512.0, "ADC counts at the first calibration angle", min=0, max=65535)
    deg_a: float = _opt(
        0.0, "first calibration angle (deg), usually the finger open", min=-360, max=360
    )
    counts_b: float = _opt(3584.0, "ADC counts at the second calibration angle", min=0, max=65535)
    deg_b: float = _opt(
        90.0, "second calibration angle (deg), the finger closed on a gauge", min=-360, max=360
    )


@dataclass(frozen=True)
class AdcConfig:
    """The microcontroller board that reads the two distal-joint potentiometers."""

    port: str | None = _opt(
        None,
        "serial port or pyserial URL of the ADC board, e.g. /dev/ttyACM0, "
        "spy:///dev/ttyACM0 (hexdump the traffic), virtual://",
    )
    baudrate: int = _opt(115_200, "serial baud rate of the ADC board", min=9600, max=4_000_000)
    rate_hz: float = _opt(200.0, "sampling rate asked of the board", min=1, max=5000)
    timeout_s: float = _opt(
        1.0, "seconds without a valid frame before the stream counts as stopped", min=0.01, max=60
    )
    left: ChannelCalibration = field(
        default_factory=ChannelCalibration, metadata={"help": "calibration of theta_2l (channel 0)"}
    )
    right: ChannelCalibration = field(
        default_factory=ChannelCalibration, metadata={"help": "calibration of theta_2r (channel 1)"}
    )


@dataclass(frozen=True)
class TekscanConfig:
    """The Tekscan 6077 sensor on the fixed finger, served by the bridge on its Windows PC."""

    enabled: bool = _opt(True, "record tactile frames (false: a kinesthetic-only rig)")
    host: str | None = _opt(
        None, "host of the Tekscan bridge, e.g. 192.168.1.20, or tcp://HOST:PORT, or virtual://"
    )
    port: int = _opt(47001, "TCP port of the Tekscan bridge", min=1, max=65535)
    timeout_s: float = _opt(
        2.0, "seconds without a frame before the stream counts as stopped", min=0.01, max=60
    )
    rows: int = _opt(28, "sensel rows of the sensor", min=1, max=1024)
    cols: int = _opt(50, "sensel columns of the sensor", min=1, max=1024)


@dataclass(frozen=True)
class EpConfig:
    """The squeeze-and-release exploratory procedure."""

    pwm_min: float = _opt(
        0.05, f"lowest PWM of the triangle, as a fraction of {PWM_FULL_SCALE}", min=0.0, max=1.0
    )
    pwm_max: float = _opt(
        0.90, f"highest PWM of the triangle, as a fraction of {PWM_FULL_SCALE}", min=0.0, max=1.0
    )
    ramp_s: float = _opt(
        20.0,
        "seconds of each ramp (up, then down); the squeeze lasts about 2 x ramp_s",
        min=0.1,
        max=600,
    )
    hold_s: float = _opt(0.0, "seconds held at pwm_max between the ramps", min=0.0, max=600)
    approach_s: float = _opt(
        6.0,
        "seconds at pwm_min before the up ramp, for the fingers to close onto the object",
        min=0.0,
        max=600,
    )
    control_hz: float = _opt(100.0, "control and servo sampling rate", min=1.0, max=1000.0)
    kinesthetic_steps: int = _opt(41, "kinesthetic samples per resampled grasp", min=2, max=10000)
    tactile_steps: int = _opt(21, "tactile frames per resampled grasp", min=2, max=10000)


@dataclass(frozen=True)
class RigConfig:
    servos: ServoConfig = field(default_factory=ServoConfig)
    adc: AdcConfig = field(default_factory=AdcConfig)
    tekscan: TekscanConfig = field(default_factory=TekscanConfig)
    ep: EpConfig = field(default_factory=EpConfig)
    #: the file it was read from, or None when every value is a default
    path: Path | None = field(default=None, compare=False)
    #: dotted key -> where its value came from ("default" or the file's path)
    origins: dict[str, str] = field(default_factory=dict, compare=False, repr=False)

    @property
    def is_configured(self) -> bool:
        """True when the file names at least the servo port: a real rig is described."""
        return self.servos.port is not None


SECTIONS = ("servos", "adc", "tekscan", "ep")


def user_config_path() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "haptic" / FILE_NAME


def find_config(explicit: str | os.PathLike | None = None) -> Path | None:
    """The config file to use, by the lookup order; None when there is none at all."""
    if explicit is not None:
        p = Path(explicit)
        if not p.is_file():
            raise ConfigError(
                f"config file {p} does not exist",
                hint="check the --config path, or run 'haptic config init' to write one",
            )
        return p
    env = os.environ.get(ENV_VAR)
    if env:
        p = Path(env)
        if not p.is_file():
            raise ConfigError(
                f"${ENV_VAR} names {p}, which does not exist",
                hint=f"unset {ENV_VAR} or point it at a haptic.toml",
            )
        return p
    for p in (Path.cwd() / FILE_NAME, user_config_path()):
        if p.is_file():
            return p
    return None


def load_config(explicit: str | os.PathLike | None = None) -> RigConfig:
    """Find and load the rig description; the defaults when no file exists."""
    path = find_config(explicit)
    if path is None:
        return _build(RigConfig, {}, "default", None, "")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    data = _decode(text, str(path))
    cfg = _build(RigConfig, data, str(path), path, "")
    return dataclasses.replace(cfg, path=path)


def parse_config(text: str, origin: str = "<string>") -> RigConfig:
    """Load a config from TOML text (tests, and the virtual rig's overrides)."""
    return _build(RigConfig, _decode(text, origin), origin, None, "")


def _decode(text: str, origin: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML: {_one_line(str(exc))}") from None
    except ValueError:  # tomllib's int() of a number over 4300 digits
        raise ConfigError(f"{origin}: not valid TOML: a number has too many digits") from None
    except RecursionError:
        # tomllib parses nested arrays and inline tables recursively; no rig description
        # nests deeper than [adc.left], so this is a broken or hostile file
        raise ConfigError(
            f"{origin}: not valid TOML: arrays or inline tables nested too deeply",
            hint="a haptic.toml holds tables of plain values; see 'haptic config init'",
        ) from None


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _key(name: object) -> str:
    """A key as the message shows it: as written when plain, quoted when odd (newlines, ...)."""
    text = str(name)
    return text if text.isprintable() and len(text) <= 60 else _SHOW.repr(text)


def _shown(value) -> str:
    """repr() for a message; an integer of thousands of digits would not even convert."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"<a {len(hex(value)) - 2}-hex-digit integer>"
    return _SHOW.repr(value)


def _build(cls: type, data: dict, origin: str, path: Path | None, prefix: str):
    hints = get_type_hints(cls)
    known = {f.name: f for f in fields(cls) if f.name not in ("path", "origins")}
    unknown = sorted(set(data) - set(known))
    if unknown:
        where = f"[{prefix.rstrip('.')}]" if prefix else "the top level"
        raise ConfigError(
            f"{origin}: unknown key {prefix}{_key(unknown[0])} in {where}{did_you_mean(unknown[0], known)}",
            hint="allowed: " + ", ".join(sorted(known)),
        )
    kwargs: dict[str, Any] = {}
    origins: dict[str, str] = {}
    for name, f in known.items():
        key = prefix + name
        typ = hints[name]
        if dataclasses.is_dataclass(typ):
            sub = data.get(name, {})
            if not isinstance(sub, dict):
                raise ConfigError(
                    f"{origin}: {key} must be a table [{key}], not {type(sub).__name__}",
                    hint=f"write [{key}] on a line of its own, then its keys",
                )
            obj, sub_origins = _build(typ, sub, origin, path, key + ".")
            kwargs[name] = obj
            origins.update(sub_origins)
            continue
        if name in data:
            kwargs[name] = _check_value(key, data[name], typ, f.metadata, origin)
            origins[key] = origin
        else:
            origins[key] = "default"
    obj = cls(**kwargs)
    if cls is RigConfig:
        _check_consistency(obj, origin)
        return dataclasses.replace(obj, origins=origins)
    return obj, origins


def _type_name(typ) -> str:
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(
        typ, str(typ)
    )


def _check_value(key: str, value: Any, typ, meta, origin: str):
    optional = False
    if typ == (str | None):
        typ, optional = str, True
    if value is None and optional:
        return None
    ok = (
        (typ is bool and isinstance(value, bool))
        or (typ is int and isinstance(value, int) and not isinstance(value, bool))
        or (typ is float and isinstance(value, (int, float)) and not isinstance(value, bool))
        or (typ is str and isinstance(value, str))
    )
    if not ok:
        raise ConfigError(
            f"{origin}: {key} = {_shown(value)} has the wrong type",
            hint=f"expected {_type_name(typ)}: {meta.get('help', '')}",
        )
    lo, hi = meta.get("min"), meta.get("max")
    if typ is float:
        # NaN passes every comparison below (nan < lo and nan > hi are both false), so a
        # NaN ramp_s would make an EP that never ends: refuse anything not finite first
        if isinstance(value, int) and not -1e300 < value < 1e300:
            raise ConfigError(
                f"{origin}: {key} = {_shown(value)} is out of range", hint=f"allowed: {lo} to {hi}"
            )
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(
                f"{origin}: {key} = {value!r} is not a finite number",
                hint=f"give a number from {lo} to {hi}: {meta.get('help', '')}",
            )
    if typ is str:
        if len(value) > MAX_STRING_CHARS:
            raise ConfigError(
                f"{origin}: {key} is a string of {len(value)} characters",
                hint=f"at most {MAX_STRING_CHARS}: {meta.get('help', '')}",
            )
        if not value.isprintable():
            raise ConfigError(
                f"{origin}: {key} = {_shown(value)} contains a control character",
                hint=f"expected printable text: {meta.get('help', '')}",
            )
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(
            f"{origin}: {key} = {_shown(value)} is not allowed",
            hint="allowed: " + ", ".join(str(c) for c in choices),
        )
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(
            f"{origin}: {key} = {_shown(value)} is out of range", hint=f"allowed: {lo} to {hi}"
        )
    return value


def _check_consistency(cfg: RigConfig, origin: str) -> None:
    if cfg.servos.left_id == cfg.servos.right_id:
        raise ConfigError(
            f"{origin}: servos.left_id and servos.right_id are both {cfg.servos.left_id}",
            hint="each finger needs its own Dynamixel id",
        )
    if cfg.ep.pwm_min >= cfg.ep.pwm_max:
        raise ConfigError(
            f"{origin}: ep.pwm_min ({cfg.ep.pwm_min}) must be below ep.pwm_max ({cfg.ep.pwm_max})"
        )
    if cfg.ep.pwm_max * PWM_FULL_SCALE > cfg.servos.pwm_limit:
        raise ConfigError(
            f"{origin}: ep.pwm_max ({cfg.ep.pwm_max}) exceeds servos.pwm_limit ({cfg.servos.pwm_limit} of {PWM_FULL_SCALE})",
            hint="lower ep.pwm_max or raise servos.pwm_limit",
        )
    for side in ("left", "right"):
        c: ChannelCalibration = getattr(cfg.adc, side)
        if c.counts_a == c.counts_b:
            raise ConfigError(
                f"{origin}: adc.{side}.counts_a and counts_b are equal ({c.counts_a})",
                hint="the two calibration points need different readings; run 'haptic calibrate'",
            )
        # closer points than this make the slope (deg per count) noise: a reading off by one
        # count would move the angle by degrees
        if (
            abs(c.counts_b - c.counts_a) < MIN_CAL_COUNTS_APART
            or abs(c.deg_b - c.deg_a) < MIN_CAL_DEG_APART
        ):
            raise ConfigError(
                f"{origin}: adc.{side} calibration points are too close "
                f"({c.counts_a:g} counts at {c.deg_a:g} deg, {c.counts_b:g} counts at {c.deg_b:g} deg)",
                hint=f"they must be at least {MIN_CAL_COUNTS_APART:g} ADC count and {MIN_CAL_DEG_APART:g} deg apart; "
                "run 'haptic calibrate'",
            )
    _check_timing(cfg, origin)


#: the two calibration points of a potentiometer must be at least this far apart
MIN_CAL_COUNTS_APART = 1.0
MIN_CAL_DEG_APART = 1.0
#: serial bits per byte on the servo bus and the ADC link (8N1: start, 8 data, stop)
BITS_PER_BYTE = 10
#: the USB-serial turnaround of one reply with the adapter's latency timer at 1 ms, the
#: setting firmware_notes/servo_setup.md asks for (the factory 16 ms would cap the loop at ~30 Hz)
USB_LATENCY_S = 0.001
#: a stream timeout shorter than this many sample periods would end every EP on one late sample
MIN_TIMEOUT_PERIODS = 2.0


def servo_step_bytes(n_servos: int = 2) -> int:
    """Bytes on the servo bus per control step of the EP (Protocol 2.0).

    One GroupSyncWrite of Goal PWM (no reply) and one GroupSyncRead of the sample registers,
    answered by a status packet per servo. A packet is 10 bytes (header 4, id 1, length 2,
    instruction 1, CRC 2) plus its parameters; a status packet 11 plus its data.
    """
    from .drivers import dxl_registers as reg

    write = 10 + 4 + n_servos * (1 + reg.GOAL_PWM.size)
    read = 10 + 4 + n_servos
    replies = n_servos * (11 + reg.SAMPLE_LENGTH)
    return write + read + replies


def adc_frame_bytes(channels: int = 2) -> int:
    """Bytes of one ADC data frame on the wire (firmware_notes/adc_firmware)."""
    from .drivers import adc_protocol as ap

    return ap.HEADER_SIZE + ap.DATA_HEAD.size + 2 * channels + ap.CRC_SIZE


def _check_timing(cfg: RigConfig, origin: str) -> None:
    """Values that must agree with each other for an EP to run as planned."""
    ep, servos, adc, tek = cfg.ep, cfg.servos, cfg.adc, cfg.tekscan
    step_s = servo_step_bytes() * BITS_PER_BYTE / servos.baudrate + USB_LATENCY_S
    if step_s > 1.0 / ep.control_hz:
        raise ConfigError(
            f"{origin}: ep.control_hz = {ep.control_hz:g} is faster than the servo bus can go: one control "
            f"step takes {step_s * 1e3:.1f} ms at servos.baudrate = {servos.baudrate} "
            f"(at most {math.floor(1.0 / step_s)} Hz)",
            hint="lower ep.control_hz, or raise the servos' Baud Rate register and servos.baudrate together "
            "(1000000 is usual)",
        )
    frame_s = adc_frame_bytes() * BITS_PER_BYTE / adc.baudrate
    if adc.rate_hz * frame_s > 1.0:
        raise ConfigError(
            f"{origin}: adc.rate_hz = {adc.rate_hz:g} does not fit adc.baudrate = {adc.baudrate} "
            f"(at most {math.floor(1.0 / frame_s)} frames per second)",
            hint="lower adc.rate_hz, or raise the board's baud rate and adc.baudrate together",
        )
    ep_s = ep.approach_s + 2.0 * ep.ramp_s + ep.hold_s
    window_s = ep.ramp_s + ep.hold_s
    streams = [("adc.timeout_s", adc.timeout_s)] + (
        [("tekscan.timeout_s", tek.timeout_s)] if tek.enabled else []
    )
    for key, timeout_s in streams:
        if timeout_s >= ep_s:
            raise ConfigError(
                f"{origin}: {key} = {timeout_s:g} s is not shorter than the EP ({ep_s:g} s from "
                "ep.approach_s + 2 x ep.ramp_s + ep.hold_s): a stream that stops would go unnoticed "
                "for the whole grasp",
                hint=f"lower {key} or lengthen the EP",
            )
    if adc.timeout_s < MIN_TIMEOUT_PERIODS / adc.rate_hz:
        raise ConfigError(
            f"{origin}: adc.timeout_s = {adc.timeout_s:g} s is under {MIN_TIMEOUT_PERIODS:g} sample periods "
            f"at adc.rate_hz = {adc.rate_hz:g}: one late frame would end the EP",
            hint=f"raise adc.timeout_s to at least {MIN_TIMEOUT_PERIODS / adc.rate_hz:g} s or adc.rate_hz",
        )
    for key, rate_hz in (("ep.control_hz", ep.control_hz), ("adc.rate_hz", adc.rate_hz)):
        if window_s * rate_hz < ep.kinesthetic_steps:
            raise ConfigError(
                f"{origin}: the squeeze (ep.ramp_s + ep.hold_s = {window_s:g} s) at {key} = {rate_hz:g} "
                f"gives {window_s * rate_hz:.0f} samples, fewer than ep.kinesthetic_steps = {ep.kinesthetic_steps}",
                hint="lengthen ep.ramp_s, raise the rate, or lower ep.kinesthetic_steps",
            )


def flatten(cfg: RigConfig) -> dict[str, Any]:
    """Dotted key -> value, in declaration order (for ``config show`` and JSON)."""
    out: dict[str, Any] = {}

    def walk(obj, prefix):
        for f in fields(obj):
            if f.name in ("path", "origins"):
                continue
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                walk(v, prefix + f.name + ".")
            else:
                out[prefix + f.name] = v

    walk(cfg, "")
    return out


def to_dict(cfg: RigConfig) -> dict[str, Any]:
    """Nested plain dict of the values (what a grasp stores as its rig description)."""
    d = dataclasses.asdict(cfg)
    d.pop("path", None)
    d.pop("origins", None)
    return d


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def dump_toml(cfg: RigConfig) -> str:
    """The config as TOML that :func:`parse_config` reads back to an equal config.

    None values are left out (TOML has no null; absent means default None).
    """
    lines: list[str] = []

    def section(obj, name):
        scalars = [
            (f, getattr(obj, f.name))
            for f in fields(obj)
            if not dataclasses.is_dataclass(getattr(obj, f.name))
        ]
        subs = [
            (f, getattr(obj, f.name))
            for f in fields(obj)
            if dataclasses.is_dataclass(getattr(obj, f.name))
        ]
        lines.append(f"[{name}]")
        for f, v in scalars:
            if v is None:
                lines.append(f"# {f.name} = ...  # {f.metadata.get('help', '')}")
            else:
                lines.append(f"{f.name} = {_toml_value(v)}  # {f.metadata.get('help', '')}")
        lines.append("")
        for f, v in subs:
            section(v, f"{name}.{f.name}")

    for s in SECTIONS:
        section(getattr(cfg, s), s)
    return "\n".join(lines)


def with_overrides(cfg: RigConfig, origin: str, **sections: dict[str, Any]) -> RigConfig:
    """A copy with some values replaced, e.g. the virtual rig's ports; origins updated."""
    new = cfg
    origins = dict(cfg.origins)
    for sec, values in sections.items():
        obj = getattr(new, sec)
        obj = dataclasses.replace(obj, **values)
        new = dataclasses.replace(new, **{sec: obj})
        for k in values:
            origins[f"{sec}.{k}"] = origin
    return dataclasses.replace(new, origins=origins)


_HEADER_RE = re.compile(r"^\s*\[(?!\[)\s*([^\]\"']+?)\s*\]\s*(#.*)?$")
_KEY_RE = re.compile(
    r"^(?P<lead>\s*)(?P<key>[A-Za-z0-9_-]+(?:\s*\.\s*[A-Za-z0-9_-]+)*)(?P<eq>\s*=\s*)"
    r"(?P<value>[^\s#]+)(?P<tail>\s*(?:#.*)?)$"
)


def _dotted(name: str) -> str:
    return ".".join(part.strip() for part in name.split("."))


def _flat_data(data: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out.update(_flat_data(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def edit_toml(text: str, changes: dict[str, Any], origin: str = "<string>") -> str:
    """``text`` with the scalar values of ``changes`` (dotted key -> value) set in place.

    Every other byte is kept: comments, blank lines, key order, the values not changed. A
    key the file does not set yet goes at the end of its table, or into a new table at the
    end of the file. The result is parsed back and compared: it must load as a valid config
    whose values are the old ones plus ``changes``, else a ConfigError (an inline table or a
    layout this editor does not follow) says to write the values to another file.
    """
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines[-1] += "\n"
    todo = dict(changes)
    table = ""
    last_line_of: dict[str, int] = {}  # table -> index of its last key line (or its header)
    for i, line in enumerate(lines):
        m = _HEADER_RE.match(line.rstrip("\r\n"))
        if m:
            table = _dotted(m.group(1))
            last_line_of[table] = i
            continue
        m = _KEY_RE.match(line.rstrip("\r\n"))
        if not m:
            continue
        key = _dotted((table + "." if table else "") + m.group("key"))
        last_line_of[table] = i
        if key in todo:
            end = line[len(line.rstrip("\r\n")) :]
            lines[i] = (
                f"{m.group('lead')}{m.group('key')}{m.group('eq')}{_toml_value(todo.pop(key))}{m.group('tail')}{end}"
            )
    by_table: dict[str, list[tuple[str, Any]]] = {}
    for key, value in todo.items():
        t, _, leaf = key.rpartition(".")
        by_table.setdefault(t, []).append((leaf, value))
    inserts: dict[int, list[str]] = {}
    appended: list[str] = []
    for t, items in by_table.items():
        new_lines = [f"{leaf} = {_toml_value(v)}\n" for leaf, v in items]
        if t in last_line_of:
            inserts.setdefault(last_line_of[t], []).extend(new_lines)
        else:
            appended += ["\n", f"[{t}]\n", *new_lines]
    out: list[str] = []
    for i, line in enumerate(lines):
        out.append(line)
        out += inserts.get(i, [])
    result = "".join(out + appended)
    before = _flat_data(_decode(text, origin))
    try:
        after = _flat_data(_decode(result, origin))
    except ConfigError:
        after = None
    if after != {**before, **changes}:
        raise ConfigError(
            f"{origin}: cannot change {', '.join(sorted(changes))} in place "
            "(an inline table or an unusual layout)",
            hint="write the new values to another file with --write NEW.toml and copy them over",
        )
    parse_config(result, origin)  # the edited file must still load (e.g. calibration points apart)
    return result
