"""Stop when sure: the fused posterior of the squeeze so far, computed while the EP runs.

The resampling grid of a grasp is fixed by the planned EP (41 kinesthetic and 21 tactile
points over the squeeze window), so the first ``k`` points are exact as soon as every
stream has passed them; they do not change when the squeeze goes on. A worker thread
reads the recorder's buffers a few times a second, resamples the points passed so far
(the same code that resamples a finished grasp, :func:`haptic.signal.resample_streams`)
and scores that prefix with a prefix scorer (``haptic.classify.anytime.PrefixScorer``,
handed in by the command: acquisition imports nothing of classify). The control loop
only reads :attr:`AnytimeWatch.stop_requested` (an Event) and :attr:`AnytimeWatch.latest`,
so scoring never holds a servo step; ``collect`` runs the scorer itself in a child process
(:class:`ProcessScorer`), so that it cannot hold the interpreter lock either. Once the top
probability reaches the threshold the loop ends the EP through its usual way out (torque
off in ``ServoBus.ep_session``).

A threshold of 1.0 never stops: a posterior that rounds to 1.0 in floating point is not
certainty, and ``--stop-when-sure 1`` is the documented way to watch without stopping.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..errors import AcquisitionError, UsageError
from ..grasp import KINESTHETIC_STEPS, TACTILE_STEPS, EarlyStop
from ..signal import resample_streams, steps_covered

log = logging.getLogger(__name__)

#: the worker looks at the buffers this often: a grid step of a 46 s EP is ~0.8 s, of a
#: 4 s rehearsal ~0.07 s, and scoring a prefix takes a few milliseconds
POLL_S = 0.05
#: the classifier whose posterior decides (the paper's Bayesian fusion), if the scorer has it
FUSED = "bayesian"
#: how long closing the EP waits for a scoring in flight before leaving it (daemon thread)
JOIN_S = 2.0
#: the interpreter's thread switch interval during a watched EP. Scoring is mostly Python
#: (the fusers, the nearest-neighbour tactile classifier); with the default 5 ms a control
#: step that wakes while the worker holds the GIL waits up to 5 ms for it
SWITCH_INTERVAL_S = 0.0005


class PrefixScorer(Protocol):
    """What the watch needs of a scorer: ``posterior(kinesthetic (k, 4), tactile (j, 28, 50)
    | None)`` gives the posteriors of the prefix over ``classes``: an object whose
    ``fused()`` is the posterior to act on (``haptic.classify.anytime.PrefixPosterior``),
    or a mapping of classifier name to posterior."""

    classes: Sequence[str]

    def posterior(self, kinesthetic: np.ndarray, tactile: np.ndarray | None) -> Any: ...


@dataclass(frozen=True)
class Reading:
    """One posterior of the squeeze so far."""

    fraction: float  #: share of the squeeze window the scored steps reach, 0..1
    kinesthetic_steps: int
    tactile_steps: int
    classes: tuple[str, ...]
    posterior: tuple[float, ...]

    @property
    def top(self) -> tuple[str, float]:
        i = int(np.argmax(self.posterior))
        return self.classes[i], self.posterior[i]


def check_threshold(p: float | None) -> float | None:
    """``--stop-when-sure P``: P in (0, 1]."""
    if p is None:
        return None
    if not (0.0 < float(p) <= 1.0):
        raise UsageError(
            f"--stop-when-sure must be a probability in (0, 1], not {p:g}",
            hint="e.g. --stop-when-sure 0.9 (1 watches the posterior without stopping)",
        )
    return float(p)


class AnytimeWatch:
    """The posterior during one EP at a time (``begin`` ... ``close``), reused for a session."""

    def __init__(
        self,
        scorer: PrefixScorer,
        *,
        threshold: float | None = None,
        kinesthetic_steps: int = KINESTHETIC_STEPS,
        tactile_steps: int = TACTILE_STEPS,
        poll_s: float = POLL_S,
    ) -> None:
        self.scorer = scorer
        self.threshold = check_threshold(threshold)
        self.kinesthetic_steps = int(kinesthetic_steps)
        self.tactile_steps = int(tactile_steps)
        self.poll_s = float(poll_s)
        self.stop_requested = threading.Event()
        self.latest: Reading | None = None
        self.readings: list[Reading] = []
        #: the top probability of each reading, for the live view (a tuple swapped whole)
        self.top_history: tuple[float, ...] = ()
        self.stop_reading: Reading | None = None
        self.error: str = ""
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    # ---------------------------------------------------------------- one EP
    def begin(self, window: tuple[float, float], snapshot: Callable[[], tuple]) -> None:
        """Start watching an EP whose squeeze window is ``window`` (host monotonic s);
        ``snapshot()`` gives (servos, potentiometers, tactile or None) streams so far."""
        self.close()
        self.stop_requested.clear()
        self._done.clear()
        self.latest, self.readings, self.stop_reading, self.error = None, [], None, ""
        self.top_history = ()
        self._window = (float(window[0]), float(window[1]))
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch, SWITCH_INTERVAL_S))
        self._thread = threading.Thread(
            target=self._run, args=(snapshot,), name="haptic-anytime", daemon=True
        )
        self._thread.start()

    def shutdown(self) -> None:
        """After the session: the EP's worker, and the scorer's process if it has one."""
        self.close()
        if hasattr(self.scorer, "close"):
            self.scorer.close()

    def close(self) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join(JOIN_S)
            self._thread = None
            sys.setswitchinterval(self._switch)

    def _run(self, snapshot) -> None:
        _worker_priority()
        scored = (0, 0)
        while not self._done.wait(self.poll_s):
            try:
                scored = self._score(snapshot(), scored)
            except Exception as exc:  # noqa: BLE001 - a scorer fault must never stop the EP
                self.error = f"{type(exc).__name__}: {exc}"
                log.warning("the posterior could not be computed: %s", self.error)
                return
            if self.stop_requested.is_set():
                return

    def _score(self, streams: tuple, scored: tuple[int, int]) -> tuple[int, int]:
        servos, pots, tactile = streams
        k, j = steps_covered(
            servos=servos,
            potentiometers=pots,
            tactile=tactile,
            window=self._window,
            kinesthetic_steps=self.kinesthetic_steps,
            tactile_steps=self.tactile_steps,
        )
        if k < 1 or (tactile is not None and j < 1) or (k, j) == scored:
            return scored
        try:
            res = resample_streams(
                servos=servos,
                potentiometers=pots,
                tactile=tactile if j else None,
                commands=None,
                kinesthetic_steps=self.kinesthetic_steps,
                tactile_steps=self.tactile_steps,
                window=self._window,
                steps=(k, max(j, 1)),
            )
        except AcquisitionError:
            return scored  # a stream not yet placed on its clock: the next look
        kin = res.kinesthetic[:k]
        tac = res.tactile[:j] if res.tactile is not None else None
        reading = self._reading(self.scorer.posterior(kin, tac), k, j)
        self.readings.append(reading)
        self.top_history = (*self.top_history, reading.top[1])
        self.latest = reading
        if self.threshold is not None and self.threshold < 1.0:
            if reading.top[1] >= self.threshold:
                self.stop_reading = reading
                self.stop_requested.set()
        return (k, j)

    def _reading(self, result: Any, k: int, j: int) -> Reading:
        classes = tuple(str(c) for c in getattr(result, "classes", self.scorer.classes))
        if hasattr(result, "fused"):
            post, name = np.asarray(result.fused(), dtype=np.float64).reshape(-1), "fused"
        else:
            name = FUSED if FUSED in result else next(iter(result))
            post = np.asarray(result[name], dtype=np.float64).reshape(-1)
        if post.size != len(classes) or not np.all(np.isfinite(post)):
            raise AcquisitionError(
                f"the {name} posterior has {post.size} values for {len(classes)} classes"
                " or values that are not finite"
            )
        fraction = max(
            (k - 1) / max(self.kinesthetic_steps - 1, 1), (j - 1) / max(self.tactile_steps - 1, 1)
        )
        return Reading(
            fraction=float(min(1.0, max(0.0, fraction))),
            kinesthetic_steps=k,
            tactile_steps=j,
            classes=classes,
            posterior=tuple(float(x) for x in post),
        )

    # ---------------------------------------------------------------- after the EP
    def early_stop(self, steps: tuple[int, int], fraction: float) -> EarlyStop:
        """The record of a stopped EP: the steps it recorded, the share of the squeeze it
        reached, and the posterior that stopped it."""
        r = self.stop_reading
        assert r is not None
        return EarlyStop(
            fraction=float(min(1.0, max(0.0, fraction))),
            kinesthetic_steps=int(steps[0]),
            tactile_steps=int(steps[1]),
            classes=r.classes,
            posterior=r.posterior,
            threshold=float(self.threshold or 1.0),
        )


def _worker_priority() -> None:
    """This thread just below the control loop's real-time priority (priority.py), where
    allowed: it shares the interpreter lock with the loop, and a thread of the normal class
    that holds the lock can wait many milliseconds for a CPU on a busy machine while the
    loop waits for the lock. Its work between two waits on the scorer is a few milliseconds
    of resampling, so it cannot hold a CPU from anything for long."""
    from ..priority import TIMING_RT_PRIORITY

    if sys.platform != "linux" or not hasattr(os, "sched_setscheduler"):
        return
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(max(1, TIMING_RT_PRIORITY - 1)))
    except OSError as exc:
        log.debug("the posterior worker keeps its scheduling class: %s", exc)


def describe_stop(stop: EarlyStop, top: int = 3) -> str:
    """One line: the posterior that stopped the squeeze, its top objects first."""
    order = np.argsort(-np.asarray(stop.posterior), kind="stable")[:top]
    best = " / ".join(f"{stop.classes[i]} {100 * stop.posterior[i]:.0f}%" for i in order)
    return (
        f"stopped when sure ({100 * stop.threshold:.0f} %) at {100 * stop.fraction:.0f} % "
        f"of the squeeze: {best}"
    )


class ProcessScorer:
    """A prefix scorer run in a child process. In a thread of the recording process the
    scoring holds the interpreter lock the control loop needs, for as long as one NumPy or
    torch call takes: on the project's 2-core VM at load 15-18 a watched EP's control jitter
    rose from 0.03 to 7-12 ms at the 99th percentile, and one EP in four tripped the servos'
    100 ms Bus Watchdog (benchmarks/stop_when_sure_loop.py). ``factory()`` builds the scorer
    in the child (e.g. ``functools.partial(PrefixScorer.from_bundle, "lhf")``); the child
    answers each ``posterior`` with the fused posterior over ``classes``."""

    def __init__(self, factory: Callable[[], PrefixScorer], *, start_timeout_s: float = 300.0):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # no fork of a process that holds threads and torch
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve, args=(child, factory), name="haptic-anytime", daemon=True
        )
        self._proc.start()
        child.close()
        if not self._conn.poll(start_timeout_s):
            self.close()
            raise AcquisitionError(f"the model did not load within {start_timeout_s:g} s")
        kind, payload = self._conn.recv()
        if kind != "ready":
            self.close()
            raise AcquisitionError(f"the model cannot score prefixes: {payload}")
        self.classes: tuple[str, ...] = tuple(payload)

    def posterior(self, kinesthetic: np.ndarray, tactile: np.ndarray | None) -> dict:
        self._conn.send((kinesthetic, tactile))
        kind, payload = self._conn.recv()
        if kind != "posterior":
            raise AcquisitionError(f"the prefix scorer failed: {payload}")
        return {"fused": payload}

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(JOIN_S)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(JOIN_S)
        self._conn.close()


def _serve(conn, factory) -> None:
    """The child (the normal scheduling class, like the process that started it, below the
    loop's real-time class): build the scorer, then answer prefixes until told to stop."""
    import signal

    # Ctrl-C reaches the whole process group: the parent stops this child (close), and a
    # KeyboardInterrupt here would print a traceback beside the parent's one line
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        scorer = factory()
        # the first call pays for lazy imports and first-use set-up (seconds on a busy
        # machine): paid here, before any EP, not in the first squeeze
        scorer.posterior(np.zeros((1, 4), np.float32), np.zeros((1, 28, 50), np.float32))
        conn.send(("ready", [str(c) for c in scorer.classes]))
    except Exception as exc:  # noqa: BLE001 - the parent says it in one line
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the parent has gone
            return
        if msg is None:
            return
        try:
            result = scorer.posterior(*msg)
            fused = result.fused() if hasattr(result, "fused") else next(iter(result.values()))
            conn.send(("posterior", np.asarray(fused, dtype=np.float64)))
        except Exception as exc:  # noqa: BLE001
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
