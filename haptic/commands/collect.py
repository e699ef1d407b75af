"""``haptic collect`` (a recording session) and ``haptic calibrate`` (potentiometers, servo zero)."""

from __future__ import annotations

import difflib
from pathlib import Path

import click

from .. import devices
from ._common import adc_board_option, config_option, device_option, json_option, print_json

DEFAULT_OUT = "recordings"


def register(cli: click.Group) -> None:
    cli.add_command(collect)
    cli.add_command(calibrate)


@click.command("collect")
@click.option(
    "--object",
    "object_name",
    required=True,
    metavar="NAME",
    help="Label of the object in the gripper (with --virtual: a catalog object, e.g. sponge).",
)
@click.option(
    "--grasps",
    type=click.IntRange(1, 100000),
    default=10,
    show_default=True,
    help="Grasps to record.",
)
@click.option(
    "-o",
    "--out",
    "--output",
    "out",
    type=click.Path(file_okay=False),
    default=DEFAULT_OUT,
    show_default=True,
    help="Dataset directory the grasps are written into (created if missing).",
)
@config_option
@click.option(
    "--virtual", is_flag=True, help="Record from a virtual rig holding --object (a rehearsal)."
)
@click.option("--operator", default="", help="Who records (stored in every grasp).")
@click.option(
    "--ep-seconds",
    type=click.FloatRange(0.2, 600.0),
    default=None,
    help="Shorten (or stretch) the whole EP to this many seconds, keeping its shape.",
)
@click.option(
    "--yes", "-y", is_flag=True, help="No prompts: record the grasps one after the other."
)
@click.option(
    "--seed", type=int, default=None, help="With --virtual: seed of the virtual object's poses."
)
@click.option(
    "--fault",
    "faults",
    multiple=True,
    metavar="SPEC",
    hidden=True,
    help="With --virtual: inject a device fault, e.g. adc.stall@3 (repeatable).",
)
@click.option(
    "--model",
    "model",
    default=None,
    metavar="MODEL",
    help="Recognise each grasp once it is written: a model file from 'haptic train' or "
    "a bundled model (lhf). Top 3 of the Bayesian fusion and of each modality are "
    "shown and kept in <out>/predictions/<grasp>.json. During each EP the live view shows "
    "the fused posterior of the squeeze so far.",
)
@click.option(
    "--stop-when-sure",
    "stop_when_sure",
    type=float,
    default=None,
    metavar="P",
    help="With --model: end the squeeze (release, torque off) once the fused posterior's top "
    "object reaches probability P in (0, 1]; the grasp is written with the steps recorded "
    "and marked as stopped early. 1 never stops. Example: "
    "haptic collect --virtual --object sponge_smooth --model lhf --stop-when-sure 0.9",
)
@adc_board_option
@device_option
@json_option
def collect(
    object_name: str,
    grasps: int,
    out: str,
    config_path: str | None,
    virtual: bool,
    operator: str,
    ep_seconds: float | None,
    yes: bool,
    seed: int | None,
    faults: tuple[str, ...],
    model: str | None,
    stop_when_sure: float | None,
    adc_board: str,
    device_urls: tuple[str, ...],
    as_json: bool,
) -> None:
    """Record grasps of one object with the squeeze-and-release EP.

    Checks the rig first (as 'haptic rig check'), then for each grasp: asks you to place the
    object (Enter records, r records the last grasp again, q stops), runs the EP with a
    live view, and writes the grasp into --out at once. Ends with a summary of the grasps
    written and rejected. A grasp whose servo faults or whose stream stops is rejected,
    not written. --json prints the summary as one JSON object. With --model the live view
    shows the fused posterior of the squeeze so far; --stop-when-sure P ends the squeeze once
    its top object reaches P (the grasp is written with the steps recorded, marked so).
    """
    from rich.console import Console

    from ..acquisition.profile import EpProfile
    from ..acquisition.session import new_summary
    from ..config import load_config
    from ..dataset.store import DatasetStore
    from ..errors import AcquisitionError

    _check_names(object_name, operator)
    cfg = devices.select(
        load_config(config_path),
        virtual=virtual,
        object_name=object_name,
        seed=seed,
        faults=faults,
        urls=device_urls,
        adc_board=adc_board,
    )
    profile = EpProfile.from_config(cfg.ep)
    if ep_seconds is not None:
        profile = profile.scaled_to(ep_seconds)
    console = Console(stderr=as_json)
    watch = _anytime_watch(model, stop_when_sure)
    on_written = _recognition_hook(model, Path(out), console) if model else None
    store = DatasetStore(out)
    with devices.served(cfg, what="haptic collect") as rig:
        rig_cfg = _checked_rig(rig, console)
        summary = new_summary(object_name, grasps)
        _run_session(
            rig_cfg,
            store,
            summary,
            Path(out),
            console,
            label=object_name,
            grasps=grasps,
            profile=profile,
            source=rig.source,
            operator=operator,
            yes=yes,
            notes=rig.notes,
            on_written=on_written,
            watch=watch,
        )
    if as_json:
        print_json({"ok": not summary.rejected and not summary.stopped, **summary.to_dict()})
    if summary.error:
        # a script must tell "stopped on an error" from "done": exit 1, with the count
        raise AcquisitionError(
            f"stopped on an error after writing {len(summary.written)} of {grasps} grasp(s): "
            f"{summary.stopped}"
        )
    if not summary.written:
        raise SystemExit(1)


