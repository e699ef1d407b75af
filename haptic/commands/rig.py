"""``haptic rig``: the rig's devices (``rig virtual`` serves the virtual rig; ``rig check`` joins)."""

from __future__ import annotations

import click

from ._common import config_option, json_option, print_json


def register(cli: click.Group) -> None:
    cli.add_command(rig)
    __import__(f"{__package__}.rig_setup", fromlist=["register"]).register(rig)


@click.group()
def rig() -> None:
    """The gripper rig: serve a virtual one, check the real one."""


@rig.command("virtual")
@click.option(
    "--object", "object_name", default=None, help="Object between the fingers (physics model)."
)
@click.option("--seed", type=int, default=None, help="Random seed of the physics and sensor noise.")
@click.option(
    "--fault",
    "faults",
    multiple=True,
    metavar="SPEC",
    help="Inject a fault, e.g. servos.drop_reply=0.2, servos.overload@1.5 (repeatable; "
    "'haptic rig faults' lists them).",
)
@click.option(
    "--plant",
    type=click.Choice(["gripper", "simple", "bench"]),
    default="gripper",
    show_default=True,
    help="Physics: the gripper with the object, free fingers with nothing to grasp, or "
    "servos on a bench (no end stops: any Dynamixel program's full-turn moves).",
)
@click.option(
    "--servos",
    "servo_kind",
    type=click.Choice(["configured", "factory"]),
    default="configured",
    show_default=True,
    help="Servos set up as the config says, or as they leave the factory (both ID 1, "
    "57600 bit/s: what 'haptic rig setup' starts from). Factory servos come on the bus one "
    "at a time, as the set-up wants them: the left one at start, the right one on SIGUSR1 "
    "(kill -USR1 PID).",
)
@click.option(
    "--adc",
    "adc_board",
    type=click.Choice(["twin", "firmware"]),
    default="twin",
    show_default=True,
    help="The ADC board is the Python twin, or the real firmware run in simavr "
    "(built with make -C firmware_notes/adc_firmware).",
)
@config_option
def virtual(
    object_name: str | None,
    seed: int | None,
    faults: tuple[str, ...],
    plant: str,
    servo_kind: str,
    adc_board: str,
    config_path: str | None,
) -> None:
    """Serve the virtual rig in the foreground until Ctrl-C or SIGTERM.

    The first line on stdout is one JSON object naming the endpoints, e.g.
    {"servos": {"port": "/dev/pts/5", "baudrate": 1000000, "ids": [1, 2]}}; connect to
    them as to the hardware (the dynamixel-sdk, pyserial, or another haptic process).
    Servo ids and baud rate come from the config when one is given. With --adc firmware the
    ADC board is the sketch firmware_notes/adc_firmware/adc_firmware.ino itself, run in
    simavr (10 bits: its endpoint carries the calibration rescaled for it).
    """
    from ..config import load_config
    from ..virtual.rig import serve

    cfg = load_config(config_path)
    if adc_board == "firmware":
        from ..virtual.adc_firmware import build

        build()
    raise SystemExit(
        serve(object_name, seed, list(faults), cfg, plant=plant, adc=adc_board, servos=servo_kind)
    )


@rig.command("faults")
@json_option
def faults(as_json: bool) -> None:
    """List the faults the virtual devices can inject.

    A spec is DEVICE.FAULT[=VALUE][@AFTER_S], for --fault of 'rig virtual', 'rig check
    --virtual' and 'collect --virtual'; AFTER_S counts from the device's start of work
    (torque on, or the start of streaming).
    """
    from ..virtual.rig import known_faults

    table = known_faults()
    if as_json:
        print_json(table)
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    t = Table("spec", "what it does", show_header=True, header_style="bold")
    for device, entries in table.items():
        for name, what in entries.items():
            t.add_row(f"{device}.{name}", escape(what.strip()))  # "[@T]" is not rich markup
    Console().print(t)
