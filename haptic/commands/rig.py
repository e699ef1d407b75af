"""``haptic rig``: the rig's devices (``rig virtual`` serves the virtual rig; ``rig check`` joins)."""

from __future__ import annotations

import click

from ._common import config_option


def register(cli: click.Group) -> None:
    cli.add_command(rig)


@click.group()
def rig() -> None:
    """The gripper rig: serve a virtual one, check the real one."""


@rig.command("virtual")
@click.option("--object", "object_name", default=None, help="Object between the fingers (physics model).")
@click.option("--seed", type=int, default=None, help="Random seed of the physics and sensor noise.")
@click.option("--fault", "faults", multiple=True, metavar="SPEC",
              help="Inject a fault, e.g. servos.drop_reply=0.2, servos.overload@1.5 (repeatable).")
@click.option("--plant", type=click.Choice(["gripper", "simple"]), default="gripper", show_default=True,
              help="Physics: the gripper with the object, or free fingers with nothing to grasp.")
@config_option
def virtual(object_name: str | None, seed: int | None, faults: tuple[str, ...], plant: str,
            config_path: str | None) -> None:
    """Serve the virtual rig in the foreground until Ctrl-C or SIGTERM.

    The first line on stdout is one JSON object naming the endpoints, e.g.
    {"servos": {"port": "/dev/pts/5", "baudrate": 1000000, "ids": [1, 2]}}; connect to
    them as to the hardware (the dynamixel-sdk, pyserial, or another haptic process).
    Servo ids and baud rate come from the config when one is given.
    """
    from ..config import load_config
    from ..virtual.rig import serve

    cfg = load_config(config_path)
    raise SystemExit(serve(object_name, seed, list(faults), cfg, plant=plant))
