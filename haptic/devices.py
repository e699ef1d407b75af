"""Which device a rig description means: URLs, one registry of schemes, and ``served``.

Each ``port`` / ``host`` in haptic.toml (or a command-line override) is a URL or a plain
path, and its scheme picks the factory that builds the driver:

==============  =============================  ==================================================
device          value                          what opens it
==============  =============================  ==================================================
servos          ``/dev/ttyUSB0`` (a path)      ``drivers.dynamixel.ServoBus`` (the dynamixel-sdk
                                               opens device paths only)
adc             a path or any pyserial URL     ``drivers.potentiometer.PotentiometerBoard`` through
                (``spy://``, ``socket://``,    ``serial.serial_for_url``: ``spy:///dev/ttyACM0``
                ``rfc2217://``, ``loop://``)   hexdumps the traffic to stderr (``?file=PATH``: to
                                               a file)
tekscan         ``tcp://host:port`` or a host  ``drivers.tekscan_bridge.TekscanBridgeClient``
                (then ``tekscan.port``)
any             ``virtual://[OBJECT]?seed=N    the device's virtual twin: the same driver over the
                &fault=SPEC&plant=simple``     emulator of the virtual rig (``haptic.virtual``)
==============  =============================  ==================================================

A plugin adds a scheme with an entry point in the group ``haptic.devices``: its name is the
scheme, its object a factory ``(kind, value, section, **options) -> device`` where ``kind``
is "servos", "adc" or "tekscan" and ``section`` that part of the RigConfig; the device must
satisfy the interface of ``haptic.drivers.interfaces`` for its kind.

:func:`served` is the one place that turns "virtual" into endpoints: every ``virtual://``
device of one config is served by ONE virtual rig process (one plant moves the fingers
the potentiometers read and the pad feels), and the config it yields names that rig's
ptys and port. ``--virtual`` on the command line is shorthand for "every device
``virtual://``" (:func:`all_virtual`). A lone ``virtual://`` met by :func:`make` (a
script opening one device) gets a twin with a rig of its own.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any
from urllib.parse import parse_qs, quote, urlsplit

from .config import RigConfig, with_overrides
from .errors import ConfigError, UsageError

log = logging.getLogger(__name__)

KINDS = ("servos", "adc", "tekscan")
#: the config key that holds each device's URL
URL_KEY = {"servos": "port", "adc": "port", "tekscan": "host"}
VIRTUAL = "virtual"
ENTRY_POINT_GROUP = "haptic.devices"
#: pyserial's own URL handlers (serial.protocol_handler_packages: serial.urlhandler)
PYSERIAL_SCHEMES = ("spy", "socket", "rfc2217", "loop", "alt", "hwgrep", "cp2110")

Factory = Callable[..., Any]


def url_of(cfg: RigConfig, kind: str) -> str | None:
    return getattr(getattr(cfg, kind), URL_KEY[kind])


def scheme_of(value: str | None) -> str:
    """``""`` for a plain path or host name, else the URL's scheme (lower case)."""
    if not value or "://" not in value:
        return ""
    return value.split("://", 1)[0].lower()


# -- factories of the built-in schemes ---------------------------------------------------------


def _plain(kind: str, value: str, section: Any, **options: Any) -> Any:
    if kind == "servos":
        from .drivers.dynamixel import ServoBus

        return ServoBus.from_config(section)
    if kind == "adc":
        from .drivers.potentiometer import PotentiometerBoard

        return PotentiometerBoard.from_config(section)
    from .drivers.tekscan_bridge import TekscanBridgeClient

    return TekscanBridgeClient(value, section.port, timeout_s=section.timeout_s, **options)


def _pyserial(kind: str, value: str, section: Any, **options: Any) -> Any:
    if kind != "adc":
        raise ConfigError(
            f"{kind}.{URL_KEY[kind]} = {value!r}: a pyserial URL serves the ADC board only",
            hint="the servo bus needs a device path (the dynamixel-sdk opens no URLs); "
            "the Tekscan bridge a tcp://host:port",
        )
    return _plain(kind, value, section)


