"""Small helpers shared by the command modules."""

from __future__ import annotations

import json
import sys
from typing import Any

import click

config_option = click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Rig description (TOML). Default: $HAPTIC_CONFIG, ./haptic.toml, then the user config dir.",
)

device_option = click.option(
    "--device",
    "device_urls",
    multiple=True,
    metavar="KIND=URL",
    help="Use this device instead of the config's (repeatable): KIND is servos, adc or tekscan; URL a "
    "path, a pyserial URL (adc: spy:///dev/ttyACM0 hexdumps its traffic), tcp://HOST:PORT "
    "(tekscan) or virtual://. See docs/devices.md.",
)

adc_board_option = click.option(
    "--adc",
    "adc_board",
    type=click.Choice(["twin", "firmware"]),
    default="twin",
    show_default=True,
    help="With --virtual: the ADC board is the Python twin, or the real firmware run in simavr "
    "(built with make -C firmware_notes/adc_firmware).",
)
json_option = click.option(
    "--json", "as_json", is_flag=True, help="Print one JSON object instead of tables."
)


def print_json(obj: Any) -> None:
    """One JSON object on stdout, newline-terminated, flushed (scripts read it line by line)."""
    sys.stdout.write(json.dumps(obj, default=_default) + "\n")
    sys.stdout.flush()


def _default(o: Any):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if hasattr(o, "__fspath__"):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
