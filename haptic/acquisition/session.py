"""A recording session: place the object, run the EP, write the grasp at once, next.

Each finished grasp goes through :class:`haptic.dataset.store.DatasetStore` (atomic,
fsynced) before the next begins, so a crash or a kill loses at most the grasp in flight.
A grasp that fails (a servo fault, a stream that stops, a stream that does not cover the
squeeze) is not written; the session goes on with the next one, after reopening the
stream that failed, or stops with a message when the rig cannot go on. ``r`` at the
prompt moves the last grasp into ``<dataset>/rerecorded/`` (kept, not deleted, and not
part of the dataset) and records it again; ``q`` stops.
"""

from __future__ import annotations

import shutil
import uuid as _uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import RigConfig
from ..errors import DeviceLostError, HapticError
from ..text import markup, markup_message
from .profile import EpProfile
from .recorder import GraspAborted, RigDevices, record_grasp

#: this many failed grasps in a row stop the session: something needs a person
MAX_CONSECUTIVE_FAILURES = 3
RERECORDED_DIR = "rerecorded"
#: the answers a prompt takes (a terminal's keys, a pipe's lines): Enter records, r records
#: the last grasp again, q stops; anything else from a pipe stops the session, since a
#: script that says "quit" or "no" must not start the fingers
ANSWERS = ("", "r", "q")
#: each device a stream failure names, for the line that ends a session
DEVICE_NAMES = {"adc": "the ADC board", "tekscan": "the Tekscan bridge"}


@dataclass
class SessionSummary:
    session_id: str
    label: str
    planned: int
    written: list[Path] = field(default_factory=list)
    rejected: list[tuple[int, str, str]] = field(default_factory=list)  #: (attempt, cause, message)
    rerecorded: list[Path] = field(default_factory=list)
    stopped: str = ""  #: why the session ended early ("" when it recorded every grasp)
    #: the session ended on an error (a device lost or not reopened, failures in a row, an
    #: answer it does not take), not as planned or by the operator's q
    error: bool = False
    #: per written grasp (collect --model), the recognition line shown after it was written
    recognitions: list[tuple[str, str]] = field(default_factory=list)  #: (file name, line)

    def to_dict(self) -> dict:
        return {
            "session_id": self.session_id,
            "label": self.label,
            "planned": self.planned,
            "written": [str(p) for p in self.written],
            "rejected": [{"attempt": a, "cause": c, "message": m} for a, c, m in self.rejected],
            "rerecorded": [str(p) for p in self.rerecorded],
            "stopped": self.stopped,
            "error": self.error,
            **(
                {"recognitions": [{"grasp": f, "recognition": r} for f, r in self.recognitions]}
                if self.recognitions
                else {}
            ),
        }


def _result_line(g) -> str:
    parts = []
    stop = g.early_stop
    if stop is not None:
        top, p = stop.top
        parts.append(
            f"stopped at {stop.fraction * 100:.0f} % of the squeeze: {top} {p * 100:.0f} %"
        )
    if g.kinesthetic is not None:
        k = g.kinesthetic[: stop.kinesthetic_steps] if stop is not None else g.kinesthetic
        a0, a1 = round(float(k[0, 2:].mean())), round(float(k[-1, 2:].mean()))
        d0, d1 = round(float(k[0, :2].mean())), round(float(k[-1, :2].mean()))
        parts.append(f"theta_a {a0}->{a1} deg, theta_2 {d0}->{d1} deg")
    if g.tactile is not None:
        parts.append(f"tactile peak {float(np.nanmax(g.tactile)):.0f}")
    a = g.ep.get("achieved", {})
    c = a.get("control", {})
    if c:
        parts.append(
            f"control {1e3 / c['interval_p50_ms']:.0f} Hz, p99 jitter {c['jitter_p99_ms']:.1f} ms"
        )
    return "; ".join(parts)


