"""``haptic evaluate``, ``haptic train``, ``haptic predict``: the classifiers of the paper."""

from __future__ import annotations

import contextlib

import click

from ._common import json_option, print_json

PRESET_NAMES = ("default", "paper")


def _threads(n: int | None) -> None:
    import torch

    if n:
        torch.set_num_threads(n)


@contextlib.contextmanager
def _progress(enabled: bool = True):
    """A rich progress display on stderr: one bar for the repetitions, one for the epochs."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    prog = Progress(TextColumn("{task.description:<34}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=console, transient=True,
                    disable=not (enabled and console.is_terminal))
    with prog:
        yield prog


class _Bars:
    def __init__(self, prog, repeats: int | None) -> None:
        self.prog = prog
        self.reps = prog.add_task("repetitions", total=repeats) if repeats else None
        self.epochs = prog.add_task("epochs", total=1)
        self.stage = None

    def epoch(self, stage: str, done: int, total: int) -> None:
        if stage != self.stage:
            self.stage = stage
            self.prog.reset(self.epochs, total=total, description=stage)
        self.prog.update(self.epochs, completed=done)

    def repetition(self, r: int, rep) -> None:
        if self.reps is not None:
            self.prog.update(self.reps, completed=r + 1)


def _check_writable(path: str) -> None:
    """Fail before an hour of training, not after it."""
    import os
    from pathlib import Path

    from ..errors import ModelError

    parent = Path(path).resolve().parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise ModelError(f"cannot write the model bundle {path}: folder {parent} is missing or "
                         "not writable", hint="create the folder or choose another -o")


skip_invalid_option = click.option(
    "--skip-invalid", is_flag=True,
    help="Leave out grasp files that 'haptic validate' calls an error (each named on stderr) "
         "instead of stopping at the first. A packed file is verified whole either way.")


def _load(dataset: str, skip_invalid: bool = False):
    from ..dataset.arrays import load_arrays

    skipped: list = []
    arrays = load_arrays(dataset, skip_invalid=skip_invalid, skipped=skipped)
    for s in skipped:
        click.echo(f"skipped {s.reason}", err=True)
    if skipped:
        click.echo(f"skipped {len(skipped)} invalid grasp file(s) of {dataset}", err=True)
    return arrays


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.2f}"


def register(cli: click.Group) -> None:
    @cli.command("evaluate")
    @click.argument("dataset", type=click.Path())
    @click.option("--preset", type=click.Choice(PRESET_NAMES), default="default", show_default=True)
    @click.option("--repeats", type=click.IntRange(1), default=20, show_default=True,
                  help="Random stratified splits.")
    @click.option("--train-per-class", type=click.IntRange(1), default=15, show_default=True,
                  help="Training grasps per object; the rest are test grasps.")
    @click.option("--seed", type=int, default=0, show_default=True,
                  help="Repetition r uses seed S+r.")
    @click.option("--report", "report_dir", type=click.Path(file_okay=False), default=None,
                  help="Write confusion.png, rates.png and evaluation.json here.")
    @click.option("--threads", type=click.IntRange(1), default=None,
                  help="torch CPU threads (1 gives the most reproducible timings).")
    @skip_invalid_option
    @json_option
    def evaluate_cmd(dataset, preset, repeats, train_per_class, seed, report_dir, threads, skip_invalid,
                     as_json):
        """Evaluate the tactile, kinesthetic and fused classifiers by repeated random splits.

        Prints mean, standard deviation and 95 % interval of the recognition rate per
        classifier over the repetitions (the paper's protocol: 15 training grasps per object).
        """
        import time

        from ..classify.evaluate import evaluate
        from ..classify.presets import get_preset

        _threads(threads)
        arrays = _load(dataset, skip_invalid)
        t0 = time.perf_counter()
        with _progress(True) as prog:
            bars = _Bars(prog, repeats)
            ev = evaluate(arrays, get_preset(preset), repeats=repeats, train_per_class=train_per_class,
                          seed=seed, progress=bars.epoch, on_repetition=bars.repetition)
        seconds = time.perf_counter() - t0
        summary = ev.summary()
        paths = {}
        if report_dir:
            from ..classify.report import write_report

            paths = write_report(ev, report_dir, extra={"seconds": seconds})
        if as_json:
            print_json({"preset": preset, "repeats": repeats, "train_per_class": train_per_class,
                        "seed": seed, "seconds": seconds, "dataset_fingerprint": arrays.fingerprint,
                        "summary": summary, "report": paths,
                        "repetitions": [{"seed": r.seed, "seconds": r.seconds,
                                         "accuracy": {n: v.accuracy for n, v in r.results.items()}}
                                        for r in ev.repetitions]})
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"preset {preset}, {repeats} repetitions, {train_per_class} training "
                            f"grasps per object ({seconds:.0f} s)")
        for col in ("classifier", "objects", "test grasps", "mean %", "std %", "95 % interval"):
            table.add_column(col, justify="left" if col == "classifier" else "right")
        for name, s in summary.items():
            lo, hi = s["ci95"]
            table.add_row(name, str(s["n_classes"]), str(s["n_test_per_repetition"]), _pct(s["mean"]),
                          _pct(s["std"]), f"{_pct(lo)} .. {_pct(hi)}" if lo == lo else "-")
        console = Console()
        console.print(table)
        for name, s in summary.items():
            worst = sorted(s["recall"].items(), key=lambda kv: kv[1])[:3]
            console.print(f"{name}: lowest recall " + ", ".join(f"{c} {_pct(r)} %" for c, r in worst))
        for k, p in paths.items():
            click.echo(f"{k}: {p}")

    @cli.command("train")
    @click.argument("dataset", type=click.Path())
    @click.option("-o", "--output", "model_path", type=click.Path(dir_okay=False), required=True,
                  help="The model bundle to write.")
    @click.option("--preset", type=click.Choice(PRESET_NAMES), default="default", show_default=True)
    @click.option("--train-per-class", type=click.IntRange(1), default=None,
                  help="Train on N grasps per object, drawn with --seed (default: all grasps).")
    @click.option("--seed", type=int, default=0, show_default=True)
    @click.option("--threads", type=click.IntRange(1), default=None)
    @skip_invalid_option
    @json_option
    def train_cmd(dataset, model_path, preset, train_per_class, seed, threads, skip_invalid, as_json):
        """Train both networks and the fusers; save them as one model bundle."""
        from ..classify.bundle import save_bundle
        from ..classify.deploy import train_bundle
        from ..classify.presets import get_preset

        _threads(threads)
        _check_writable(model_path)
        arrays = _load(dataset, skip_invalid)
        with _progress(True) as prog:
            bars = _Bars(prog, None)
            state = train_bundle(arrays, get_preset(preset), train_per_class=train_per_class,
                                 seed=seed, progress=bars.epoch)
        save_bundle(model_path, state)
        info = {"model": model_path, "preset": preset, "n_train": len(state["train_grasp_ids"]),
                "classes": {m: len(c["classes"]) for m, c in state["base"].items()},
                "fusers": sorted(state["fusion"]), "train_fingerprint": state["train_fingerprint"]}
        if as_json:
            print_json(info)
        else:
            click.echo(f"wrote {model_path}: preset {preset}, {info['n_train']} training grasps, "
                       + ", ".join(f"{m} {n} objects" for m, n in info["classes"].items())
                       + (f", fusers {', '.join(info['fusers'])}" if info["fusers"] else ""))

    @cli.command("predict")
    @click.argument("model_path", type=click.Path())
    @click.argument("dataset", type=click.Path())
    @click.option("--top", type=click.IntRange(1), default=3, show_default=True,
                  help="Classes listed per grasp and classifier.")
    @click.option("--only-unseen", is_flag=True,
                  help="Skip the grasps the model was trained on.")
    @json_option
    def predict_cmd(model_path, dataset, top, only_unseen, as_json):
        """Recognise the objects of a dataset's grasps with a trained model bundle."""
        from ..classify.bundle import load_bundle
        from ..classify.deploy import predict_dataset

        arrays = _load(dataset)
        state = load_bundle(model_path)
        out = predict_dataset(state, arrays, top=top, only_unseen=only_unseen)
        if as_json:
            print_json(out)
            return
        from rich.console import Console
        from rich.table import Table

        names = [n for n in ("tactile", "kinesthetic", "bayesian", "neural", "loglinear")
                 if any(n in g for g in out["grasps"])]
        table = Table(title=f"{out['n']} grasps ({out['n_trained_on']} seen in training)")
        table.add_column("grasp")
        table.add_column("object")
        for n in names:
            table.add_column(n)
        for g in out["grasps"]:
            table.add_row(g["grasp_id"], g["label"],
                          *[f"{g[n][0][0]} {100 * g[n][0][1]:.0f}%" if n in g else "-" for n in names])
        console = Console()
        console.print(table)
        for n in names:
            if out["accuracy"][n] is not None:
                console.print(f"{n}: {_pct(out['accuracy'][n])} % of {out['n_scored'][n]} grasps")
