"""The rig description: ``haptic.toml`` loaded into typed, validated dataclasses.

Lookup order for the file: ``--config`` on the command line, then ``$HAPTIC_CONFIG``,
then ``./haptic.toml``, then ``<user config dir>/haptic/haptic.toml``. Missing keys take
their defaults; unknown keys, wrong types and out-of-range values are errors that name
the file, the key and what is allowed. Every value remembers where it came from, which
``haptic config show`` prints.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_type_hints

from .errors import ConfigError

ENV_VAR = "HAPTIC_CONFIG"
FILE_NAME = "haptic.toml"


def _opt(default: Any, help: str, *, min: float | None = None, max: float | None = None,
         choices: tuple | None = None) -> Any:
    return field(default=default, metadata={"help": help, "min": min, "max": max, "choices": choices})


@dataclass(frozen=True)
class ServoConfig:
    """The Dynamixel XL430-W250 bus of the two actuated fingers."""

    port: str | None = _opt(None, "serial port of the U2D2 / USB-RS485 adapter, e.g. /dev/ttyUSB0")
    baudrate: int = _opt(1_000_000, "bus baud rate (the servos' Baud Rate register must match)",
                         choices=(9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000))
    left_id: int = _opt(1, "Dynamixel id of the left actuated finger", min=0, max=252)
    right_id: int = _opt(2, "Dynamixel id of the right actuated finger", min=0, max=252)
    pwm_limit: int = _opt(885, "PWM Limit register (36) written at set-up, 885 = 100 %", min=0, max=885)
    retries: int = _opt(3, "retries of one transaction after an RX timeout or corrupt packet", min=0, max=20)
    left_zero_deg: float = _opt(0.0, "left servo reading (deg) with the finger fully open", min=-1e6, max=1e6)
    right_zero_deg: float = _opt(0.0, "right servo reading (deg) with the finger fully open", min=-1e6, max=1e6)

    @property
    def ids(self) -> tuple[int, int]:
        return (self.left_id, self.right_id)


@dataclass(frozen=True)
class ChannelCalibration:
    """Two-point calibration of one potentiometer: counts at two known angles."""

    counts_a: float = _opt(512.0, "ADC counts at the first calibration angle", min=0, max=65535)
    deg_a: float = _opt(0.0, "first calibration angle (deg), usually the finger open", min=-360, max=360)
    counts_b: float = _opt(3584.0, "ADC counts at the second calibration angle", min=0, max=65535)
    deg_b: float = _opt(90.0, "second calibration angle (deg), the finger closed on a gauge", min=-360, max=360)


@dataclass(frozen=True)
class AdcConfig:
    """The microcontroller board that reads the two distal-joint potentiometers."""

    port: str | None = _opt(None, "serial port of the ADC board, e.g. /dev/ttyACM0")
    baudrate: int = _opt(115_200, "serial baud rate of the ADC board", min=9600, max=4_000_000)
    rate_hz: float = _opt(200.0, "sampling rate asked of the board", min=1, max=5000)
    timeout_s: float = _opt(1.0, "seconds without a valid frame before the stream counts as stopped", min=0.01, max=60)
    left: ChannelCalibration = field(default_factory=ChannelCalibration,
                                     metadata={"help": "calibration of theta_2l (channel 0)"})
    right: ChannelCalibration = field(default_factory=ChannelCalibration,
                                      metadata={"help": "calibration of theta_2r (channel 1)"})


@dataclass(frozen=True)
class TekscanConfig:
    """The Tekscan 6077 sensor on the fixed finger, served by the bridge on its Windows PC."""

    enabled: bool = _opt(True, "record tactile frames (false: a kinesthetic-only rig)")
    host: str | None = _opt(None, "host of the Tekscan bridge, e.g. 192.168.1.20")
    port: int = _opt(47001, "TCP port of the Tekscan bridge", min=1, max=65535)
    timeout_s: float = _opt(2.0, "seconds without a frame before the stream counts as stopped", min=0.01, max=60)
    rows: int = _opt(28, "sensel rows of the sensor", min=1, max=1024)
    cols: int = _opt(50, "sensel columns of the sensor", min=1, max=1024)


@dataclass(frozen=True)
class EpConfig:
    """The squeeze-and-release exploratory procedure."""

    pwm_min: float = _opt(0.05, "lowest PWM of the triangle, as a fraction of 885", min=0.0, max=1.0)
    pwm_max: float = _opt(0.90, "highest PWM of the triangle, as a fraction of 885", min=0.0, max=1.0)
    ramp_s: float = _opt(20.0, "seconds of each ramp (up, then down); the squeeze lasts about 2 x ramp_s", min=0.1, max=600)
    hold_s: float = _opt(0.0, "seconds held at pwm_max between the ramps", min=0.0, max=600)
    approach_s: float = _opt(6.0, "seconds at pwm_min before the up ramp, for the fingers to close onto the object", min=0.0, max=600)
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
            raise ConfigError(f"config file {p} does not exist",
                              hint="check the --config path, or run 'haptic config init' to write one")
        return p
    env = os.environ.get(ENV_VAR)
    if env:
        p = Path(env)
        if not p.is_file():
            raise ConfigError(f"${ENV_VAR} names {p}, which does not exist",
                              hint=f"unset {ENV_VAR} or point it at a haptic.toml")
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
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except ValueError:  # tomllib's int() of a number over 4300 digits
        raise ConfigError(f"{path}: not valid TOML: a number has too many digits") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    cfg = _build(RigConfig, data, str(path), path, "")
    return dataclasses.replace(cfg, path=path)


def parse_config(text: str, origin: str = "<string>") -> RigConfig:
    """Load a config from TOML text (tests, and the virtual rig's overrides)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML: {exc}") from None
    except ValueError:  # tomllib's int() of a number over 4300 digits
        raise ConfigError(f"{origin}: not valid TOML: a number has too many digits") from None
    return _build(RigConfig, data, origin, None, "")


def _shown(value) -> str:
    """repr() for a message; an integer of thousands of digits would not even convert."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"<a {len(hex(value)) - 2}-hex-digit integer>"
    return repr(value)


def _build(cls: type, data: dict, origin: str, path: Path | None, prefix: str):
    hints = get_type_hints(cls)
    known = {f.name: f for f in fields(cls) if f.name not in ("path", "origins")}
    unknown = sorted(set(data) - set(known))
    if unknown:
        where = f"[{prefix.rstrip('.')}]" if prefix else "the top level"
        raise ConfigError(
            f"{origin}: unknown key {prefix}{unknown[0]!s} in {where}",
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
                raise ConfigError(f"{origin}: {key} must be a table [{key}], not {type(sub).__name__}")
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
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(typ, str(typ))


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
    if typ is float:
        try:
            value = float(value)
        except OverflowError:
            raise ConfigError(f"{origin}: {key} = {_shown(value)} is out of range",
                              hint=f"allowed: {meta.get('min')} to {meta.get('max')}") from None
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{origin}: {key} = {_shown(value)} is not allowed",
                          hint="allowed: " + ", ".join(str(c) for c in choices))
    lo, hi = meta.get("min"), meta.get("max")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"{origin}: {key} = {_shown(value)} is out of range", hint=f"allowed: {lo} to {hi}")
    return value


def _check_consistency(cfg: RigConfig, origin: str) -> None:
    if cfg.servos.left_id == cfg.servos.right_id:
        raise ConfigError(f"{origin}: servos.left_id and servos.right_id are both {cfg.servos.left_id}",
                          hint="each finger needs its own Dynamixel id")
    if cfg.ep.pwm_min >= cfg.ep.pwm_max:
        raise ConfigError(f"{origin}: ep.pwm_min ({cfg.ep.pwm_min}) must be below ep.pwm_max ({cfg.ep.pwm_max})")
    if cfg.ep.pwm_max * 885 > cfg.servos.pwm_limit:
        raise ConfigError(
            f"{origin}: ep.pwm_max ({cfg.ep.pwm_max}) exceeds servos.pwm_limit ({cfg.servos.pwm_limit} of 885)",
            hint="lower ep.pwm_max or raise servos.pwm_limit",
        )
    for side in ("left", "right"):
        c: ChannelCalibration = getattr(cfg.adc, side)
        if c.counts_a == c.counts_b:
            raise ConfigError(f"{origin}: adc.{side}.counts_a and counts_b are equal ({c.counts_a})",
                              hint="the two calibration points need different readings; run 'haptic calibrate'")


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
        scalars = [(f, getattr(obj, f.name)) for f in fields(obj) if not dataclasses.is_dataclass(getattr(obj, f.name))]
        subs = [(f, getattr(obj, f.name)) for f in fields(obj) if dataclasses.is_dataclass(getattr(obj, f.name))]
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