def run_session(
    cfg: RigConfig,
    store,
    *,
    label: str,
    grasps: int,
    profile: EpProfile,
    source: str,
    operator: str = "",
    yes: bool = False,
    console=None,
    ask: Callable[[str], str] | None = None,
    live: bool = True,
    notes: dict | None = None,
    summary: SessionSummary | None = None,
    on_written: Callable[[object, Path], str] | None = None,
    watch=None,
) -> SessionSummary:
    """Record up to ``grasps`` grasps of ``label`` into ``store``; the summary.

    ``on_written(grasp, path)`` runs after each grasp is durably written (e.g. its
    recognition); its line is shown and kept in the summary. Whatever it raises is shown and
    the session goes on: it can never cost the grasp.

    ``watch`` (an :class:`~.anytime_watch.AnytimeWatch`) computes the posterior during each
    EP and, with a threshold, stops the squeeze once the object is known.

    ``ask`` reads the operator's answer at each prompt (default: one key on a terminal, a
    line from a pipe, see :mod:`haptic.acquisition.prompt`); with
    ``yes`` there are no prompts. KeyboardInterrupt and the stop signals propagate after the torque
    is off and the devices are closed; grasps already written stay written.
    """
    from rich.console import Console

    console = console or Console()
    if ask is None:
        from .prompt import read_key

        def ask(text: str) -> str:
            return read_key(console, text)

    if summary is None:
        summary = new_summary(label, grasps)
    from ..dataset.store import check_names

    check_names(label, operator, summary.session_id)  # before the EP, not when its grasp is written
    try:
        _loop(
            cfg,
            store,
            summary,
            label=label,
            grasps=grasps,
            profile=profile,
            source=source,
            operator=operator,
            yes=yes,
            console=console,
            ask=ask,
            live=live,
            notes=notes,
            on_written=on_written,
            watch=watch,
        )
    except KeyboardInterrupt:
        summary.stopped = "interrupted (Ctrl-C); torque is off, the grasp in flight was not written"
        raise
    except SystemExit as exc:
        by = f" by {exc.signal_name}" if getattr(exc, "signal_name", None) else ""
        summary.stopped = (
            f"terminated{by} (exit {exc.code}); torque is off, the grasp in flight was not written"
        )
        raise
    return summary


def new_summary(label: str, grasps: int) -> SessionSummary:
    return SessionSummary(session_id=_uuid.uuid4().hex[:12], label=label, planned=grasps)


def _loop(
    cfg,
    store,
    summary: SessionSummary,
    *,
    label,
    grasps,
    profile,
    source,
    operator,
    yes,
    console,
    ask,
    live,
    notes,
    on_written=None,
    watch=None,
) -> None:
    attempt = 0
    failures = 0
    rates = {"control": profile.control_hz, "adc": cfg.adc.rate_hz}
    with RigDevices.open(cfg) as devices:
        while len(summary.written) < grasps:
            n = len(summary.written) + 1
            if not yes:
                try:
                    answer = ask(
                        f"Place [bold]{markup(label)}[/] in the gripper; Enter records grasp "
                        f"{n}/{grasps}"
                        f"{', r records the last one again' if summary.written else ''}, q stops: "
                    )
                except EOFError:  # stdin closed: nobody there to place the object
                    answer = "q"
                answer = answer.strip().lower()
                if answer not in ANSWERS:
                    summary.stopped = (
                        f"the answer {answer[:40]!r} is not one the prompt takes (an empty line records, "
                        "r records the last grasp again, q stops): stopped, nothing recorded for it"
                    )
                    summary.error = True
                    break
                if answer == "q":
                    summary.stopped = "stopped by the operator"
                    break
                if answer == "r" and summary.written:
                    last = summary.written.pop()
                    keep = store.path / RERECORDED_DIR
                    keep.mkdir(exist_ok=True)
                    moved = keep / last.name
                    shutil.move(str(last), str(moved))
                    summary.rerecorded.append(moved)
                    console.print(
                        f"moved {markup(last.name)} to {RERECORDED_DIR}/; "
                        f"recording grasp {n - 1} again"
                    )
                    n -= 1
            attempt += 1
            title = f"{label}: grasp {n}/{grasps} ({source} rig)"
            try:
                if live and console.is_terminal:
                    from .live import LiveView

                    with LiveView(console, profile, title, rates_hz=rates) as view:
                        g = record_grasp(
                            devices,
                            cfg,
                            profile,
                            label=label,
                            source=source,
                            operator=operator,
                            session_id=summary.session_id,
                            on_live=view.update,
                            notes=notes,
                            watch=watch,
                        )
                else:
                    # no live view: one line, so a log (or a script) sees each EP begin
                    from ..text import markup_message as escape

                    console.print(
                        f"{escape(title)}: recording ({profile.duration_s:g} s EP) ...",
                        highlight=False,
                    )
                    g = record_grasp(
                        devices,
                        cfg,
                        profile,
                        label=label,
                        source=source,
                        operator=operator,
                        session_id=summary.session_id,
                        notes=notes,
                        watch=watch,
                    )
            except DeviceLostError as exc:
                # nothing to reopen: the grasp in flight is lost, the servos are off where the
                # bus still answers (ep_session), and the operator must bring the device back
                summary.stopped = (
                    f"{exc.message}: {exc.remedy} and run collect again; "
                    "the grasp in flight was not written"
                )
                summary.error = True
                break
            except GraspAborted as exc:
                failures += 1
                summary.rejected.append((attempt, exc.cause, str(exc)))
                console.print(
                    f"[bold red]grasp {n} rejected[/] ({exc.cause}): {markup_message(exc)}",
                    highlight=False,
                )
                stop = _recover(devices, cfg, exc, console)
                if stop:
                    summary.stopped = stop
                    summary.error = True
                    break
                if failures >= MAX_CONSECUTIVE_FAILURES:
                    summary.stopped = (
                        f"{failures} grasps in a row failed; check the rig ('haptic rig check')"
                    )
                    summary.error = True
                    break
                continue
            failures = 0
            path = store.write(g)
            summary.written.append(path)
            console.print(
                f"[green]grasp {n}/{grasps} written[/] {markup(path.name)}: "
                f"{markup_message(_result_line(g))}",
                highlight=False,
            )
            if on_written is not None:
                _after_write(on_written, g, path, summary, console)