def _run_session(rig_cfg, store, summary, out: Path, console, **session) -> None:
    """The session, its summary printed however it ends."""
    from ..acquisition.session import print_summary, run_session

    # a stop signal (SIGTERM, SIGHUP, SIGQUIT, SIGUSR1/2) between EPs unwinds like Ctrl-C
    # too, so the virtual rig and the devices close (inside an EP the servo bus's own
    # handlers do the same and put these back)
    from ..stop_signals import install_stop_handlers, raise_terminated, restore_handlers

    previous = install_stop_handlers(raise_terminated)
    try:
        run_session(rig_cfg, store, console=console, summary=summary, **session)
    finally:
        restore_handlers(previous)
        if session.get("watch") is not None:
            session["watch"].shutdown()
        try:
            print_summary(console, summary, out)
        except OSError:  # SIGHUP: the terminal may be gone; the exit code still tells
            pass


def _check_names(object_name: str, operator: str) -> None:
    """Checked before the EP: the grasp would be lost when its file is named."""
    from ..dataset.store import name_problem
    from ..errors import UsageError

    if not object_name.strip():
        raise UsageError("--object must name the object")
    for option, what, text in (
        ("--object", "object label", object_name),
        ("--operator", "operator", operator),
    ):
        problem = name_problem(what, text)
        if problem:
            raise UsageError(f"{option}: {problem}", hint="shorten it; nothing was recorded")


def _checked_rig(rig, console):
    """The rig check before recording (as 'haptic rig check'); the config to record with."""
    from ..acquisition.rig_check import check_rig, passed
    from ..errors import AcquisitionError

    rig_cfg = rig.config
    console.print("checking the rig ...")
    results = check_rig(rig_cfg, stream_s=0.5, not_served=set(devices.KINDS) - rig.available)
    busy = next((r for r in results if r.check == "in use"), None)
    if busy is not None:  # another session: one line, and nothing was sent to its devices
        raise AcquisitionError(f"{busy.value}; nothing was recorded", hint=busy.hint or None)
    if not passed(results):
        from ._render import print_check_table

        print_check_table("before recording", results, False)
        raise AcquisitionError(
            "the rig check failed; nothing was recorded",
            hint="fix what the table says, then run 'haptic collect' again",
        )
    if "tekscan" not in rig.available:
        import dataclasses

        rig_cfg = dataclasses.replace(
            rig_cfg, tekscan=dataclasses.replace(rig_cfg.tekscan, enabled=False)
        )
    return rig_cfg


def _anytime_watch(model: str | None, p: float | None):
    """The posterior during the EP (with --model), stopping at ``p`` (--stop-when-sure)."""
    from ..acquisition.anytime_watch import AnytimeWatch, check_threshold
    from ..errors import UsageError

    check_threshold(p)
    if model is None:
        if p is not None:
            raise UsageError(
                "--stop-when-sure needs --model", hint="e.g. --model lhf --stop-when-sure 0.9"
            )
        return None
    import functools

    from ..acquisition.anytime_watch import ProcessScorer
    from ..classify.anytime import PrefixScorer
    from ..classify.bundle import resolve_model

    resolve_model(model)  # a model that does not exist: its one line, before a process starts
    scorer = ProcessScorer(functools.partial(PrefixScorer.from_bundle, model))
    return AnytimeWatch(scorer, threshold=p)


