"""Dataset commands: import, validate, info, pack, show, clean. Each calls haptic.dataset."""

from __future__ import annotations

import sys

import click

from ..errors import DatasetError
from ._common import json_option, print_json

_DATASET = click.Path(exists=True, file_okay=True, dir_okay=True)


def _progress(console_stderr: bool = True, *, transient: bool = False):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TextColumn("{task.fields[item]}"),
                    console=Console(stderr=console_stderr), transient=transient)


@click.group("import")
def import_group() -> None:
    """Import grasps recorded elsewhere into a dataset directory."""


@import_group.command("lhf")
@click.argument("src", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", "dest", required=True, type=click.Path(file_okay=False),
              help="Dataset directory to import into (created if absent).")
@click.option("--objects", default=None, help="Only these objects, comma-separated (e.g. sponge_tube,ball_l).")
@click.option("--max-objects", type=click.IntRange(min=1), default=None, help="Only the first N objects.")
@json_option
def import_lhf_cmd(src: str, dest: str, objects: str | None, max_objects: int | None, as_json: bool) -> None:
    """Import the published LSTM-Haptic-Fusion dataset (.mat files) from SRC.

    Pairs the kinesthetic and tactile files of each grasp by object folder and grasp
    number, converts the tactile frames to (21, 28, 50) raw units, and skips files that
    are not grasps. Importing again adds only what is missing.
    """
    from ..dataset.importers.lhf import import_lhf

    wanted = [o.strip() for o in objects.split(",") if o.strip()] if objects else None
    with _progress() as prog:
        task = prog.add_task("importing", total=None, item="")

        def tick(done: int, total: int, item: str) -> None:
            prog.update(task, completed=done, total=total, item=item)

        report = import_lhf(src, dest, objects=wanted, max_objects=max_objects, progress=tick)
    if as_json:
        print_json(report.to_dict())
        return
    click.echo(f"imported {report.imported} grasps of {len(report.objects)} objects into {report.dest} "
               f"({report.with_tactile} with tactile, {report.kinesthetic_only} kinesthetic only, "
               f"{report.tactile_only} tactile only); {report.already_present} already there")
    for folder in report.empty_folders:
        click.echo(f"ignored empty folder {folder} (no grasps)")
    for d, n in report.not_imported_dirs.items():
        click.echo(f"not imported: {d}/ ({n} files; the same grasps scaled to 0..1, raw degrees kept instead)")
    reasons: dict[str, int] = {}
    for s in report.skipped:
        reasons[s.reason] = reasons.get(s.reason, 0) + 1
    for reason, n in sorted(reasons.items()):
        click.echo(f"skipped {n} file(s): {reason}")


@click.command("validate")
@click.argument("dataset", type=_DATASET)
@click.option("--fail-on", type=click.Choice(["warn", "error"]), default="error", show_default=True,
              help="Exit 1 when a finding of this severity or worse is present.")
@click.option("--no-resample-check", is_flag=True, help="Skip re-deriving resampled arrays from raw streams.")
@click.option("--show-info", is_flag=True, help="Also list findings of severity info.")
@json_option
@click.pass_context
def validate_cmd(ctx: click.Context, dataset: str, fail_on: str, no_resample_check: bool,
                 show_info: bool, as_json: bool) -> None:
    """Check a dataset directory or packed file; exit 1 if anything reaches --fail-on."""
    from ..dataset.validate import validate

    if sys.stderr.isatty() and not as_json:
        with _progress(transient=True) as prog:
            task = prog.add_task("validating", total=None, item="")
            report = validate(dataset, resample=not no_resample_check,
                              progress=lambda d, t: prog.update(task, completed=d, total=t))
    else:
        report = validate(dataset, resample=not no_resample_check)
    failed = report.fails(fail_on)
    if as_json:
        out = report.to_dict()
        out["fail_on"], out["ok"] = fail_on, not failed
        print_json(out)
    else:
        _print_findings(report, show_info)
        verdict = "FAILED" if failed else "ok"
        click.echo(f"{verdict}: {report.grasps_checked} grasp file(s) checked in {report.path}; "
                   f"{report.count('error')} error(s), {report.count('warn')} warning(s), "
                   f"{report.count('info')} note(s)")
    ctx.exit(1 if failed else 0)


def _print_findings(report, show_info: bool) -> None:
    order = {"error": 0, "warn": 1, "info": 2}
    rows = [f for f in report.findings if show_info or f.severity != "info"]
    for f in sorted(rows, key=lambda f: (order[f.severity], f.file or "", f.code)):
        click.echo(f"{f.severity:5} {f.file or '(dataset)'}: [{f.code}] {f.message}")
        if f.hint:
            click.echo(f"      hint: {f.hint}")


