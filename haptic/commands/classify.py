"""``haptic train``, ``haptic predict``, ``haptic model``: the classifiers of the paper
(``haptic evaluate`` is in :mod:`.evaluate`)."""

from __future__ import annotations

import contextlib

import click

from ..text import clean, markup, one_line
from ._common import json_option, print_json

# the names of presets.PRESETS, here so that `haptic --help` need not import torch
PRESET_NAMES = ("default", "paper", "cnn", "invariant", "nearest", "anytime")
PRESET_HELP = (
    "Training recipe. default: tactile nearest neighbours over the contact patch's shape and "
    "pressures, kinesthetic 1-D CNN (seconds per network); paper: the published ConvLSTM and "
    "LSTM (over an hour per repetition); cnn: the earlier default (a tactile CNN that "
    "learns where the contact lies); invariant, nearest: other tactile networks; anytime: "
    "default trained on prefixes of the squeeze too. Figures of each: docs/results.md."
)
preset_option = click.option(
    "--preset",
    type=click.Choice(PRESET_NAMES),
    default="default",
    show_default=True,
    help=PRESET_HELP,
)


def _threads(n: int | None) -> None:
    import torch

    if n:
        torch.set_num_threads(n)


def _device(name: str) -> None:
    from ..classify.train import set_device

    set_device(name)


def device_option(f):
    return click.option(
        "--device",
        type=click.Choice(("cpu", "cuda", "auto")),
        default="cpu",
        show_default=True,
        help="Where the networks run; auto picks cuda when torch sees a GPU. "
        "Results on cuda differ from cpu in the last digits.",
    )(f)