def _recognition_hook(model: str, out: Path, console):
    """Load the model once, before the rig moves (a bad model fails here, not mid-session)."""
    from ..classify.recognise import Recogniser, describe, write_prediction

    rec = Recogniser(model)
    from ..text import markup

    console.print(f"recognising with {markup(rec.name)}: {len(rec.known)} objects")

    def hook(grasp, path: Path) -> str:
        if grasp.early_stop is not None:  # the full-squeeze classifiers do not apply
            from ..acquisition.anytime_watch import describe_stop

            return describe_stop(grasp.early_stop)
        r = rec.recognise(grasp)
        write_prediction(out, path, r)
        return describe(r)

    return hook


@click.command("calibrate")
@config_option
@click.option(
    "--virtual",
    is_flag=True,
    help="Calibrate a virtual rig holding the calibration gauge (a rehearsal).",
)
@click.option(
    "--gauge-deg",
    type=click.FloatRange(1.0, 120.0),
    default=45.0,
    show_default=True,
    help="Distal angle the gauge holds the fingers at.",
)
@click.option(
    "--open-deg",
    type=click.FloatRange(-30.0, 30.0),
    default=0.0,
    show_default=True,
    help="Distal angle of a finger resting open.",
)
@click.option(
    "-o",
    "--write",
    "write_to",
    type=click.Path(dir_okay=False),
    default=None,
    help="File to write (default: the config file in use, else ./haptic.toml; with --virtual: "
    "none, unless you confirm at the prompt).",
)
@click.option("--dry-run", is_flag=True, help="Show the new calibration, write nothing.")
@click.option(
    "--yes",
    "-y",
    is_flag=True,
    help="No prompts (the fingers must be open, then on the gauge); writes without asking, "
    "except a virtual rig's values, which go only where --write says.",
)
@device_option
@json_option
def calibrate(
    config_path: str | None,
    virtual: bool,
    gauge_deg: float,
    open_deg: float,
    write_to: str | None,
    dry_run: bool,
    yes: bool,
    device_urls: tuple[str, ...],
    as_json: bool,
) -> None:
    """Two-point calibration of each potentiometer and the servo zero.

    Step 1: fingers open, torque off (the servo zero and the first potentiometer point).
    Step 2: the gauge between the fingers, which close on it at low PWM (the second
    point, at --gauge-deg). Shows before and after and the diff of the config file, asks,
    then changes only those keys in it: its comments and layout stay as they were (the old
    file is kept as <file>.bak). A virtual rig's values (a rehearsal) are written only to
    --write PATH, or to the config file if you answer y at the prompt.
    """
    from rich.console import Console
    from rich.table import Table

    from ..acquisition.calibrate import calibrate as run_calibration
    from ..config import load_config
    from ..text import markup_message as escape

    cfg = load_config(config_path)
    console = Console(stderr=as_json)

    def confirm(step: str) -> None:
        text = {
            "open": "Let the fingers rest open (torque goes off), then press Enter: ",
            "gauge": f"Put the {gauge_deg:g} deg gauge between the fingers, then press Enter "
            "(they will close on it): ",
        }[step]
        if yes:
            console.print(text.split(",")[0].split(" (")[0] + " ...")
        else:
            console.input(text)

    gauge = devices.VirtualParams(object_name="gauge", seed=0)
    with devices.served(
        devices.select(cfg, virtual=virtual, rehearsal=gauge, urls=device_urls),
        what="haptic calibrate",
    ) as rig:
        result = run_calibration(
            rig.config, gauge_deg=gauge_deg, open_deg=open_deg, confirm=confirm
        )
    new = result.apply(cfg)
    rows = [
        ("servos.left_zero_deg", cfg.servos.left_zero_deg, new.servos.left_zero_deg),
        ("servos.right_zero_deg", cfg.servos.right_zero_deg, new.servos.right_zero_deg),
    ]
    for side in ("left", "right"):
        for key in ("counts_a", "deg_a", "counts_b", "deg_b"):
            rows.append(
                (
                    f"adc.{side}.{key}",
                    getattr(getattr(cfg.adc, side), key),
                    getattr(getattr(new.adc, side), key),
                )
            )
    # rounded to 0.001 (counts and degrees): finer is noise, and the file stays readable
    rows = [(k, b, round(float(a), 3)) for k, b, a in rows]
    changes = {k: a for k, b, a in rows if a != b}
    target = (
        Path(write_to) if write_to else (cfg.path if cfg.path is not None else Path("haptic.toml"))
    )
    old_text, new_text = _calibrated_text(target, cfg, changes)
    diff = "".join(
        difflib.unified_diff(
            (old_text or "").splitlines(keepends=True),
            new_text.splitlines(keepends=True),
            fromfile=str(target) if old_text is not None else "/dev/null",
            tofile=str(target),
        )
    )
    if not as_json:
        table = Table(title=escape(f"calibration ({rig.title})"), title_justify="left")
        for col in ("key", "before", "after"):
            table.add_column(col)
        for k, b, a in rows:
            style = "" if b == a else "bold"
            table.add_row(k, f"{b:g}", f"[{style}]{a:g}[/]" if style else f"{a:g}")
        console.print(table)
    written, why_not = False, ""
    if dry_run:
        why_not = "dry run: nothing written"
    elif old_text == new_text:
        why_not = f"no value changed: {target} left as it is"
    else:
        if not as_json:
            _print_diff(console, diff)
        if rig.rehearsal and write_to is None:
            # a rehearsal's values must never land in the real rig's file unasked
            question = f"Write the virtual rig's calibration into {target}? [y/N] "
            ok = False if yes else _ask_yes_no(console, question, default=False)
            why_not = "virtual rig: nothing written (pass --write PATH to keep these values)"
        else:
            ok = (
                True
                if yes
                else _ask_yes_no(
                    console, f"Write these changes into {target}? [Y/n] ", default=True
                )
            )
            why_not = "nothing written"
        if ok:
            _write_config(target, old_text, new_text)
            written = True
    if as_json:
        print_json(
            {
                "virtual": rig.rehearsal,
                "written": str(target) if written else None,
                "diff": diff,
                "changes": [{"key": k, "before": b, "after": a} for k, b, a in rows],
            }
        )
        return
    if written:
        console.print(
            escape(
                f"written to {target}"
                + (f" (previous file kept as {target.name}.bak)" if old_text is not None else "")
            )
        )
    else:
        console.print(escape(why_not))


