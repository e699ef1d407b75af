"""``haptic rig setup``: new XL430-W250 servos to the rig's IDs, baud rate and settings."""

from __future__ import annotations

import sys

import click

from ._common import config_option, json_option, print_json

XL430_BAUDS = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)


def register(rig: click.Group) -> None:
    rig.add_command(setup)


@click.command("setup")
@config_option
@click.option(
    "--port",
    default=None,
    help="Servo port (default: servos.port of the config), e.g. /dev/ttyUSB0 or the "
    "port printed by 'haptic rig virtual'.",
)
@click.option(
    "--baud",
    "bauds",
    type=click.Choice([str(b) for b in XL430_BAUDS]),
    multiple=True,
    help="Scan only at this baud rate (repeatable; default: all eight of the XL430, which "
    "takes several seconds, most of them at 9600).",
)
@click.option("--yes", "-y", is_flag=True, help="Apply the changes without asking.")
@click.option("--dry-run", is_flag=True, help="Scan and show the changes; write nothing.")
@json_option
def setup(
    config_path: str | None,
    port: str | None,
    bauds: tuple[str, ...],
    yes: bool,
    dry_run: bool,
    as_json: bool,
) -> None:
    """Set up new servos: find them at any XL430 baud rate and ID, then give the left and
    right finger the config's IDs (1, 2) and baud rate (1 Mbps), Return Delay Time 0, the
    PWM Limit (servos.pwm_limit), PWM mode, the Shutdown conditions the driver relies on,
    and Bus Watchdog off. Shows the changes and asks first; checks model and firmware.

    New servos all leave the factory as ID 1 at 57600 bit/s, so connect them ONE AT A TIME:
    the left finger's first, run this, then add the right one and run it again. A servo
    already at a finger's ID and the rig's speed keeps its finger.

    Example:

      haptic rig setup --port /dev/ttyUSB0 --dry-run

    --json prints one object: {"port", "found": [...], "plans": [{"finger", "target_id",
    "changes": [{"register", "address", "old", "new"}]}], "applied"} (with --yes or --dry-run).
    """
    from ..acquisition import servo_setup as ss
    from ..config import load_config
    from ..errors import UsageError

    cfg = load_config(config_path)
    if as_json and not (yes or dry_run):
        raise UsageError("--json cannot ask first", hint="add --yes to apply, or --dry-run")
    bus = ss.SetupBus(_port(port, cfg))
    try:
        progress = (
            None if as_json else (lambda b: click.echo(f"scanning at {b} bit/s...", err=True))
        )
        report = ss.survey(bus, cfg, tuple(int(b) for b in bauds) or ss.SCAN_ORDER, progress)
        pending = any(p.changes for p in report.plans)
        if not as_json:
            _show(report)
        if pending and not dry_run:
            if not yes and not _confirm():
                raise SystemExit(1)
            ss.apply(bus, report.plans)
            report.applied = True
    finally:
        bus.close()
    if as_json:
        print_json(report.to_dict())
    elif report.applied:
        click.echo("done: the servos now have the rig's settings ('haptic rig check' to confirm)")
    elif not pending:
        click.echo("nothing to change: the servos already have the rig's settings")


def _port(port: str | None, cfg) -> str:
    from ..errors import UsageError

    port = port or cfg.servos.port
    if not port or port.startswith("virtual://"):
        raise UsageError(
            "no servo port",
            hint="give --port (e.g. /dev/ttyUSB0, or the port 'haptic rig virtual' prints) "
            "or set servos.port in haptic.toml",
        )
    return port


def _confirm() -> bool:
    from ..errors import UsageError

    if not sys.stdin.isatty():
        raise UsageError("cannot ask for confirmation without a terminal", hint="add --yes")
    return click.confirm("write these changes?", default=False)


def _show(report) -> None:
    from rich.console import Console
    from rich.table import Table

    from ..text import markup

    t = Table("finger", "servo", "register", "now", "set to", header_style="bold")
    for p in report.plans:
        where = f"id {p.found.servo_id} @ {p.found.baudrate} bit/s, firmware v{p.found.firmware}"
        if not p.changes:
            t.add_row(p.finger, markup(where), "(all as the rig needs)", "", "")
        for c in p.changes:
            t.add_row(
                p.finger, markup(where), f"{c.register} ({c.address})", str(c.old), str(c.new)
            )
    skipped = ", ".join(map(str, report.skipped_baudrates))
    if skipped:
        Console().print(f"not scanned (the port does not take them): {skipped} bit/s")
    Console().print(f"servos on {markup(report.port)}:")
    Console().print(t)
