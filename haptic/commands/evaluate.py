"""``haptic evaluate``: the classifiers' recognition rates over repeated splits."""

from __future__ import annotations

import click

from ..text import clean, markup
from ._common import json_option, print_json
from .classify import (
    _Bars,
    _device,
    _load,
    _pct,
    _progress,
    _threads,
    device_option,
    preset_option,
    skip_invalid_option,
    split_options,
)


@click.command("evaluate")
@click.argument("dataset", type=click.Path())
@preset_option
@click.option(
    "--repeats",
    type=click.IntRange(1),
    default=20,
    show_default=True,
    help="Random stratified splits.",
)
@click.option(
    "--train-per-class",
    type=click.IntRange(1),
    default=15,
    show_default=True,
    help="--split paper: training grasps per object; the rest are test grasps.",
)
@split_options
@click.option("--seed", type=int, default=0, show_default=True, help="Repetition r uses seed S+r.")
@click.option(
    "--anytime",
    is_flag=True,
    help="Also score the first 10 %, 20 %, ... of each test grasp's squeeze: the rate against "
    "the share of the squeeze (anytime.png, --json key 'anytime') and stop-when-sure "
    "simulated at thresholds P (key 'stop_when_sure').",
)
@click.option(
    "--neural-arm/--no-neural-arm",
    default=None,
    help="Train the paper's neural fusion and the log-linear fuser (their own networks)  "
    "[default: with --split paper only; under the grouped split the neural fusion "
    "cannot be trained leak-free and stays near chance].",
)
@click.option(
    "-o",
    "--report",
    "report_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Write confusion.png, rates.png (anytime.png) and evaluation.json here.",
)
@click.option(
    "--threads",
    type=click.IntRange(1),
    default=None,
    help="torch CPU threads per repetition  [default: 1]. The results depend on it "
    "(the last digits of a sum), not on --jobs.",
)
@click.option(
    "--jobs",
    type=click.IntRange(1),
    default=1,
    show_default=True,
    help="Repetitions run at once, each in its own process (or Ray task). "
    "The results do not depend on it.",
)
@click.option(
    "--backend",
    type=click.Choice(("local", "ray")),
    default="local",
    show_default=True,
    help="local: a process pool on this machine; ray: Ray tasks (pip install 'haptic-toolkit[ray]').",
)
@click.option(
    "--address",
    default=None,
    metavar="ADDR",
    help="The Ray cluster to use (e.g. ray://head:10001 or auto); default: start "
    "a local one with --jobs CPUs.",
)
@device_option
@skip_invalid_option
@json_option
def evaluate_cmd(dataset, report_dir, skip_invalid, as_json, **opts):
    """Evaluate the tactile, kinesthetic and fused classifiers by repeated random splits.

    Prints mean, standard deviation and 95 % interval of the recognition rate per
    classifier over the repetitions, and per modality how many test grasps had a
    bit-identical array in training ("leaked").

    The default, --split grouped, keeps grasps that share an array (or a recording session)
    on one side of every split: a model is tested on arrays it has never seen, which is
    what recognising a new grasp at the rig asks of it. Objects with a single group are
    trained on and never tested (listed). --split paper is the published protocol
    (15 random training grasps per object), kept for comparison with the paper.

    \b
    Example: the anytime curve of the published grasps, 2 repetitions at once:
      haptic import lhf ../shared/datasets/lstm-haptic-fusion -o lhf
      haptic evaluate lhf --anytime --repeats 20 --jobs 2 -o report/
    """
    import time

    from ..classify.parallel import DEFAULT_THREADS, oversubscribed

    if opts["address"] and opts["backend"] != "ray":
        raise click.UsageError("--address needs --backend ray")
    opts["threads"] = opts["threads"] or DEFAULT_THREADS
    note = oversubscribed(opts["jobs"], opts["threads"])
    if note:
        click.echo(note, err=True)
    _threads(opts["threads"])
    _device(opts["device"])
    arrays = _load(dataset, skip_invalid)
    t0 = time.perf_counter()
    ev = _run(arrays, opts)
    seconds = time.perf_counter() - t0
    paths = {}
    if report_dir:
        from ..classify.report import write_report

        paths = write_report(ev, report_dir, extra={"seconds": seconds})
    if as_json:
        print_json(_record(ev, arrays, opts, seconds, paths))
        return
    _print(ev, opts, seconds)
    for k, p in paths.items():
        click.echo(f"{k}: {clean(p)}")