def _calibrated_text(target: Path, cfg, changes: dict) -> tuple[str | None, str]:
    """The file's text now (None when absent) and with the calibration: edited in place, so
    its comments and layout survive; a new file is the commented template of ``cfg``, edited."""
    from ..config import dump_toml, edit_toml
    from ..errors import ConfigError

    if not target.exists():
        template = "# haptic rig description; see 'haptic config show'\n\n" + dump_toml(cfg)
        return None, edit_toml(template, changes, str(target))
    try:
        old_text = target.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {target}: {exc}") from None
    return old_text, edit_toml(old_text, changes, str(target))


def _write_config(target: Path, old_text: str | None, new_text: str) -> None:
    from ..dataset.store import durable_write_bytes
    from ..errors import ConfigError

    try:
        if old_text is not None:
            target.with_name(target.name + ".bak").write_text(old_text, encoding="utf-8")
        durable_write_bytes(target, new_text.encode("utf-8"), overwrite=True)
    except OSError as exc:
        raise ConfigError(f"cannot write {target}: {exc.strerror or exc}") from None


def _print_diff(console, diff: str) -> None:
    from ..text import markup_message as escape

    for line in diff.splitlines():
        style = (
            "green"
            if line.startswith("+")
            else "red"
            if line.startswith("-")
            else "dim"
            if line.startswith("@")
            else ""
        )
        console.print(
            f"[{style}]{escape(line)}[/]" if style else escape(line),
            highlight=False,
            soft_wrap=True,
        )


def _ask_yes_no(console, question: str, *, default: bool) -> bool:
    """y or n at the prompt; Enter takes ``default``; no one there (stdin closed) means no."""
    from ..text import markup_message as escape

    try:
        answer = console.input(escape(question)).strip().lower()
    except EOFError:
        return False
    if not answer:
        return default
    return answer in ("y", "yes")