def _after_write(hook, g, path: Path, summary: SessionSummary, console) -> None:
    """The grasp is on disk already; nothing here may stop the session."""
    from ..text import markup_message as escape

    try:
        line = str(hook(g, path))
    except Exception as exc:  # noqa: BLE001 - a failing hook must never cost the session
        line = f"recognition failed ({type(exc).__name__}: {exc}); the grasp is written"
    summary.recognitions.append((path.name, line))
    console.print(f"  recognised: {escape(line)}", highlight=False)


def _recover(devices: RigDevices, cfg: RigConfig, exc: GraspAborted, console) -> str:
    """Make the rig usable after a failed grasp; a reason to stop when it cannot be."""
    try:
        if exc.cause == "servos.bus":
            if getattr(devices.servos, "virtual", False):
                return (
                    "the virtual rig's servo bus stopped answering (an overloaded machine, or the rig "
                    "has stopped); start again when the machine is less busy, or raise servos.retries"
                )
            return "the servo bus stopped answering; check its power and cable, then start again"
        if exc.cause == "adc":
            devices.reopen_adc(cfg)
        elif exc.cause == "tekscan":
            devices.reopen_tekscan(cfg)
            # a bridge that says HELLO and nothing more is not back: the fingers must not
            # squeeze again until a frame has come
            devices.tekscan.read(1)
    except HapticError as again:
        name = DEVICE_NAMES.get(exc.cause, f"the {exc.cause} device")
        return (
            f"{name} failed and cannot be reopened ({again.message}): "
            "plug it back in (or restart it) and run collect again"
        )
    return ""


def print_summary(console, s: SessionSummary, out: Path) -> None:
    from rich.table import Table

    from ..text import markup_message as escape

    console.print(
        f"[bold]session {s.session_id}[/]: {escape(s.label)} into {escape(str(out))}",
        highlight=False,
    )
    t = Table(show_header=False)
    t.add_column("")
    t.add_column("")
    t.add_row("written", f"{len(s.written)} of {s.planned}")
    t.add_row("rejected", str(len(s.rejected)))
    causes: dict[str, int] = {}
    for _, cause, _msg in s.rejected:
        causes[cause] = causes.get(cause, 0) + 1
    for cause, k in causes.items():
        first = next(m for _, c, m in s.rejected if c == cause)
        t.add_row(f"  {cause}", escape(f"{k} x: {first}"))
    if s.rerecorded:
        t.add_row("recorded again", f"{len(s.rerecorded)} (old files in {RERECORDED_DIR}/)")
    if s.stopped:
        t.add_row("stopped", escape(s.stopped))
    for name, line in s.recognitions:
        t.add_row(f"  {escape(name[:24])}", escape(line))
    console.print(t)