def _tcp(kind: str, value: str, section: Any, **options: Any) -> Any:
    if kind != "tekscan":
        raise ConfigError(
            f"{kind}.{URL_KEY[kind]} = {value!r}: tcp:// is for the Tekscan bridge",
            hint="for a serial board over the network use socket://host:port (pyserial)",
        )
    parts = urlsplit(value)
    try:
        port = parts.port or section.port
    except ValueError:
        raise ConfigError(
            f"tekscan.host = {value!r}: the port is not a number",
            hint="write tcp://HOST:PORT, e.g. tcp://192.168.1.20:47001",
        ) from None
    if not parts.hostname:
        raise ConfigError(f"tekscan.host = {value!r} names no host", hint="write tcp://HOST:PORT")
    from .drivers.tekscan_bridge import TekscanBridgeClient

    return TekscanBridgeClient(parts.hostname, port, timeout_s=section.timeout_s, **options)


def _virtual(kind: str, value: str, section: Any, *, cfg: RigConfig, **options: Any) -> Any:
    from .virtual.twin import make_twin

    return make_twin(kind, parse_virtual(value), cfg, **options)


_BUILTIN: dict[str, Factory] = {
    "": _plain,
    "tcp": _tcp,
    VIRTUAL: _virtual,
    **{s: _pyserial for s in PYSERIAL_SCHEMES},
}
_registry: dict[str, Factory] | None = None


def registry() -> dict[str, Factory]:
    """Scheme -> factory: the built-ins, then the ``haptic.devices`` entry points."""
    global _registry
    if _registry is None:
        from importlib.metadata import entry_points

        reg = dict(_BUILTIN)
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            if ep.name in reg:
                log.warning(
                    "device plugin %s does not replace the built-in scheme %s://", ep.value, ep.name
                )
                continue
            reg[ep.name] = _LazyEntryPoint(ep)
        _registry = reg
    return _registry


def register(scheme: str, factory: Factory) -> None:
    """Add a scheme in this process (what an entry point does for an installed plugin)."""
    registry()[scheme.lower()] = factory


class _LazyEntryPoint:
    """Load the plugin's module only when its scheme is used."""

    def __init__(self, ep) -> None:
        self.ep = ep

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        try:
            factory = self.ep.load()
        except Exception as exc:  # a broken plugin is the user's to fix, in one line
            raise ConfigError(
                f"the device plugin for {self.ep.name}:// ({self.ep.value}) fails to load: {exc}",
                hint="reinstall or uninstall the plugin",
            ) from None
        return factory(*args, **kwargs)


def make(kind: str, cfg: RigConfig, **options: Any) -> Any:
    """The driver (not yet open) of device ``kind`` that ``cfg`` names. ``options`` go to
    the factory (the Tekscan client takes ``reconnect``)."""
    section = getattr(cfg, kind)
    value = url_of(cfg, kind)
    if value is None:
        key = f"{kind}.{URL_KEY[kind]}"
        raise ConfigError(
            f"{key} is not set: the rig description names no {kind} device",
            hint=f"set {URL_KEY[kind]} under [{kind}] in haptic.toml (a path, a URL, or "
            f"virtual://), or use --virtual",
        )
    scheme = scheme_of(value)
    factory = registry().get(scheme)
    if factory is None:
        raise ConfigError(
            f"{kind}.{URL_KEY[kind]} = {value!r}: no device is registered for {scheme}://",
            hint="known: "
            + ", ".join(f"{s}://" for s in sorted(registry()) if s)
            + f"; plugins add schemes in the entry point group {ENTRY_POINT_GROUP}",
        )
    log.debug("%s: %s via %s://", kind, value, scheme or "path")
    if scheme == VIRTUAL:
        options["cfg"] = cfg
    return factory(kind, value, section, **options)


# -- virtual:// ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class VirtualParams:
    """What a ``virtual://OBJECT?seed=N&fault=SPEC&plant=KIND`` URL asks of the virtual rig."""

    object_name: str | None = None
    seed: int | None = None
    faults: tuple[str, ...] = ()
    plant: str = "gripper"
    #: the ADC board: "twin" (Python) or "firmware" (the real firmware in simavr)
    adc: str = "twin"

    def url(self) -> str:
        q = (
            ([f"seed={self.seed}"] if self.seed is not None else [])
            + [f"fault={quote(f, safe='.=@')}" for f in self.faults]
            + ([f"plant={self.plant}"] if self.plant != "gripper" else [])
            + ([f"adc={self.adc}"] if self.adc != "twin" else [])
        )
        return f"virtual://{quote(self.object_name or '', safe='')}" + (
            "?" + "&".join(q) if q else ""
        )

    def rig(self, config_path: str | os.PathLike | None = None):
        """The virtual rig these parameters ask for (not started): the one place that turns
        a URL's parameters into the rig process's, so no caller can leave one out."""
        from .virtual.rig import VirtualRig

        return VirtualRig(
            object_name=self.object_name,
            seed=self.seed,
            faults=list(self.faults),
            config_path=config_path,
            plant=self.plant,
            adc=self.adc,
        )


