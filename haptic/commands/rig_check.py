"""``haptic rig check``: is every device of the rig working?"""

from __future__ import annotations

import click

from ._common import config_option, json_option, print_json

_STYLE = {"pass": "green", "warn": "yellow", "fail": "bold red"}


def register(cli: click.Group) -> None:
    cli.commands["rig"].add_command(check)


@click.command("check")
@config_option
@click.option("--virtual", is_flag=True,
              help="Start a virtual rig for the check and stop it afterwards (a rehearsal without hardware).")
@click.option("--fault", "faults", multiple=True, metavar="SPEC",
              help="With --virtual: inject a fault, e.g. adc.stuck=1, servos.stall (repeatable).")
@click.option("--seed", type=int, default=None,
              help="With --virtual: seed of the virtual rig (its object pose and sensor pattern), to repeat a check.")
@click.option("--seconds", "stream_s", type=click.FloatRange(0.2, 30.0), default=1.0, show_default=True,
              help="How long each stream (ADC, Tekscan) is watched.")
@click.option("--adc", "adc_board", type=click.Choice(["twin", "firmware"]), default="twin", show_default=True,
              help="With --virtual: the ADC board is the Python twin, or the real firmware run in simavr "
                   "(built with make -C firmware_notes/adc_firmware).")
@json_option
def check(config_path: str | None, virtual: bool, faults: tuple[str, ...], seed: int | None, stream_s: float,
          adc_board: str, as_json: bool) -> None:
    """Check every device: servos, the ADC board, the Tekscan source.

    Servos: ping, model, firmware, input voltage, temperature, hardware error, latency
    timer. ADC board: identify, achieved rate, link errors, channels not stuck at a rail.
    Tekscan: frames arriving, rate, saturated and dead sensels. Prints a table with pass,
    warn or fail and what to do for each problem; exits 1 when any check fails.
    --json prints one object: {"ok": bool, "checks": [{"device", "check", "status",
    "value", "hint"}]}.
    """
    from ..acquisition.rig_check import check_rig, passed
    from ..config import load_config
    from ..errors import ConfigError, UsageError

    cfg = load_config(config_path)
    progress = None if as_json else _progress
    if (faults or seed is not None) and not virtual:
        raise UsageError(f"{'--fault' if faults else '--seed'} only applies to a virtual rig", hint="add --virtual")
    if adc_board != "twin" and not virtual:
        raise UsageError("--adc only applies to a virtual rig", hint="add --virtual")
    extra: dict = {}
    if virtual:
        from ..virtual.rig import VirtualRig

        with VirtualRig(faults=list(faults), seed=seed, config_path=cfg.path, adc=adc_board) as rig:
            missing = {"tekscan"} - set(rig.endpoints)
            results = check_rig(rig.config(cfg), stream_s=stream_s, not_served=missing, progress=progress)
        extra = {"virtual": True, "faults": list(faults), "seed": seed, "adc": adc_board}
        title = "virtual rig" + (" (ADC firmware in simavr)" if adc_board == "firmware" else "")
        title += (f" with faults {', '.join(faults)}" if faults else "")
    else:
        if not cfg.is_configured:
            raise ConfigError("no rig is described (servos.port is not set in any haptic.toml)",
                              hint="describe the rig with 'haptic config init', or rehearse with "
                                   "'haptic rig check --virtual'")
        results = check_rig(cfg, stream_s=stream_s, progress=progress)
        title = f"rig of {cfg.path}" if cfg.path else "rig"
    ok = passed(results)
    if as_json:
        print_json({"ok": ok, "checks": [r.to_dict() for r in results], **extra})
    else:
        _print_table(title, results, ok)
    if not ok:
        raise SystemExit(1)


def _progress(device: str) -> None:
    click.echo(f"checking {device}...", err=True)


def _print_table(title: str, results, ok: bool) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=escape(f"haptic rig check: {title}"), title_justify="left")
    for col in ("device", "check", "status", "value", "what to do"):
        table.add_column(col, overflow="fold")
    for r in results:
        table.add_row(escape(r.device), escape(r.check), f"[{_STYLE[r.status]}]{r.status}[/]",
                      escape(r.value), escape(r.hint))
    console = Console()
    console.print(table)
    fails = sum(r.status == "fail" for r in results)
    warns = sum(r.status == "warn" for r in results)
    if ok:
        console.print(f"[green]all devices pass[/]{f' ({warns} warning(s))' if warns else ''}")
        return
    console.print(f"[bold red]{fails} check(s) failed[/]{f', {warns} warning(s)' if warns else ''}:")
    # One unwrapped line per failure, whatever the terminal width: easy to read out or paste.
    for r in results:
        if r.status == "fail":
            console.print(escape(f"  {r.device} {r.check}: {r.value} -> {r.hint}"), soft_wrap=True)
