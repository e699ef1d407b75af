"""The ``haptic`` command line: a click group whose commands are a few lines each.

The commands live in :mod:`haptic.commands`, one module per area, so that importing the
CLI stays cheap (torch and h5py are imported only by the commands that need them).
"""

from __future__ import annotations

import sys

import click

from . import __version__
from .errors import HapticError
from .text import one_line

#: modules of haptic.commands, each with a ``register(group)`` function
COMMAND_MODULES = (
    "config_cmd",
    "rig",
    "rig_check",
    "tekscan",
    "dataset",
    "curate",
    "collect",
    "classify",
    "evaluate",
    "view",
    "twin",
)


class HapticGroup(click.Group):
    """Turns a :class:`HapticError` into one line on stderr and its exit code."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except HapticError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            # one line whatever the message holds (a library's text can carry newlines), and
            # a file name or label in it never reaches the terminal as control characters
            click.echo("error: " + one_line(str(exc)), err=True)
            ctx.exit(exc.exit_code)
        except click.ClickException as exc:
            # click's own usage errors quote command-line values; click prints them
            exc.message = one_line(exc.message)
            raise
        except KeyboardInterrupt:
            # click would turn it into "Aborted!" and exit 1; a shell expects 128 + SIGINT
            click.echo("interrupted", err=True)
            ctx.exit(130)
        except SystemExit as exc:
            name = getattr(exc, "signal_name", None)  # a stop signal (stop_signals.Terminated)
            if name:
                try:
                    click.echo(f"terminated by {name}; the servos' torque is off", err=True)
                except OSError:  # SIGHUP: the terminal may be gone
                    pass
            raise


@click.group(cls=HapticGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "-V", "--version", prog_name="haptic")
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.option(
    "--verbose",
    "-v",
    count=True,
    help="Log what the devices do to stderr: -v retries, reconnects, skipped files; -vv everything "
    "(or set HAPTIC_LOG=debug).",
)
@click.pass_context
def cli(ctx: click.Context, debug: bool, verbose: int) -> None:
    """Haptic object recognition with a three-finger underactuated gripper.

    Record grasps with the squeeze-and-release exploratory procedure, manage the
    dataset, and train and evaluate the tactile, kinesthetic and fusion classifiers
    of Pastor et al. (RA-L 2021). Every device has a virtual twin, so everything
    also runs without the rig:

    \b
      haptic rig virtual                 serve a virtual rig until Ctrl-C
      haptic rig check --virtual         check every device of the rig
      haptic collect --object sponge --virtual --grasps 2 --ep-seconds 2 --yes
      haptic validate recordings         check a dataset offline
      haptic import lhf SRC -o D         import the paper's published grasps
      haptic evaluate D --report out     the paper's evaluation protocol

    The rig is described in haptic.toml (see 'haptic config show'); each device's
    port or host there is a path or URL (virtual:// for its virtual twin, spy:// to
    hexdump the ADC board's traffic; docs/devices.md).
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    from .log import setup

    setup(verbose)


def _register_all() -> None:
    import importlib

    for name in COMMAND_MODULES:
        module = importlib.import_module(f"haptic.commands.{name}")
        module.register(cli)


_register_all()


def main() -> None:
    try:
        cli.main(prog_name="haptic", standalone_mode=True)
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
