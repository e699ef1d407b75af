"""``haptic config``: show the effective rig description, or write a template."""

from __future__ import annotations

from pathlib import Path

import click

from ._common import config_option, json_option, print_json


def register(cli: click.Group) -> None:
    cli.add_command(config)


@click.group()
def config() -> None:
    """Show or create the rig description (haptic.toml)."""


@config.command("show")
@config_option
@json_option
def show(config_path: str | None, as_json: bool) -> None:
    """Print the effective config and where each value came from.

    Values not set in any file show 'default'. The file is looked up from --config,
    then $HAPTIC_CONFIG, then ./haptic.toml, then the user config dir.
    """
    from ..config import flatten, load_config

    cfg = load_config(config_path)
    values = flatten(cfg)
    if as_json:
        print_json(
            {
                "path": str(cfg.path) if cfg.path else None,
                "values": values,
                "origins": {k: cfg.origins.get(k, "default") for k in values},
            }
        )
        return
    from rich.console import Console
    from rich.table import Table

    from ..text import markup

    console = Console()
    console.print("config file: " + (markup(cfg.path) if cfg.path else "none found (all defaults)"))
    table = Table(show_header=True, header_style="bold")
    table.add_column("key")
    table.add_column("value")
    table.add_column("from")
    for k, v in values.items():
        table.add_row(
            markup(k), "-" if v is None else markup(v), markup(cfg.origins.get(k, "default"))
        )
    console.print(table)


@config.command("init")
@click.argument("path", type=click.Path(dir_okay=False), default=None, required=False)
@click.option(
    "-o",
    "--output",
    "output",
    type=click.Path(dir_okay=False),
    default=None,
    help="File to write (the same as PATH). Default: ./haptic.toml.",
)
@click.option("--force", is_flag=True, help="Overwrite an existing file.")
def init(path: str | None, output: str | None, force: bool) -> None:
    """Write a commented haptic.toml with every key at its default.

    Edit the ports (servos.port, adc.port, tekscan.host) to describe your rig.
    """
    from ..config import RigConfig, dump_toml
    from ..errors import ConfigError, UsageError

    if path and output and path != output:
        raise UsageError(f"two files to write: {path} and -o {output}", hint="give one of them")
    p = Path(output or path or "haptic.toml")
    if p.exists() and not force:
        raise ConfigError(f"{p} already exists", hint="pass --force to overwrite it")
    try:
        p.write_text(
            "# haptic rig description; see 'haptic config show'\n\n" + dump_toml(RigConfig()),
            encoding="utf-8",
        )
    except OSError as exc:
        raise ConfigError(
            f"cannot write {p}: {exc.strerror or exc}",
            hint="check that the folder exists and is writable",
        ) from None
    click.echo(f"wrote {p}")
