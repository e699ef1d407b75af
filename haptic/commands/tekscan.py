"""``haptic tekscan``: look into Tekscan ASCII exports."""

from __future__ import annotations

import click

from ..text import markup
from ._common import json_option, print_json

#: darkest to brightest; a masked (B) cell prints as a dim dot
_RAMP = " .:-=+*#%@"
#: the largest picture drawn, in characters (a frame larger is shown in blocks)
_PICTURE_ROWS, _PICTURE_COLS = 48, 76


def register(cli: click.Group) -> None:
    cli.add_command(tekscan)


@click.group()
def tekscan() -> None:
    """Tekscan pressure sensor files."""


@tekscan.command("inspect")
@click.argument("file", type=click.Path(dir_okay=False))
@click.option(
    "--frame",
    "frame_number",
    type=int,
    default=None,
    help="Picture this frame number instead of the peak frame.",
)
@json_option
def inspect(file: str, frame_number: int | None, as_json: bool) -> None:
    """Print what a Tekscan ASCII export (Save ASCII, frame data) holds.

    Reads every frame, checks each Raw Sum where the file gives one, and shows the
    frame with the largest total (or --frame N). With --json, one object with frames,
    rows, cols, units, sensor_type, start/end frame, seconds_per_frame, duration_s,
    masked_cells, total, raw_sum_ok and more.
    """
    from ..drivers.tekscan_ascii import summarize

    s = summarize(file, frame=frame_number)
    if as_json:
        d = s.to_dict()
        if frame_number is not None and s.shown is not None:
            d["frame"] = {
                "index": s.shown.index,
                "t_s": s.shown.t_s,
                "total": s.shown.total,
                "cells": [
                    [None if not m else v for v, m in zip(row, mrow, strict=True)]
                    for row, mrow in zip(s.shown.cells.tolist(), s.shown.mask.tolist(), strict=True)
                ],
            }
        print_json(d)
        return
    _print_summary(s)


def _print_summary(s) -> None:
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    h = s.header
    d = s.to_dict()
    console = Console()
    # every value is the export's own text: shown as it is, never as markup or terminal control
    table = Table(show_header=False, title=f"Tekscan export {markup(h.path)}", title_justify="left")
    table.add_column("what", style="bold")
    table.add_column("value")

    def row(label: str, value) -> None:
        table.add_row(label, "-" if value is None else value)

    row(
        "sensor",
        f"{markup(h.sensor_type or '?')}: {h.rows} rows x {h.cols} cols"
        + (
            f", spacing {h.row_spacing_mm:g} x {h.col_spacing_mm:g} mm"
            if h.row_spacing_mm is not None and h.col_spacing_mm is not None
            else ""
        ),
    )
    units = markup(h.units, 40)
    row("units", units + ("" if h.units_label is not None else " (no UNITS line; raw assumed)"))
    row(
        "frames",
        f"{s.frames} (numbers {s.first_frame}..{s.last_frame}"
        + (f", {s.missing_frames} missing" if s.missing_frames else "")
        + ")",
    )
    row("header range", f"START_FRAME {h.start_frame}, END_FRAME {h.end_frame}")
    spf = (
        f"{h.seconds_per_frame:g} s/frame nominal"
        if h.seconds_per_frame
        else "no SECONDS_PER_FRAME"
    )
    dur = "-" if s.duration_s is None else f"{s.duration_s:.3f} s"
    row("time", f"{dur} first to last frame ({d['time_source']} times); {spf}")
    row(
        "masked cells",
        f"{s.masked_cells} per frame (B, outside the sensor map)"
        + ("" if s.mask_constant else "; the mask changes between frames"),
    )
    row("total", f"{s.total:g} {units} (every cell of every frame)")
    row("max cell", f"{s.max_cell:g} {units}")
    if h.saturation is not None:
        row("saturated", f"{s.saturated_cells} cell readings at >= {h.saturation:g} {units}")
    if s.raw_sum_ok is None:
        why = (
            "no Raw Sum in the file"
            if s.raw_sums_given == 0
            else f"{s.raw_sums_given} Raw Sums given, not checkable in {units} units"
        )
        row("Raw Sum", why)
    elif s.raw_sum_ok:
        row("Raw Sum", Text(f"ok on all {s.raw_sums_given} frames", style="green"))
    else:
        bad = s.raw_sum_mismatches
        row(
            "Raw Sum",
            Text(
                f"MISMATCH on {len(bad)} frames: {bad[:10]}{' ...' if len(bad) > 10 else ''}",
                style="bold red",
            ),
        )
    if h.calibration:
        row("calibration", markup("; ".join(f"{k} {v}" for k, v in h.calibration.items()), 1000))
    if h.comments:
        row("comments", markup(h.comments, 1000))
    console.print(table)

    f = s.shown if s.shown is not None else s.peak
    if f is None:
        return
    label = "frame" if s.shown is not None else "peak frame"
    console.print(f"{label} {f.index} at t = {f.t_s:.3f} s, total {f.total:g} {units}:")
    console.print(_picture(f))


def _picture(frame):
    """The frame as characters, at most _PICTURE_ROWS x _PICTURE_COLS: a larger frame is
    shown in blocks, each character the largest cell of its block (so time and memory stay
    bounded by the picture, not by the sensor)."""
    import numpy as np
    from rich.text import Text

    cells, mask = frame.cells, frame.mask
    top = float(cells[mask].max()) if mask.any() else 0.0
    rows, cols = cells.shape
    r_step, c_step = -(-rows // _PICTURE_ROWS), -(-cols // _PICTURE_COLS)
    if r_step > 1 or c_step > 1:
        pr, pc = -(-rows // r_step) * r_step, -(-cols // c_step) * c_step
        v = np.full((pr, pc), -np.inf)
        v[:rows, :cols] = np.where(mask, cells, -np.inf)
        v = v.reshape(pr // r_step, r_step, pc // c_step, c_step).max(axis=(1, 3))
        mask = np.isfinite(v)
        cells = np.where(mask, v, 0.0)
    text = Text()
    if r_step > 1 or c_step > 1:
        text.append(f"(each character the largest cell of {r_step} x {c_step} sensels)\n")
    for r in range(cells.shape[0]):
        for c in range(cells.shape[1]):
            if not mask[r, c]:
                text.append("·", style="dim")
                continue
            v = cells[r, c]
            i = 0 if top <= 0 or v <= 0 else 1 + int((len(_RAMP) - 2) * min(v / top, 1.0))
            text.append(_RAMP[i], style="bold yellow" if i >= len(_RAMP) - 2 else "")
        text.append("\n")
    return text
