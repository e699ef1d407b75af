"""Dataset commands: import, validate, info, pack, show, clean. Each calls haptic.dataset."""

from __future__ import annotations

import sys

import click

from ..errors import DatasetError
from ..text import clean, markup, one_line
from ._common import json_option, print_json

_DATASET = click.Path(exists=True, file_okay=True, dir_okay=True)
#: validate: a kind of finding seen more often than this is printed as one line with a count
_GROUP_OVER = 3
_EXAMPLES = 3


def _progress(console_stderr: bool = True, *, transient: bool = False):
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=console_stderr)
    # off where stderr is not a terminal: a bar drawn into a log leaves blank lines there;
    # no markup: the item is a file's or an object's name
    return Progress(
        TextColumn("{task.description}", markup=False),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("elapsed"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[item]}", markup=False),
        console=console,
        transient=transient,
        disable=not console.is_terminal,
    )


@click.group("import")
def import_group() -> None:
    """Import grasps recorded elsewhere into a dataset directory."""


@import_group.command("lhf")
@click.argument("src", type=click.Path(exists=True, file_okay=False))
@click.option(
    "-o",
    "--output",
    "dest",
    required=True,
    type=click.Path(file_okay=False),
    help="Dataset directory to import into (created if absent).",
)
@click.option(
    "--objects", default=None, help="Only these objects, comma-separated (e.g. sponge_tube,ball_l)."
)
@click.option(
    "--max-objects", type=click.IntRange(min=1), default=None, help="Only the first N objects."
)
@json_option
def import_lhf_cmd(
    src: str, dest: str, objects: str | None, max_objects: int | None, as_json: bool
) -> None:
    """Import the published LSTM-Haptic-Fusion dataset (.mat files) from SRC.

    Pairs the kinesthetic and tactile files of each grasp by object folder and grasp
    number, converts the tactile frames to (21, 28, 50) raw units, and skips files that
    are not grasps. Importing again adds only what is missing.
    """
    from ..dataset.importers.lhf import import_lhf

    wanted = [o.strip() for o in objects.split(",") if o.strip()] if objects else None
    with _progress() as prog:
        task = prog.add_task("importing grasps", total=None, item="")

        def tick(done: int, total: int, item: str) -> None:
            prog.update(task, completed=done, total=total, item=clean(item, 60))

        report = import_lhf(src, dest, objects=wanted, max_objects=max_objects, progress=tick)
    if as_json:
        print_json(report.to_dict())
        return
    click.echo(
        f"imported {report.imported} grasps of {len(report.objects)} objects into "
        f"{clean(report.dest)} "
        f"({report.with_tactile} with tactile, {report.kinesthetic_only} kinesthetic only, "
        f"{report.tactile_only} tactile only); {report.already_present} already there"
    )
    for folder in report.empty_folders:
        click.echo(f"ignored empty folder {clean(folder)} (no grasps)")
    for d, n in report.not_imported_dirs.items():
        click.echo(
            f"not imported: {clean(d)}/ ({n} files; the same grasps scaled to 0..1, raw degrees kept instead)"
        )
    reasons: dict[str, int] = {}
    for s in report.skipped:
        reasons[s.reason] = reasons.get(s.reason, 0) + 1
    for reason, n in sorted(reasons.items()):
        click.echo(f"skipped {n} file(s): {one_line(reason)}")


@click.command("validate")
@click.argument("dataset", type=_DATASET)
@click.option(
    "--fail-on",
    type=click.Choice(["warn", "error"]),
    default="error",
    show_default=True,
    help="Exit 1 when a finding of this severity or worse is present.",
)
@click.option(
    "--no-resample-check", is_flag=True, help="Skip re-deriving resampled arrays from raw streams."
)
@click.option("--show-info", is_flag=True, help="Also list findings of severity info.")
@click.option(
    "--summary",
    "mode",
    flag_value="summary",
    help="One line per kind of finding: its count and a few example files.",
)
@click.option(
    "--all",
    "mode",
    flag_value="all",
    help="Every finding on its own lines (default: a kind found more than "
    f"{_GROUP_OVER} times is one line with its count and examples).",
)
@json_option
@click.pass_context
def validate_cmd(
    ctx: click.Context,
    dataset: str,
    fail_on: str,
    no_resample_check: bool,
    show_info: bool,
    mode: str | None,
    as_json: bool,
) -> None:
    """Check a dataset directory or packed file; exit 1 if anything reaches --fail-on."""
    from ..dataset.validate import validate

    if sys.stderr.isatty() and not as_json:
        with _progress(transient=True) as prog:
            task = prog.add_task("validating", total=None, item="")
            report = validate(
                dataset,
                resample=not no_resample_check,
                progress=lambda d, t: prog.update(task, completed=d, total=t),
            )
    else:
        report = validate(dataset, resample=not no_resample_check)
    failed = report.fails(fail_on)
    if as_json:
        out = report.to_dict()
        out["fail_on"], out["ok"] = fail_on, not failed
        print_json(out)
    else:
        _print_findings(report, show_info, mode or "grouped")
        verdict = "FAILED" if failed else "ok"
        click.echo(
            f"{verdict}: {report.grasps_checked} grasp file(s) checked in {clean(report.path)}; "
            f"{report.count('error')} error(s), {report.count('warn')} warning(s), "
            f"{report.count('info')} note(s)"
        )
    ctx.exit(1 if failed else 0)


