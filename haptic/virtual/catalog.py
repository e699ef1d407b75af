"""Which object catalog the virtual rig uses: the one fitted to the published grasps
(``fitted.toml``, shipped with the package, written by ``haptic twin fit``) or the
hand-chosen one of :mod:`haptic.virtual.objects` (``builtin``).

``HAPTIC_VIRTUAL_CATALOG`` picks it for every virtual rig, the byte-level one included
(the rig process inherits the environment): ``fitted`` (the default), ``builtin``, or the
path of a catalog file. A catalog file is TOML::

    [catalog]
    version = "fitted-1"

    [objects.sponge_smooth]
    family = "sponge"
    size_mm = 35.0
    ...            # every field of ObjectSpec; wrap_deg = [left, right]

Objects a file does not name keep their built-in entry (the generic ``sponge``, ``gauge``).
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from functools import lru_cache
from pathlib import Path

from ..errors import ConfigError, UsageError, did_you_mean
from .objects import CATALOG as BUILTIN
from .objects import FAMILIES, ObjectSpec

ENV = "HAPTIC_VIRTUAL_CATALOG"
FITTED_PATH = Path(__file__).with_name("fitted.toml")
BUILTIN_VERSION = "builtin-1"
_FIELDS = {f.name: f for f in dataclasses.fields(ObjectSpec)}


@dataclasses.dataclass(frozen=True)
class Catalog:
    version: str
    objects: dict[str, ObjectSpec]
    source: str  #: "builtin", or the file it came from


def load_catalog(path: str | os.PathLike) -> Catalog:
    """A catalog file; a missing or malformed one is a ConfigError naming the file and key."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(
            f"{p}: cannot read the virtual catalog ({exc.strerror})",
            hint=f"give an existing file in {ENV}, or 'fitted' / 'builtin'",
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(
            f"{p}: not TOML ({exc})", hint="write it with 'haptic twin fit'"
        ) from None
    version = str(data.get("catalog", {}).get("version", ""))
    if not version:
        raise ConfigError(f"{p}: no [catalog] version", hint="write it with 'haptic twin fit'")
    objects = dict(BUILTIN)
    for name, values in (data.get("objects") or {}).items():
        objects[name] = _spec(p, name, values)
    return Catalog(version, objects, str(p))


def _spec(p: Path, name: str, values: dict) -> ObjectSpec:
    where = f"{p}: [objects.{name}]"
    if not isinstance(values, dict):
        raise ConfigError(f"{where} is not a table")
    unknown = sorted(set(values) - set(_FIELDS) - {"name"})
    missing = sorted(
        k
        for k, f in _FIELDS.items()
        if k not in values and k != "name" and f.default is dataclasses.MISSING
    )
    if unknown or missing:
        raise ConfigError(
            f"{where}: "
            + (f"unknown key {unknown[0]!r}" if unknown else f"missing {missing[0]!r}"),
            hint="keys: " + ", ".join(k for k in _FIELDS if k != "name"),
        )
    if values["family"] not in FAMILIES:
        raise ConfigError(
            f"{where}: unknown family {values['family']!r}", hint="one of: " + ", ".join(FAMILIES)
        )
    kw = {k: v for k, v in values.items() if k != "name"}
    try:
        kw["wrap_deg"] = (float(kw["wrap_deg"][0]), float(kw["wrap_deg"][1]))
        for k in kw:
            if k not in ("family", "wrap_deg", "rigid_distal"):
                kw[k] = float(kw[k])
    except (TypeError, ValueError, IndexError):
        raise ConfigError(f"{where}: numbers expected (wrap_deg = [left, right])") from None
    return ObjectSpec(name=name, **kw)


def dump_catalog(version: str, specs: list[ObjectSpec], header: str = "") -> str:
    """TOML text of ``specs`` that :func:`load_catalog` reads back."""
    lines = [f"# {line}" for line in header.splitlines()] + ["[catalog]", f'version = "{version}"']
    for s in specs:
        lines += ["", f"[objects.{s.name}]", f'family = "{s.family}"']
        for k in _FIELDS:
            if k in ("name", "family"):
                continue
            v = getattr(s, k)
            if k == "wrap_deg":
                lines.append(f"wrap_deg = [{v[0]:.4g}, {v[1]:.4g}]")
            elif isinstance(v, bool):
                lines.append(f"{k} = {'true' if v else 'false'}")
            else:
                lines.append(f"{k} = {float(v):.5g}")
    return "\n".join(lines) + "\n"


@lru_cache(maxsize=8)
def _named(choice: str) -> Catalog:
    if choice == "builtin":
        return Catalog(BUILTIN_VERSION, dict(BUILTIN), "builtin")
    if choice == "fitted":
        if not FITTED_PATH.exists():  # a checkout without the fit: the hand-chosen objects
            return _named("builtin")
        return load_catalog(FITTED_PATH)
    return load_catalog(choice)


def active_catalog(choice: str | None = None) -> Catalog:
    """``choice`` (``fitted``, ``builtin`` or a path), else ``$HAPTIC_VIRTUAL_CATALOG``, else
    the fitted catalog."""
    return _named(choice or os.environ.get(ENV) or "fitted")


def get_object(name: str, catalog: str | None = None) -> ObjectSpec:
    """The entry of the active catalog (:mod:`haptic.virtual.catalog`: the fitted one unless
    ``catalog`` or $HAPTIC_VIRTUAL_CATALOG says otherwise); an unknown name is a UsageError
    that lists the catalog."""
    objects = active_catalog(catalog).objects
    try:
        return objects[name]
    except KeyError:
        raise UsageError(
            f"unknown virtual object {name!r}{did_you_mean(name, objects)}",
            hint="the catalog: " + ", ".join(sorted(objects)),
        ) from None