def _run(arrays, opts: dict):
    from ..classify.evaluate import RunOptions, evaluate
    from ..classify.presets import get_preset
    from ..classify.protocol import SplitSpec

    neural = opts["neural_arm"]
    spec = SplitSpec(
        opts["split_kind"], opts["group_by"], opts["test_share"], opts["train_per_class"]
    )
    with _progress(True) as prog:
        bars = _Bars(prog, opts["repeats"])
        return evaluate(
            arrays,
            get_preset(opts["preset"]),
            repeats=opts["repeats"],
            train_per_class=opts["train_per_class"],
            seed=opts["seed"],
            progress=bars.epoch,
            on_repetition=bars.repetition,
            split=spec,
            jobs=opts["jobs"],
            backend=opts["backend"],
            address=opts["address"],
            threads=opts["threads"],
            device=opts["device"],
            options=RunOptions(
                anytime=opts["anytime"],
                neural_arm=opts["split_kind"] == "paper" if neural is None else neural,
            ),
        )


def _record(ev, arrays, opts: dict, seconds: float, paths: dict) -> dict:
    out = {
        **{k: opts[k] for k in ("preset", "repeats", "train_per_class", "seed")},
        "seconds": seconds,
        "jobs": opts["jobs"],
        "backend": opts["backend"],
        "threads_per_job": opts["threads"],
        "device": opts["device"],
        "dataset_fingerprint": arrays.fingerprint,
        "split": ev.split,
        "leaked": ev.leaked(),
        "train_only": ev.train_only(),
        "summary": ev.summary(),
        "report": paths,
        "repetitions": [
            {
                "seed": r.seed,
                "seconds": r.seconds,
                "leaked": r.leaked,
                "train_only": list(r.train_only),
                "accuracy": {n: v.accuracy for n, v in r.results.items()},
            }
            for r in ev.repetitions
        ],
    }
    if opts["anytime"]:
        out["anytime"] = ev.anytime_curve()
        out["stop_when_sure"] = ev.stop_tradeoff()
    return out


def _print(ev, opts: dict, seconds: float) -> None:
    from rich.console import Console
    from rich.table import Table

    how = (
        f"{opts['train_per_class']} training grasps per object"
        if opts["split_kind"] == "paper"
        else f"grouped by {opts['group_by']}, test share {opts['test_share']:g}"
    )
    table = Table(
        title=f"preset {opts['preset']}, {opts['repeats']} repetitions, {opts['split_kind']} "
        f"split, {how} ({seconds:.0f} s, {opts['jobs']} job(s))"
    )
    for col in ("classifier", "objects", "test grasps", "mean %", "std %", "95 % interval"):
        table.add_column(col, justify="left" if col == "classifier" else "right")
    summary = ev.summary()
    for name, s in summary.items():
        lo, hi = s["ci95"]
        table.add_row(
            name,
            str(s["n_classes"]),
            str(s["n_test_per_repetition"]),
            _pct(s["mean"]),
            _pct(s["std"]),
            f"{_pct(lo)} .. {_pct(hi)}" if lo == lo else "-",
        )
    console = Console()
    console.print(table)
    if opts["anytime"]:
        _print_anytime(console, ev)
    leaked = ev.leaked()
    console.print(
        "leaked (most test grasps of a repetition with an identical array in "
        "training): " + ", ".join(f"{k} {v}" for k, v in leaked.items()),
        highlight=False,
    )
    if ev.train_only():
        console.print(
            f"train only (one group, never tested): {', '.join(map(markup, ev.train_only()))}",
            highlight=False,
        )
    for name, s in summary.items():
        worst = sorted(s["recall"].items(), key=lambda kv: kv[1])[:3]
        console.print(
            f"{name}: lowest recall " + ", ".join(f"{markup(c)} {_pct(r)} %" for c, r in worst),
            highlight=False,
        )


def _print_anytime(console, ev) -> None:
    from rich.table import Table

    curve = ev.anytime_curve()
    names = [n for n in curve[0]["rates"] if n != "kinesthetic_fused_objects"] if curve else []
    t = Table(title="recognition rate (%) from the first part of the squeeze")
    for col in ("share", "seconds", *names):
        t.add_column(col, justify="right")
    for c in curve:
        t.add_row(
            f"{c['fraction']:.1f}",
            f"{c['seconds']:.0f}",
            *(_pct(c["rates"][n]) for n in names),
        )
    console.print(t)
    stops = Table(
        title="stop when sure (Bayesian fusion): stop at the first share with P(top) >= P"
    )
    for col in ("P", "accuracy %", "full squeeze %", "mean share run", "wrong stops %"):
        stops.add_column(col, justify="right")
    for s in ev.stop_tradeoff():
        stops.add_row(
            f"{s['threshold']:g}",
            _pct(s["accuracy"]),
            _pct(s["full_accuracy"]),
            f"{s['mean_fraction']:.2f}",
            _pct(s["wrong_stops"]),
        )
    console.print(stops)


def register(cli: click.Group) -> None:
    cli.add_command(evaluate_cmd)