def _print_findings(report, show_info: bool, mode: str = "grouped") -> None:
    """``all``: every finding; ``summary``: one line per (severity, code); ``grouped``: as
    ``all`` for kinds found at most :data:`_GROUP_OVER` times, as ``summary`` for the rest."""
    order = {"error": 0, "warn": 1, "info": 2}
    rows = [f for f in report.findings if show_info or f.severity != "info"]
    kinds: dict[tuple[str, str], list] = {}
    for f in sorted(rows, key=lambda f: (order[f.severity], f.code, f.file or "")):
        kinds.setdefault((f.severity, f.code), []).append(f)
    for (severity, code), found in kinds.items():
        if mode == "all" or (mode == "grouped" and len(found) <= _GROUP_OVER):
            for f in found:
                click.echo(f"{f.severity:5} {_where(f)}: [{f.code}] {one_line(f.message)}")
                if f.hint:
                    click.echo(f"      hint: {one_line(f.hint)}")
            continue
        files = [_where(f) for f in found]
        examples = ", ".join(files[:_EXAMPLES]) + (
            f" and {len(files) - _EXAMPLES} more" if len(files) > _EXAMPLES else ""
        )
        click.echo(f"{severity:5} [{code}] x{len(found)}: {examples}")
        # one example per distinct hint: a kind can mean different things (2 copies of a grasp
        # vs 50 grasps sharing one array) and each reading needs its own advice
        by_hint: dict[str, object] = {}
        for f in found:
            by_hint.setdefault(f.hint, f)
        for f in list(by_hint.values())[:_EXAMPLES]:
            click.echo(f"      e.g. {one_line(f.message)}")
            if f.hint:
                click.echo(f"      hint: {one_line(f.hint)}")
    if mode == "grouped" and any(len(v) > _GROUP_OVER for v in kinds.values()):
        click.echo("(repeated kinds are grouped; --all lists every finding, --json gives them all)")


def _where(finding) -> str:
    return clean(finding.file) if finding.file else "(dataset)"


@click.command("info")
@click.argument("dataset", type=_DATASET)
@click.option(
    "--grasps", "list_grasps", is_flag=True, help="Also list every grasp (uuid, label, file)."
)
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
    con.print(
        f"[bold]{markup(info['path'])}[/] ({info['kind']}): {info['grasps']} grasps of "
        f"{info['object_count']} objects, schema {', '.join(info['schema_versions']) or '-'}"
    )
    table = Table("object", "grasps", "with tactile")
    for label, n in info["objects"].items():
        table.add_row(markup(label), str(n), str(info["tactile_per_object"].get(label, 0)))
    con.print(table)
    for key in ("sources", "sessions", "modalities"):
        if key in info:
            con.print(f"{key}: " + ", ".join(f"{markup(k)} {v}" for k, v in info[key].items()))
    con.print(
        "shapes: "
        + "; ".join(
            f"{m} " + ", ".join(f"{s} ({n})" for s, n in v.items())
            for m, v in info["shapes"].items()
            if v
        )
    )
    for key, name, absent in (
        ("squeeze_window_s", "squeeze window (resampled)", "not recorded"),
        ("ep_duration_s", "whole EP", "not recorded (no EP description or raw streams)"),
    ):
        d = info[key]
        if d.get("count"):
            con.print(
                f"{name}: {d['min']:.2f}..{d['max']:.2f} s (median {d['median']:.2f}, {d['count']} grasps)"
            )
        else:
            con.print(f"{name}: {absent}")
    stopped = info.get("stopped_early", {})
    if stopped.get("count"):
        con.print(
            f"stopped early (when sure): {stopped['count']} grasps, at "
            f"{100 * stopped['min']:.0f}..{100 * stopped['max']:.0f} % of the squeeze "
            f"(median {100 * stopped['median']:.0f} %); left out of train, evaluate and pack"
        )
    if info.get("unreadable"):
        con.print(f"[red]{len(info['unreadable'])} unreadable file(s)[/]: run 'haptic validate'")
    if info.get("temp_leftovers"):
        con.print(
            f"[yellow]{info['temp_leftovers']} temporary leftover(s)[/]: "
            f"'haptic clean {markup(info['path'])}'"
        )
    if list_grasps:
        for g in info["grasp_list"]:
            con.print(
                f"{markup(g['uuid'])}  {markup(g['label'])}  {','.join(g['modalities'])}  "
                f"{markup(g.get('file', ''))}"
            )