@contextlib.contextmanager
def _progress(enabled: bool = True):
    """A rich progress display on stderr: one bar for the repetitions, one for the epochs."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    prog = Progress(
        TextColumn("{task.description:<52}", markup=False),
        BarColumn(bar_width=24),
        MofNCompleteColumn(),
        TextColumn("elapsed"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
        disable=not (enabled and console.is_terminal),
    )
    with prog:
        yield prog


class _Bars:
    """One bar for the repetitions, one per running repetition (or training run) for its epochs.

    Stage labels come from the pipeline ("tactile network, neural arm") prefixed with their
    repetition ("repetition 3/20 · ..."); parallel repetitions get a bar each.
    """

    def __init__(self, prog, repeats: int | None) -> None:
        self.prog = prog
        self.reps = prog.add_task("repetitions done", total=repeats) if repeats else None
        self.bars: dict[str, list] = {}  #: key -> [task id, description, finished]
        self.done = 0

    def epoch(self, stage: str, done: int, total: int) -> None:
        key = stage.split(" · ")[0] if " · " in stage else ""
        desc = stage.replace(" · ", ": ") + ", epoch"
        bar = self.bars.get(key)
        if bar is None:
            self.bars[key] = bar = [self.prog.add_task(desc, total=total), desc, False]
        elif bar[1] != desc:
            self.prog.reset(bar[0], total=total, description=desc)
            bar[1] = desc
        self.prog.update(bar[0], completed=done)
        bar[2] = done >= total

    def repetition(self, r: int, rep) -> None:
        self.done += 1
        if self.reps is not None:
            self.prog.update(self.reps, completed=self.done)
        # the finished repetition's bar goes (its last network, the fusion's, has finished)
        for key in [k for k, b in self.bars.items() if k.startswith("repetition ") and b[2]]:
            self.prog.remove_task(self.bars.pop(key)[0])


def _check_writable(path: str) -> None:
    """Fail before an hour of training, not after it."""
    import os
    from pathlib import Path

    from ..errors import ModelError

    parent = Path(path).resolve().parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise ModelError(
            f"cannot write the model bundle {path}: folder {parent} is missing or not writable",
            hint="create the folder or choose another -o",
        )


skip_invalid_option = click.option(
    "--skip-invalid",
    is_flag=True,
    help="Leave out grasp files that 'haptic validate' calls an error (each named on stderr) "
    "instead of stopping at the first. A packed file is verified whole either way.",
)


def _load(dataset: str, skip_invalid: bool = False):
    from ..dataset.arrays import load_arrays

    skipped: list = []
    arrays = load_arrays(dataset, skip_invalid=skip_invalid, skipped=skipped)
    for s in skipped:
        click.echo(f"skipped {one_line(s.reason)}", err=True)
    invalid = sum(not s.stopped for s in skipped)
    if invalid:
        click.echo(f"skipped {invalid} invalid grasp file(s) of {clean(dataset)}", err=True)
    if len(skipped) > invalid:
        click.echo(
            f"left out {len(skipped) - invalid} grasp(s) stopped early of {clean(dataset)}",
            err=True,
        )
    return arrays


def split_options(f):
    """--split, --group-by, --test-share: how grasps are divided into training and test."""
    from ..classify.protocol import (
        DEFAULT_GROUP_BY,
        DEFAULT_SPLIT,
        DEFAULT_TEST_SHARE,
        GROUP_BY,
        SPLITS,
    )

    f = click.option(
        "--test-share",
        type=click.FloatRange(0, 1, min_open=True, max_open=True),
        default=DEFAULT_TEST_SHARE,
        show_default=True,
        help="grouped: per object, the first group drawn is tested, then more "
        "whole groups while the test grasps stay within this share of its "
        "grasps; at least one group stays for training.",
    )(f)
    f = click.option(
        "--group-by",
        type=click.Choice(GROUP_BY),
        default=DEFAULT_GROUP_BY,
        show_default=True,
        help="grouped: grasps with a bit-identical array in any modality (content) "
        "and/or of one recording session (session; imported grasps have "
        "none) form one group, transitively.",
    )(f)
    f = click.option(
        "--split",
        "split_kind",
        type=click.Choice(SPLITS),
        default=DEFAULT_SPLIT,
        show_default=True,
        help="grouped: no group straddles training and test, so no test grasp has "
        "a copy in training (the honest figure). paper: random per-grasp "
        "splits with --train-per-class, the published protocol (on the "
        "published data it tests tactile on copies of training arrays).",
    )(f)
    return f


def _load_any(path: str, skip_invalid: bool = False):
    """A dataset directory, a packed file, or one grasp file."""
    from ..dataset.arrays import is_grasp_file, read_one_grasp

    return read_one_grasp(path) if is_grasp_file(path) else _load(path, skip_invalid)


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.2f}"


@click.command("train")
@click.argument("dataset", type=click.Path())
@click.option(
    "-o",
    "--output",
    "model_path",
    type=click.Path(dir_okay=False),
    required=True,
    help="The model bundle to write.",
)
@preset_option
@click.option(
    "--train-per-class",
    type=click.IntRange(1),
    default=None,
    help="Train on N grasps per object, drawn with --seed (default: all grasps).",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--threads", type=click.IntRange(1), default=None, help="torch CPU threads.")
@device_option
@skip_invalid_option
@json_option
def train_cmd(
    dataset, model_path, preset, train_per_class, seed, threads, device, skip_invalid, as_json
):
    """Train both networks and the fusers; save them as one model bundle."""
    from ..classify.bundle import save_bundle
    from ..classify.deploy import train_bundle
    from ..classify.presets import get_preset

    _threads(threads)
    _device(device)
    _check_writable(model_path)
    arrays = _load(dataset, skip_invalid)
    with _progress(True) as prog:
        bars = _Bars(prog, None)
        bundle = train_bundle(
            arrays,
            get_preset(preset),
            train_per_class=train_per_class,
            seed=seed,
            progress=bars.epoch,
        )
    save_bundle(model_path, bundle)
    leaked = None
    if train_per_class is not None:
        # the grasps left out are what a user will test on: say how many are copies
        import numpy as np

        from ..classify.protocol import MODALITIES, content_hashes, leak_counts

        trained = np.isin(arrays.grasp_ids, bundle.train_grasp_ids)
        leaked = leak_counts(
            {m: content_hashes(arrays, m) for m in MODALITIES},
            np.flatnonzero(trained),
            np.flatnonzero(~trained),
        )
    info = {
        "model": model_path,
        "preset": preset,
        "n_train": len(bundle.train_grasp_ids),
        **({"leaked": leaked} if leaked is not None else {}),
        "classes": {m: len(c) for m, c in bundle.classes.items()},
        "fusers": sorted(bundle.fusion),
        "train_fingerprint": bundle.train_fingerprint,
    }
    if as_json:
        print_json(info)
    else:
        click.echo(
            f"wrote {clean(model_path)}: preset {preset}, {info['n_train']} training grasps, "
            + ", ".join(f"{m} {n} objects" for m, n in info["classes"].items())
            + (f", fusers {', '.join(info['fusers'])}" if info["fusers"] else "")
        )
        if leaked is not None:
            click.echo(
                "leaked (grasps not trained on with an identical array in training): "
                + ", ".join(f"{k} {v}" for k, v in leaked.items())
            )


@click.command("predict")
@click.argument("model_path", metavar="MODEL", type=click.Path())
@click.argument("dataset", type=click.Path())
@click.option(
    "--top",
    type=click.IntRange(1),
    default=3,
    show_default=True,
    help="Classes listed per grasp and classifier.",
)
@click.option("--only-unseen", is_flag=True, help="Skip the grasps the model was trained on.")
@click.option(
    "--jsonl", is_flag=True, help="One JSON object per grasp and line, then one summary line."
)
@skip_invalid_option
@device_option
@json_option
def predict_cmd(model_path, dataset, top, only_unseen, jsonl, skip_invalid, device, as_json):
    """Recognise the objects of grasps with a trained model.

    MODEL is a bundle from 'haptic train' or a bundled model's name (lhf: trained on the
    published grasps, see 'haptic model info lhf'). DATASET is a dataset directory, a
    packed file or a single grasp file. Grasps of objects the model does not know are
    predicted and listed as unknown; accuracies are over the grasps of known objects.
    """
    import json

    from ..classify.bundle import load_bundle, resolve_model

    _device(device)
    from ..classify.deploy import predict_dataset

    bundle = load_bundle(resolve_model(model_path))
    arrays = _load_any(dataset, skip_invalid)
    out = predict_dataset(bundle, arrays, top=top, only_unseen=only_unseen)
    if jsonl:
        for g in out["grasps"]:
            click.echo(json.dumps(g, separators=(",", ":")))
        click.echo(
            json.dumps({k: v for k, v in out.items() if k != "grasps"}, separators=(",", ":"))
        )
        return
    if as_json:
        print_json(out)
        return
    from rich.console import Console
    from rich.table import Table

    names = [
        n
        for n in ("bayesian", "tactile", "kinesthetic", "neural", "loglinear")
        if any(n in g for g in out["grasps"])
    ]
    console = Console()
    if console.width < 120:  # the fusion and the two modalities are what a reader needs
        names = [n for n in names if n in ("bayesian", "tactile", "kinesthetic")]
    table = Table(
        title=f"{out['n']} grasps ({out['n_trained_on']} seen in training, "
        f"{out['n_unknown']} of objects the model does not know)"
    )
    # labels fold onto a second line rather than being cut
    table.add_column("grasp", overflow="fold")
    table.add_column("object", overflow="fold")
    for n in names:
        table.add_column(n, overflow="fold")
    for g in out["grasps"]:
        obj = markup(g["label"]) + ("" if g["known"] else " (unknown)")
        table.add_row(
            markup(g["grasp_id"][:8]),
            obj,
            *[f"{markup(g[n][0][0])} {100 * g[n][0][1]:.0f}%" if n in g else "-" for n in names],
        )
    console.print(table)
    for n in names:
        if out["accuracy"][n] is not None:
            console.print(
                f"{n}: {_pct(out['accuracy'][n])} % of {out['n_scored'][n]} grasps "
                "of known objects",
                highlight=False,
            )
    if out["unknown_objects"]:
        console.print(
            f"unknown to the model (not scored): {', '.join(map(markup, out['unknown_objects']))}",
            highlight=False,
        )


@click.group("model")
def model_group():
    """Trained model bundles: what they know and how they were made."""


@model_group.command("info")
@click.argument("model_path", metavar="MODEL", type=click.Path())
@json_option
def model_info_cmd(model_path, as_json):
    """Classes, preset, training data and evaluated rates of MODEL (a file or lhf)."""
    from ..classify.bundle import load_bundle, model_card, resolve_model

    path = resolve_model(model_path)
    card = model_card(path, load_bundle(path))
    if as_json:
        print_json(card)
        return
    from ._model_card import print_model_card

    print_model_card(card)


@model_group.command("resave")
@click.argument("model_path", metavar="MODEL", type=click.Path(dir_okay=False))
@click.option("-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False))
def model_resave_cmd(model_path, out_path):
    """Re-save MODEL with this haptic's integrity seal, weights unchanged.

    For a bundle saved by an earlier haptic (no seal; checked on its zip CRC-32s and
    every other load check); a bundle whose seal does not match is refused."""
    from ..classify.bundle import resave_bundle

    resave_bundle(model_path, out_path)
    click.echo(f"wrote {out_path}")


def register(cli: click.Group) -> None:
    for cmd in (train_cmd, predict_cmd, model_group):
        cli.add_command(cmd)