@click.command("info")
@click.argument("dataset", type=_DATASET)
@click.option("--grasps", "list_grasps", is_flag=True, help="Also list every grasp (uuid, label, file).")
@json_option
def info_cmd(dataset: str, list_grasps: bool, as_json: bool) -> None:
    """What a dataset directory or packed file holds."""
    from ..dataset.info import dataset_info

    info = dataset_info(dataset, list_grasps=list_grasps)
    if as_json:
        print_json(info)
        return
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(f"[bold]{info['path']}[/] ({info['kind']}): {info['grasps']} grasps of "
              f"{info['object_count']} objects, schema {', '.join(info['schema_versions']) or '-'}")
    table = Table("object", "grasps", "with tactile")
    for label, n in info["objects"].items():
        table.add_row(label, str(n), str(info["tactile_per_object"].get(label, 0)))
    con.print(table)
    for key in ("sources", "sessions", "modalities"):
        if key in info:
            con.print(f"{key}: " + ", ".join(f"{k} {v}" for k, v in info[key].items()))
    con.print("shapes: " + "; ".join(f"{m} " + ", ".join(f"{s} ({n})" for s, n in v.items())
                                     for m, v in info["shapes"].items() if v))
    for key, name, absent in (("squeeze_window_s", "squeeze window (resampled)", "not recorded"),
                              ("ep_duration_s", "whole EP", "not recorded (no EP description or raw streams)")):
        d = info[key]
        if d.get("count"):
            con.print(f"{name}: {d['min']:.2f}..{d['max']:.2f} s (median {d['median']:.2f}, {d['count']} grasps)")
        else:
            con.print(f"{name}: {absent}")
    if info.get("unreadable"):
        con.print(f"[red]{len(info['unreadable'])} unreadable file(s)[/]: run 'haptic validate'")
    if info.get("temp_leftovers"):
        con.print(f"[yellow]{info['temp_leftovers']} temporary leftover(s)[/]: 'haptic clean {info['path']}'")
    if list_grasps:
        for g in info["grasp_list"]:
            con.print(f"{g['uuid']}  {g['label']}  {','.join(g['modalities'])}  {g.get('file', '')}")


@click.command("pack")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="The packed file to write, e.g. dataset.h5 (outside the dataset directory).")
@json_option
def pack_cmd(dataset: str, output: str, as_json: bool) -> None:
    """Pack a dataset directory into one compressed file with a SHA-256 manifest."""
    from ..dataset.pack import pack_dataset

    with _progress(transient=True) as prog:
        task = prog.add_task("packing", total=None, item="")
        res = pack_dataset(dataset, output, progress=lambda d, t: prog.update(task, completed=d, total=t))
    out = {"path": str(res.path), "grasps": res.grasps, "fingerprint": res.fingerprint, "bytes": res.bytes}
    if as_json:
        print_json(out)
    else:
        click.echo(f"packed {res.grasps} grasps into {res.path} ({res.bytes / 1e6:.1f} MB), "
                   f"fingerprint {res.fingerprint[:16]}")


@click.command("show")
@click.argument("dataset", type=_DATASET)
@click.argument("grasp")
@click.option("-o", "--output", default="grasp.png", show_default=True, type=click.Path(dir_okay=False),
              help="PNG to write.")
def show_cmd(dataset: str, grasp: str, output: str) -> None:
    """Draw one GRASP (uuid, unique uuid prefix, or file name) like the paper's Fig. 2."""
    from pathlib import Path

    from ..dataset.figure import grasp_figure

    if Path(dataset).is_file():
        g = _grasp_from_packed(dataset, grasp)
    else:
        from ..dataset.store import DatasetStore

        g = DatasetStore(dataset, create=False).read(grasp, raw=False)
    click.echo(f"wrote {grasp_figure(g, output)} ({g.label}, {g.uuid})")


def _grasp_from_packed(path: str, key: str):
    from ..dataset.arrays import load_packed
    from ..grasp import Grasp

    a = load_packed(path)
    hits = [i for i, u in enumerate(a.grasp_ids) if str(u).startswith(key)]
    if len(hits) != 1:
        raise DatasetError(f"{key!r} matches {len(hits)} grasps in {path}",
                           hint="give a unique uuid prefix ('haptic info --grasps' lists them)")
    i = hits[0]
    return Grasp(label=str(a.labels[i]), uuid=str(a.grasp_ids[i]), source=str(a.sources[i]), started_utc="",
                 kinesthetic=a.kinesthetic[i] if a.has_kinesthetic[i] else None,
                 tactile=a.tactile[i] if a.has_tactile[i] else None,
                 provenance={"group": str(a.groups[i])})


@click.command("clean")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option("--dry-run", is_flag=True, help="Only list what would be removed.")
@click.option("--include-live", is_flag=True,
              help="Also remove temporaries of writers that still seem to run on this host.")
@json_option
def clean_cmd(dataset: str, dry_run: bool, include_live: bool, as_json: bool) -> None:
    """Remove temporary files left by interrupted writes (never a finished grasp)."""
    from ..dataset.store import DatasetStore

    store = DatasetStore(dataset, create=False)
    paths = store.temp_leftovers() if dry_run else store.remove_leftovers(include_live=include_live)
    if as_json:
        print_json({"removed" if not dry_run else "would_remove": [p.name for p in paths]})
        return
    verb = "would remove" if dry_run else "removed"
    for p in paths:
        click.echo(f"{verb} {p.name}")
    click.echo(f"{verb} {len(paths)} temporary file(s) from {dataset}")


def register(cli: click.Group) -> None:
    for cmd in (import_group, validate_cmd, info_cmd, pack_cmd, show_cmd, clean_cmd):
        cli.add_command(cmd)