@click.command("pack")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False),
    help="The packed file to write, e.g. dataset.h5 (outside the dataset directory).",
)
@click.option(
    "--raw",
    is_flag=True,
    help="Also keep each grasp's raw streams (servo, potentiometer, tactile samples "
    "at their own rates) under raw/<grasp id>; a bigger file.",
)
@click.option(
    "--skip-invalid",
    is_flag=True,
    help="Leave out grasp files that 'haptic validate' calls an error (each named on stderr).",
)
@json_option
def pack_cmd(dataset: str, output: str, raw: bool, skip_invalid: bool, as_json: bool) -> None:
    """Pack a dataset directory into one compressed file with a SHA-256 manifest.

    The file holds, per grasp (sorted by grasp id): id, object, source, group, the resampled
    kinesthetic (41 x 4 degrees) and tactile (21 x 28 x 50 raw) arrays, and the manifest
    (source file name, its SHA-256, the row's SHA-256). --raw adds the raw streams.
    Refuses what 'haptic validate' calls an error in any grasp file (or, with
    --skip-invalid, leaves those files out).
    """
    from ..dataset.pack import pack_dataset

    skipped: list = []
    with _progress(transient=True) as prog:
        task = prog.add_task("packing: reading grasps", total=None, item="")
        res = pack_dataset(
            dataset,
            output,
            progress=lambda d, t: prog.update(task, completed=d, total=t),
            raw=raw,
            skip_invalid=skip_invalid,
            skipped=skipped,
        )
    for _, reason in skipped:
        click.echo(f"skipped {one_line(reason)}", err=True)
    for _, reason in res.stopped:
        click.echo(f"left out {one_line(reason)}", err=True)
    out = {
        "path": str(res.path),
        "grasps": res.grasps,
        "fingerprint": res.fingerprint,
        "bytes": res.bytes,
        "raw_grasps": res.raw_grasps if raw else None,
        "stopped_early_left_out": len(res.stopped),
    }
    if as_json:
        print_json(out)
    else:
        click.echo(
            f"packed {res.grasps} grasps into {clean(res.path)} ({res.bytes / 1e6:.1f} MB), "
            f"fingerprint {res.fingerprint[:16]}"
            + (f"; raw streams of {res.raw_grasps} grasp(s) kept" if raw else "")
        )


@click.command("show")
@click.argument("dataset", type=_DATASET)
@click.argument("grasp", required=False)
@click.option(
    "-o",
    "--output",
    default="grasp.png",
    show_default=True,
    type=click.Path(dir_okay=False),
    help="Figure to write: .png, .pdf or .svg.",
)
def show_cmd(dataset: str, grasp: str | None, output: str) -> None:
    """Draw one GRASP (uuid, unique uuid prefix, or file name) like the paper's Fig. 2.

    Without GRASP, the dataset's first grasp (by file name); 'haptic info DATASET --grasps'
    lists them. Tactile frames are coloured on the grasp's own range, shown on the colour bar.
    """
    from pathlib import Path

    from ..dataset.figure import grasp_figure

    if Path(dataset).is_file():
        g = _grasp_from_packed(dataset, grasp or "")
    else:
        from ..dataset.store import DatasetStore

        store = DatasetStore(dataset, create=False)
        if grasp is None:
            paths = store.grasp_paths()
            if not paths:
                raise DatasetError(f"{dataset} holds no grasps", hint="record or import some first")
            grasp = paths[0].name
        g = store.read(grasp, raw=False)
    click.echo(f"wrote {clean(grasp_figure(g, output))} ({clean(g.label)}, {clean(g.uuid)})")


def _grasp_from_packed(path: str, key: str):
    from ..dataset.arrays import load_packed
    from ..grasp import Grasp

    a = load_packed(path)
    hits = [i for i, u in enumerate(a.grasp_ids) if str(u).startswith(key)]
    if key == "" and hits:  # no grasp named: the first one
        hits = hits[:1]
    if len(hits) != 1:
        raise DatasetError(
            f"{key!r} matches {len(hits)} grasps in {path}",
            hint=f"give a unique uuid prefix ('haptic info {path} --grasps' lists them)",
        )
    i = hits[0]
    return Grasp(
        label=str(a.labels[i]),
        uuid=str(a.grasp_ids[i]),
        source=str(a.sources[i]),
        started_utc="",
        kinesthetic=a.kinesthetic[i] if a.has_kinesthetic[i] else None,
        tactile=a.tactile[i] if a.has_tactile[i] else None,
        provenance={"group": str(a.groups[i])},
    )


