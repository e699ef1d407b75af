"""``haptic rig check``: is every device of the rig working?"""

from __future__ import annotations

import click

from ._common import adc_board_option, config_option, device_option, json_option, print_json


def register(cli: click.Group) -> None:
    cli.commands["rig"].add_command(check)


@click.command("check")
@config_option
@click.option(
    "--virtual",
    is_flag=True,
    help="Start a virtual rig for the check and stop it afterwards (a rehearsal without hardware).",
)
@click.option(
    "--fault",
    "faults",
    multiple=True,
    metavar="SPEC",
    help="With --virtual (or virtual:// devices in the config): inject a fault, e.g. adc.stuck=1, "
    "servos.stall (repeatable).",
)
@click.option(
    "--seed",
    type=int,
    default=None,
    help="With --virtual: seed of the virtual rig (its object pose and sensor pattern), to repeat a check.",
)
@click.option(
    "--seconds",
    "stream_s",
    type=click.FloatRange(0.2, 30.0),
    default=1.0,
    show_default=True,
    help="How long each stream (ADC, Tekscan) is watched.",
)
@adc_board_option
@device_option
@json_option
def check(
    config_path: str | None,
    virtual: bool,
    faults: tuple[str, ...],
    seed: int | None,
    stream_s: float,
    adc_board: str,
    device_urls: tuple[str, ...],
    as_json: bool,
) -> None:
    """Check every device: servos, the ADC board, the Tekscan source.

    Servos: ping, model, firmware, input voltage, temperature, hardware error, latency
    timer. ADC board: identify, achieved rate, link errors, channels not stuck at a rail.
    Tekscan: frames arriving, rate, saturated and dead sensels. Prints a table with pass,
    warn or fail and what to do for each problem; exits 1 when any check fails.
    --json prints one object: {"ok": bool, "checks": [{"device", "check", "status",
    "value", "hint"}]}.
    """
    from .. import devices
    from ..acquisition.rig_check import check_rig, passed
    from ..config import load_config
    from ._render import print_check_table

    cfg = devices.select(
        load_config(config_path),
        virtual=virtual,
        seed=seed,
        faults=faults,
        urls=device_urls,
        adc_board=adc_board,
    )
    progress = None if as_json else _progress
    with devices.served(cfg) as rig:
        results = check_rig(
            rig.config,
            stream_s=stream_s,
            not_served=set(devices.KINDS) - rig.available,
            progress=progress,
        )
    ok = passed(results)
    if as_json:
        print_json({"ok": ok, "checks": [r.to_dict() for r in results], **rig.json_fields})
    else:
        print_check_table(rig.title, results, ok)
    if not ok:
        raise SystemExit(1)


def _progress(device: str) -> None:
    click.echo(f"checking {device}...", err=True)
