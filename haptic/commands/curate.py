"""Curation commands: remove, restore, relabel, merge; and ``import parquet``.

Each shows its plan, asks (``--yes`` skips the question, ``--dry-run`` stops after the
plan) and calls :mod:`haptic.dataset.curate`, which does the work.
"""

from __future__ import annotations

import contextlib
import shlex
import sys
from pathlib import Path

import click

from ..text import clean, one_line
from ._common import json_option, print_json

_DIR = click.Path(exists=True, file_okay=False)
yes_option = click.option("--yes", "-y", is_flag=True, help="Do it without asking.")
dry_run_option = click.option("--dry-run", is_flag=True, help="Only show what would be done.")


def _command_line(ctx: click.Context) -> str:
    """The command as typed, for the trash log (the test runner's argv is not it)."""
    if Path(sys.argv[0]).name in ("haptic", "__main__.py"):
        return shlex.join(["haptic", *sys.argv[1:]])
    params = {k: v for k, v in ctx.params.items() if v not in (None, False, ())}
    return f"{ctx.command_path} {params}"


def _ask(question: str) -> bool:
    """y to go on; anything else, or no one there (a closed pipe), means no. From a pipe the
    answer is a line, as at the collect prompts."""
    from rich.console import Console

    from ..text import markup_message

    try:
        answer = Console(stderr=True).input(markup_message(question)).strip().lower()
    except EOFError:
        return False
    return answer in ("y", "yes")


def _show(plan, *, dry_run: bool) -> None:
    verb = {"remove": "move to the trash", "restore": "restore", "relabel": "relabel"}
    verb = verb.get(plan.action, "copy")
    for s in plan.steps:
        extra = f" ({clean(s.label_from)} -> {clean(s.label_to)})" if s.label_to else ""
        src = f"{clean(s.source)}/" if s.source else ""
        click.echo(
            f"{'would ' if dry_run else ''}{verb} {src}{clean(s.file)} -> {clean(s.to)}{extra}"
        )
    for u in plan.unchanged:
        click.echo(f"unchanged {clean(u['file'])}: {clean(u['why'])}")


def _run(ctx, store, make_plan, yes: bool, dry_run: bool, as_json: bool) -> None:
    from ..dataset.curate import apply
    from ..dataset.trash import curation_lock
    from ..errors import DatasetError

    if dry_run:  # no lock either: a dry run leaves the dataset as it was, byte for byte
        plan = make_plan()
        if as_json:
            print_json({**plan.to_dict(), "dry_run": True})
        else:
            _show(plan, dry_run=True)
        return
    with curation_lock(store) if store is not None else contextlib.nullcontext():
        plan = make_plan()
        if not as_json:
            _show(plan, dry_run=False)
        go = bool(plan.steps)
        if go and not yes:
            if as_json:
                raise DatasetError("--json needs --yes (or --dry-run): no question is asked")
            go = _ask(f"{plan.action} {len(plan.steps)} grasp(s) in {plan.dataset}? [y/N] ")
            if not go:
                click.echo("nothing was changed")
        if go:
            apply(plan, command=_command_line(ctx))
    if as_json:
        print_json({**plan.to_dict(), "dry_run": False})
    elif plan.done:
        click.echo(f"{plan.action}: {plan.done} grasp(s) in {clean(plan.dataset)}")
    elif not plan.steps:
        click.echo("nothing to do")


@click.command("remove")
@click.argument("dataset", type=_DIR)
@click.argument("grasps", nargs=-1, required=True)
@yes_option
@dry_run_option
@json_option
@click.pass_context
def remove_cmd(ctx, dataset: str, grasps: tuple[str, ...], yes: bool, dry_run: bool, as_json: bool):
    """Move GRASPS (uuid, unique uuid prefix or file name) to DATASET/.trash/.

    Nothing is deleted: 'haptic restore' brings them back, and DATASET/.trash/log.jsonl
    records who removed what and when. Readers, validate, info, pack and train ignore the
    trash. A GRASP that names no grasp (or several) changes nothing.

    \b
      haptic remove recordings 3f2a9c --dry-run
      haptic remove recordings 3f2a9c sponge--0b1e...h5 --yes
    """
    from ..dataset.curate import plan_remove
    from ..dataset.store import DatasetStore

    store = DatasetStore(dataset, create=False)
    _run(ctx, store, lambda: plan_remove(store, list(grasps)), yes, dry_run, as_json)