@click.command("export")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["lhf", "parquet"]),
    default="lhf",
    show_default=True,
    help="lhf: the published LSTM-Haptic-Fusion layout (MATLAB .mat per grasp), read by "
    "the paper's notebooks and 'haptic import lhf'. parquet: one row per grasp and a "
    "dataset card (README.md), read by pandas, pyarrow, polars and Hugging Face datasets.",
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(file_okay=False),
    help="A new (or empty) folder to write.",
)
@click.option("--raw", is_flag=True, help="parquet: also the raw streams (raw_* columns).")
@click.option(
    "--license",
    "licence",
    default="unknown",
    show_default=True,
    help="parquet: the card's licence.",
)
@json_option
def export_cmd(dataset: str, fmt: str, output: str, raw: bool, licence: str, as_json: bool) -> None:
    """Write DATASET in another tool's layout.

    lhf: Kinesthetic-Data/<object>_/<object>_<n>.mat holding datos2 (4 x 41 degrees) and
    Tactile_Data_Norm/<object>_/<object>_<n>.mat holding frames2 (50 x 28 x 21, raw / 255).
    parquet: data/train-00000-of-00001.parquet and README.md (docs/dataset.md, "Parquet").
    (A LeRobot export is not offered: the lerobot package pins torch < 2.11, see docs/dataset.md.)

    \b
      haptic export lhf_grasps --format parquet -o lhf_parquet --license CC-BY-4.0
    """
    from ..dataset.export import export_lhf
    from ..dataset.parquet import export_parquet

    with _progress(transient=True) as prog:
        task = prog.add_task("exporting", total=None, item="")

        def tick(d: int, t: int, item: str) -> None:
            prog.update(task, completed=d, total=t, item=clean(item, 60))

        if fmt == "parquet":
            res = export_parquet(dataset, output, raw=raw, license=licence, progress=tick)
        else:
            res = export_lhf(dataset, output, progress=tick)
    if as_json:
        print_json(res.to_dict())
    elif fmt == "parquet":
        click.echo(
            f"exported {res.grasps} grasps of {len(res.objects)} objects to {clean(res.dest)} "
            f"({res.bytes / 1e6:.1f} MB Parquet and a README.md card), fingerprint {res.fingerprint[:16]}"
        )
    else:
        click.echo(
            f"exported {res.grasps} grasps of {len(res.objects)} objects to {clean(res.dest)} "
            f"({res.kinesthetic_files} kinesthetic, {res.tactile_files} tactile .mat files)"
            + (
                f"; {res.renumbered} numbered by file order (no imported grasp number)"
                if res.renumbered
                else ""
            )
            + (
                f"; {len(res.stopped)} grasp(s) stopped early left out (the layout has 41 steps)"
                if res.stopped
                else ""
            )
        )


@click.command("clean")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option("--dry-run", is_flag=True, help="Only list what would be removed.")
@click.option(
    "--include-live",
    is_flag=True,
    help="Also remove temporaries of writers that still seem to run on this host.",
)
@json_option
def clean_cmd(dataset: str, dry_run: bool, include_live: bool, as_json: bool) -> None:
    """Remove temporary files left by interrupted writes (never a finished grasp)."""
    from ..dataset.store import DatasetStore

    store = DatasetStore(dataset, create=False)
    paths = (
        store.removable_leftovers(include_live=include_live)
        if dry_run
        else store.remove_leftovers(include_live=include_live)
    )
    kept = [p.name for p in store.temp_leftovers() if p not in set(paths)]
    if as_json:
        print_json(
            {
                "removed" if not dry_run else "would_remove": [p.name for p in paths],
                "kept_live": kept,
            }
        )
        return
    verb = "would remove" if dry_run else "removed"
    for p in paths:
        click.echo(f"{verb} {clean(p.name)}")
    click.echo(
        f"{verb} {len(paths)} temporary file(s) from {clean(dataset)}"
        + (
            f"; kept {len(kept)} of writers still running (--include-live removes them)"
            if kept
            else ""
        )
    )


def register(cli: click.Group) -> None:
    for cmd in (import_group, validate_cmd, info_cmd, pack_cmd, show_cmd, export_cmd, clean_cmd):
        cli.add_command(cmd)
