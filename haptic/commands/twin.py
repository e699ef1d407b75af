"""``haptic twin``: the virtual rig as a simulator (grasps in simulated time, system
identification of the object catalog against the published grasps)."""

from __future__ import annotations

import click

from ._common import config_option, json_option, print_json

CATALOG_HELP = (
    "Object catalog: fitted (default, fitted to the published grasps), builtin (the hand-"
    "chosen one), or a catalog file from 'haptic twin fit'."
)


def register(cli: click.Group) -> None:
    cli.add_command(twin)


@click.group()
def twin() -> None:
    """The virtual rig as a simulator: generate grasps fast, fit the objects to real data."""


@twin.command("generate")
@click.option(
    "--object",
    "objects",
    default="all",
    show_default=True,
    help="A catalog object, several separated by commas, or 'all' (the 36 published).",
)
@click.option("--grasps", type=int, default=5, show_default=True, help="Grasps per object.")
@click.option(
    "--seed",
    type=int,
    default=0,
    show_default=True,
    help="Seed of each object's poses and noise (as 'collect --virtual --seed').",
)
@click.option("-o", "--out", required=True, help="Dataset directory to write the grasps into.")
@click.option("--catalog", default=None, help=CATALOG_HELP)
@config_option
@json_option
def generate(
    objects: str,
    grasps: int,
    seed: int,
    out: str,
    catalog: str | None,
    config_path: str | None,
    as_json: bool,
) -> None:
    """Simulate grasps of virtual objects in simulated time and write them as 'collect' does.

    The plant, the EP and every sensor's model (servo position/PWM/load, the ADC pots,
    the Tekscan frames) run on a simulated clock, and each grasp is resampled and stored
    with the schema of 'haptic collect --virtual' (source virtual; seed and catalog
    version in its notes). Example:

        haptic twin generate --object all --grasps 5 --seed 1000 -o V && haptic validate V
    """
    from rich.progress import Progress

    from ..config import load_config
    from ..virtual.generate import generate as run
    from ..virtual.generate import object_names

    cfg = load_config(config_path)
    names = object_names(objects, catalog)
    with Progress(transient=True, disable=as_json) as bar:
        task = bar.add_task("simulating grasps", total=len(names) * grasps)
        summary = run(
            names, grasps, seed, out, cfg, catalog=catalog, on_grasp=lambda *_: bar.advance(task)
        )
    if as_json:
        print_json(summary.to_dict())
    else:
        click.echo(
            f"{len(summary.written)} grasps of {len(names)} object(s) written into "
            f"{out} (catalog {summary.catalog}, seed {seed}, "
            f"{summary.simulated_s:.0f} s simulated)"
        )


@twin.command("fit")
@click.argument("dataset")
@click.option("-o", "--out", required=True, help="Catalog file (TOML) to write.")
@click.option(
    "--object",
    "objects",
    default="all",
    show_default=True,
    help="Objects to fit: one, several separated by commas, or 'all'.",
)
@click.option(
    "--budget",
    type=int,
    default=60,
    show_default=True,
    help="Model evaluations per object (each is one simulated squeeze).",
)
@click.option(
    "--start",
    default="builtin",
    show_default=True,
    help="Catalog whose entries start the fit (and fill objects not fitted).",
)
@json_option
def fit(dataset: str, out: str, objects: str, budget: int, start: str, as_json: bool) -> None:
    """Fit each object's plant parameters to real grasps; write a catalog file.

    DATASET holds real grasps (e.g. the published ones: 'haptic import lhf SRC -o lhf').
    Per object, scipy's least squares fits the contact angles, distal wrap, stiffness,
    give and wrap gain to the mean of the 41 kinesthetic steps; the pose spread comes from
    the real spread, the contact patch's pressure gain from the real tactile load. Example:

        haptic twin fit lhf -o catalog.toml && HAPTIC_VIRTUAL_CATALOG=catalog.toml haptic twin generate -o V
    """
    from rich.progress import Progress

    from ..virtual.fit import fit_catalog
    from ..virtual.generate import object_names

    names = object_names(objects)
    with Progress(transient=True, disable=as_json) as bar:
        task = bar.add_task("fitting objects", total=len(names))
        report = fit_catalog(
            dataset, names, out, budget=budget, start=start, on_object=lambda *_: bar.advance(task)
        )
    if as_json:
        print_json(report.to_dict())
    else:
        for row in report.rows:
            click.echo(
                f"{row.name:28s} rms {row.rms_before_deg:6.2f} -> {row.rms_after_deg:6.2f} deg"
            )
        click.echo(f"catalog {report.version} written to {out}")