@click.command("restore")
@click.argument("dataset", type=_DIR)
@click.argument("grasps", nargs=-1)
@yes_option
@dry_run_option
@json_option
@click.pass_context
def restore_cmd(
    ctx, dataset: str, grasps: tuple[str, ...], yes: bool, dry_run: bool, as_json: bool
):
    """Bring GRASPS (default: all) back from DATASET/.trash/; never overwrites a grasp.

    \b
      haptic restore recordings --dry-run      list what the trash holds
      haptic restore recordings 3f2a9c --yes
    """
    from ..dataset.curate import plan_restore
    from ..dataset.store import DatasetStore

    store = DatasetStore(dataset, create=False)
    _run(ctx, store, lambda: plan_restore(store, list(grasps) or None), yes, dry_run, as_json)


@click.command("relabel")
@click.argument("dataset", type=_DIR)
@click.argument("grasps", nargs=-1, required=True)
@click.option("--object", "label", required=True, help="The new object label.")
@yes_option
@dry_run_option
@json_option
@click.pass_context
def relabel_cmd(ctx, dataset, grasps, label: str, yes: bool, dry_run: bool, as_json: bool):
    """Give GRASPS the object label --object; the old label stays in their provenance.

    The file is rewritten atomically under its new name (<label>--<uuid>.h5); its arrays
    are not touched.

    \b
      haptic relabel recordings 3f2a9c 77d0e1 --object sponge_tube --yes
    """
    from ..dataset.curate import plan_relabel
    from ..dataset.store import DatasetStore

    store = DatasetStore(dataset, create=False)
    _run(ctx, store, lambda: plan_relabel(store, list(grasps), label), yes, dry_run, as_json)


@click.command("merge")
@click.argument("sources", nargs=-1, required=True, type=_DIR)
@click.option(
    "-o", "--output", required=True, type=click.Path(file_okay=False), help="Dataset to merge into."
)
@yes_option
@dry_run_option
@json_option
@click.pass_context
def merge_cmd(ctx, sources, output: str, yes: bool, dry_run: bool, as_json: bool):
    """Copy the grasps of SOURCES into OUTPUT (created if absent), joined by uuid.

    Two different grasps with one uuid are refused (both files named) and nothing is
    written; identical copies are written once. The sources are only read.

    \b
      haptic merge lab_monday lab_tuesday -o lab_week --yes
    """
    from ..dataset.curate import plan_merge
    from ..dataset.store import DatasetStore

    plan = plan_merge(list(sources), output)  # refuses before the output is created
    store = None if dry_run or not plan.steps else DatasetStore(Path(output), create=True)
    _run(ctx, store, lambda: plan, yes, dry_run, as_json)


@click.command("parquet")
@click.argument("src", type=click.Path(exists=True))
@click.option(
    "-o",
    "--output",
    "dest",
    required=True,
    type=click.Path(file_okay=False),
    help="Dataset directory.",
)
@json_option
def import_parquet_cmd(src: str, dest: str, as_json: bool) -> None:
    """Import a Parquet export (a folder written by 'haptic export --format parquet', or one
    .parquet file) into a dataset directory. Every row is checked (schema, shapes, finite
    values, labels, unique ids) before any grasp is written.

    \b
      haptic import parquet lhf_parquet -o lhf_again
    """
    from ..dataset.importers.parquet import import_parquet
    from .dataset import _progress

    with _progress(transient=True) as prog:
        task = prog.add_task("importing rows", total=None, item="")
        res = import_parquet(
            src,
            dest,
            progress=lambda r, _, item: prog.update(task, completed=r + 1, item=clean(item, 60)),
        )
    if as_json:
        print_json(res.to_dict())
        return
    click.echo(
        f"imported {res.imported} grasps of {len(res.objects)} objects into {clean(res.dest)}; "
        f"{res.already_present} already there"
    )
    for why in res.notes:
        click.echo(one_line(why))


def register(cli: click.Group) -> None:
    from .dataset import import_group

    for cmd in (remove_cmd, restore_cmd, relabel_cmd, merge_cmd):
        cli.add_command(cmd)
    import_group.add_command(import_parquet_cmd)
