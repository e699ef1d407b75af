"""Fault injection specs for the virtual devices.

A spec is ``DEVICE.FAULT[=VALUE][@AFTER_S]``, e.g. ``servos.drop_reply=0.2`` (drop 20 % of
replies), ``servos.overload@1.5`` (trip overload 1.5 s after torque goes on),
``adc.garbage=0.05``, ``tekscan.disconnect@2``. Each device documents the faults it knows
and rejects the others, so a typo is an error, not a silently healthy rig.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import UsageError, did_you_mean

_SPEC = re.compile(
    r"^(?P<device>[a-z]+)\.(?P<name>[a-z_]+)(?:=(?P<value>[^@]+))?(?:@(?P<after>[0-9.]+))?$"
)


@dataclass(frozen=True)
class FaultSpec:
    device: str
    name: str
    value: float | None = None
    after_s: float | None = None

    def __str__(self) -> str:
        s = f"{self.device}.{self.name}"
        if self.value is not None:
            s += f"={self.value:g}"
        if self.after_s is not None:
            s += f"@{self.after_s:g}"
        return s


def parse_fault(text: str) -> FaultSpec:
    m = _SPEC.match(text.strip())
    if not m:
        raise UsageError(
            f"fault spec {text!r} is malformed",
            hint="expected DEVICE.FAULT[=VALUE][@AFTER_S], e.g. servos.drop_reply=0.2 or adc.stall@1.5",
        )
    value = m["value"]
    try:
        v = float(value) if value is not None else None
    except ValueError:
        raise UsageError(f"fault spec {text!r}: value {value!r} is not a number") from None
    after = float(m["after"]) if m["after"] is not None else None
    return FaultSpec(m["device"], m["name"], v, after)


def faults_for(device: str, specs: list[FaultSpec], known: dict[str, str]) -> list[FaultSpec]:
    """The specs for ``device``; an unknown fault name for it is a UsageError listing ``known``."""
    mine = [f for f in specs if f.device == device]
    for f in mine:
        if f.name not in known:
            listing = "; ".join(f"{device}.{k}: {v}" for k, v in known.items())
            raise UsageError(
                f"unknown fault {f} for the virtual {device}{did_you_mean(f.name, known)}",
                hint=f"known: {listing}",
            )
    return mine


def check_devices(specs: list[FaultSpec], devices: set[str]) -> None:
    for f in specs:
        if f.device not in devices:
            raise UsageError(
                f"fault {f} names no virtual device", hint="devices: " + ", ".join(sorted(devices))
            )