def parse_virtual(value: str) -> VirtualParams:
    parts = urlsplit(value)
    try:
        query = parse_qs(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
    except ValueError:
        raise ConfigError(
            f"{value!r}: the query is not NAME=VALUE&...",
            hint="e.g. virtual://sponge?seed=3&fault=adc.stall@3",
        ) from None
    unknown = sorted(set(query) - {"object", "seed", "fault", "plant", "adc"})
    if unknown:
        raise ConfigError(
            f"{value!r}: unknown parameter {unknown[0]!r}",
            hint="virtual:// takes object (or virtual://OBJECT), seed, fault (repeatable), plant, adc",
        )
    obj = (parts.netloc + parts.path).strip("/") or (query.get("object") or [None])[-1] or None
    seed = None
    if "seed" in query:
        try:
            seed = int(query["seed"][-1])
        except ValueError:
            raise ConfigError(f"{value!r}: seed must be an integer") from None
    adc = (query.get("adc") or ["twin"])[-1]
    if adc not in ("twin", "firmware"):
        raise ConfigError(f"{value!r}: adc must be twin or firmware")
    return VirtualParams(
        object_name=obj,
        seed=seed,
        faults=tuple(query.get("fault", ())),
        plant=(query.get("plant") or ["gripper"])[-1],
        adc=adc,
    )


def _merge(params: list[VirtualParams]) -> VirtualParams:
    """One rig for all: the object, seed and plant must agree where given; faults add up."""
    out: dict[str, Any] = {}
    defaults = {"plant": "gripper", "adc": "twin"}
    for field in ("object_name", "seed", "plant", "adc"):
        given = {getattr(p, field) for p in params} - {None, defaults.get(field)}
        if len(given) > 1:
            raise ConfigError(
                f"the virtual:// devices disagree on the {field.replace('_name', '')}: "
                + ", ".join(sorted(map(str, given))),
                hint="they share one virtual rig (one plant); give it once, or the same everywhere",
            )
        if given:
            out[field] = given.pop()
    faults = tuple(dict.fromkeys(f for p in params for f in p.faults))
    return VirtualParams(faults=faults, **out)


def all_virtual(
    cfg: RigConfig,
    *,
    object_name: str | None = None,
    seed: int | None = None,
    faults: tuple[str, ...] | list[str] = (),
    adc_board: str = "twin",
) -> RigConfig:
    """``--virtual``: every device of ``cfg`` replaced by its virtual twin."""
    url = VirtualParams(
        object_name=object_name, seed=seed, faults=tuple(faults), adc=adc_board
    ).url()
    return with_overrides(cfg, "--virtual", **{k: {URL_KEY[k]: url} for k in KINDS})


def with_urls(cfg: RigConfig, specs: Sequence[str]) -> RigConfig:
    """``--device KIND=URL`` (repeatable): those devices' URLs replaced, the rest as they were."""
    values: dict[str, dict[str, str]] = {}
    for spec in specs:
        kind, sep, url = spec.partition("=")
        kind = kind.strip().lower()
        if not sep or kind not in KINDS or not url.strip():
            raise UsageError(
                f"--device {spec!r}: expected KIND=URL with KIND one of {', '.join(KINDS)}",
                hint="e.g. --device adc=spy:///dev/ttyACM0 or --device tekscan=tcp://10.0.0.5:47001",
            )
        values[kind] = {URL_KEY[kind]: url.strip()}
    return with_overrides(cfg, "--device", **values) if values else cfg


def select(
    cfg: RigConfig,
    *,
    virtual: bool,
    object_name: str | None = None,
    seed: int | None = None,
    faults: tuple[str, ...] | list[str] = (),
    rehearsal: VirtualParams | None = None,
    urls: Sequence[str] = (),
    adc_board: str = "twin",
) -> RigConfig:
    """The command-line flags applied to the rig description, for every command alike.

    ``urls``: ``--device KIND=URL`` overrides, applied after ``--virtual`` (so one device can
    be named while the others are virtual). ``rehearsal``: what ``--virtual`` means for this
    command when it is more than the flags (calibration rehearses on the gauge, whatever the
    user's seed)."""
    if virtual:
        if rehearsal is not None:
            cfg = with_overrides(
                cfg, "--virtual", **{k: {URL_KEY[k]: rehearsal.url()} for k in KINDS}
            )
        else:
            cfg = all_virtual(
                cfg, object_name=object_name, seed=seed, faults=faults, adc_board=adc_board
            )
        return with_urls(cfg, urls)
    cfg = with_urls(cfg, urls)
    if adc_board != "twin" and not is_virtual(cfg):
        raise UsageError("--adc only applies to a virtual rig", hint="add --virtual")
    if seed is not None and not is_virtual(cfg):
        raise UsageError("--seed only applies to a virtual rig", hint="add --virtual")
    if faults:
        if not is_virtual(cfg):
            raise UsageError("--fault only applies to a virtual rig", hint="add --virtual")
        # faults on the command line join those of the virtual:// URLs of the config
        return with_overrides(
            cfg,
            "--fault",
            **{
                k: {URL_KEY[k]: _add_faults(url_of(cfg, k), faults)}
                for k in KINDS
                if scheme_of(url_of(cfg, k)) == VIRTUAL
            },
        )
    return cfg


def _add_faults(url: str, faults) -> str:
    p = parse_virtual(url)
    return dataclasses.replace(p, faults=p.faults + tuple(faults)).url()


def is_virtual(cfg: RigConfig) -> bool:
    return any(scheme_of(url_of(cfg, k)) == VIRTUAL for k in KINDS)


@dataclasses.dataclass(frozen=True)
class ServedRig:
    """What :func:`served` yields: the config to open, the devices there are, and what to record
    about where the data came from."""

    config: RigConfig
    available: frozenset[str]
    #: "real", or "virtual" when any device is a virtual twin (stored in every grasp)
    source: str
    #: the virtual rig's object, seed and faults (stored in a grasp's notes); empty when real
    notes: dict

    @property
    def rehearsal(self) -> bool:
        """Virtual devices: what they measure must not land in the real rig's files unasked."""
        return self.source == "virtual"

    @property
    def title(self) -> str:
        """What a table's title calls this rig."""
        if self.source == "virtual":
            faults = self.notes.get("faults") or ()
            firmware = (
                " (ADC firmware in simavr)" if self.notes.get("virtual_adc") == "firmware" else ""
            )
            return (
                "virtual rig" + firmware + (f" with faults {', '.join(faults)}" if faults else "")
            )
        return f"rig of {self.config.path}" if self.config.path else "rig"

    @property
    def json_fields(self) -> dict:
        """What a command's --json adds about the rig: ``virtual`` and ``faults`` for a virtual one."""
        if self.source == "virtual":
            return {
                "virtual": True,
                "faults": list(self.notes.get("faults") or ()),
                "seed": self.notes.get("virtual_seed"),
                "adc": self.notes.get("virtual_adc", "twin"),
            }
        return {}


@contextlib.contextmanager
def served(cfg: RigConfig, *, what: str = "haptic rig check") -> Iterator[ServedRig]:
    """``cfg`` with every ``virtual://`` device served by one virtual rig (started here,
    stopped on exit), and the names of the devices there are to use.

    A config that names no servo bus at all is a ConfigError telling how to describe one
    (``what`` is the command, for the hint).
    """
    kinds = [k for k in KINDS if scheme_of(url_of(cfg, k)) == VIRTUAL]
    if not kinds:
        if not cfg.is_configured:
            raise ConfigError(
                "no rig is described (servos.port is not set in any haptic.toml)",
                hint=f"describe the rig with 'haptic config init', or rehearse on the virtual "
                f"one with '{what} --virtual'",
            )
        yield ServedRig(cfg, frozenset(KINDS), "real", {})
        return
    params = _merge([parse_virtual(url_of(cfg, k)) for k in kinds])
    from .virtual.rig import endpoint_overrides

    if params.object_name is not None:
        from .virtual.catalog import get_object

        get_object(params.object_name)  # an unknown name lists the catalog before anything starts
    log.info("starting a virtual rig for %s (%s)", ", ".join(kinds), params.url())
    with params.rig(cfg.path) as rig:
        overrides = {k: v for k, v in endpoint_overrides(rig.endpoints).items() if k in kinds}
        log.info("virtual rig endpoints: %s", rig.endpoints)
        available = (set(KINDS) - set(kinds)) | set(overrides)
        notes = {
            "virtual_object": params.object_name,
            "virtual_seed": params.seed,
            "faults": list(params.faults),
            "virtual_adc": params.adc,
        }
        yield ServedRig(
            with_overrides(cfg, "virtual rig", **overrides), frozenset(available), "virtual", notes
        )
