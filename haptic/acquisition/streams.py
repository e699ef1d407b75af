"""One stream adapter per streaming device: start, bounded drain, stop, stall timeout, and
the mapping of the device's errors to the cause a grasp is aborted with.

The recorder's EP loop, the rig check and the live view go through these adapters, so a
new streaming sensor (a second Tekscan pad, a force sensor, an IMU) is one
:class:`StreamKind` and a device satisfying ``haptic.drivers.interfaces.StreamSource``,
given to :class:`~haptic.acquisition.recorder.RigDevices` as an extra stream: the loop
drains it, a stall aborts the grasp with its cause, and its samples are counted in the
grasp's achieved statistics (docs/adding_a_device.md).

The drain is bounded by the driver (``DRAIN_MAX_BYTES`` / ``DRAIN_MAX_S`` of each driver,
the rig-safety work): an adapter calls ``read_available`` once per control step and never
loops on it, so a flooding device cannot hold the step.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..drivers.interfaces import StreamSource
from ..errors import HapticError

log = logging.getLogger(__name__)

#: a stream silent this long in the EP counts as stopped (when its config gives no timeout)
DEFAULT_STREAM_TIMEOUT_S = 1.0


@dataclass(frozen=True)
class StreamKind:
    """What is particular to one kind of stream; everything else is the adapter's."""

    name: str  #: key in stats and in GraspAborted.cause: "adc", "tekscan", "force", ...
    label: str  #: for people: "ADC", "Tekscan"
    errors: tuple[type[HapticError], ...]  #: the device's own errors, mapped to this cause
    what: str  #: "potentiometer stream": what failed, in an abort message
    stalled: Callable[[str, float], str]  #: (where, silent_s) -> the message of a stall
    stall_hint: str
    start_failed: str  #: "the ADC board did not start streaming"
    device_time_s: Callable[[Any], float]  #: a sample's time on the device's own clock
    stall_error: type[HapticError] | None = None  #: raised on a stall (default: errors[0])


class GraspAbortedFactory:
    """The abort a stream raises for its device (:class:`~.aborts.GraspAborted`)."""

    @staticmethod
    def make(message: str, cause: str, hint: str | None):
        from .aborts import GraspAborted

        return GraspAborted(message, cause=cause, hint=hint)


@dataclass
class StreamAdapter:
    """A streaming device as the EP loop and the rig check use it.

    ``sink`` receives every batch that :meth:`drain` and :meth:`stop` take (the recorder's
    buffers); without one the adapter keeps them in :attr:`samples`.
    """

    kind: StreamKind
    device: StreamSource
    timeout_s: float = DEFAULT_STREAM_TIMEOUT_S
    rate_hz: float | None = None
    sink: Callable[[Sequence[Any]], None] | None = None
    samples: list = field(default_factory=list)
    count: int = 0
    last_s: float = 0.0
    _dropped_at_start: int = 0

    @property
    def name(self) -> str:
        return self.kind.name

    def _take(self, got: Sequence[Any]) -> Sequence[Any]:
        if got:
            self.count += len(got)
            if self.sink is not None:
                self.sink(got)
            else:
                self.samples.extend(got)
        return got

    # -- the EP ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start streaming (when the device has a start) and drop what is left from before:
        it belongs to no grasp. A failure is a GraspAborted with this stream's cause."""
        self._dropped_at_start = int(getattr(self.device.stats, "dropped", 0))
        try:
            start = getattr(self.device, "start", None)
            if start is not None:
                start(self.rate_hz)
            self.device.read_available()
        except self.kind.errors as exc:
            raise self.abort(exc, before=True) from None
        self.last_s = time.monotonic()

    def drain(self, now_s: float) -> Sequence[Any]:
        """What has arrived (bounded by the driver); raises GraspAborted when the stream has
        been silent for ``timeout_s``. Silence is "no VALID sample": bytes that are not
        frames give no samples here, so they cannot hide that the device stopped."""
        try:
            got = self.device.read_available()
            if not got and now_s - self.last_s > self.timeout_s:
                err = self.kind.stall_error or self.kind.errors[0]
                raise err(
                    self.kind.stalled(self.device.where, now_s - self.last_s),
                    port=self.device.where,
                    hint=self.kind.stall_hint,
                )
        except self.kind.errors as exc:
            raise self.abort(exc) from None
        if got:
            self.last_s = now_s
        return self._take(got)

    def stop(self) -> Sequence[Any]:
        """The last samples, then stop streaming; never raises (every way out runs it)."""
        got: Sequence[Any] = ()
        try:
            if getattr(self.device, "is_open", True) and getattr(self.device, "streaming", True):
                got = self.device.read_available()
            if getattr(self.device, "streaming", False):
                self.device.stop()
        except HapticError as exc:
            log.debug("%s: stopping the stream: %s", self.name, exc)
        return self._take(got)

    def abort(self, exc: HapticError, *, before: bool = False):
        """The device's error as the GraspAborted that rejects the grasp in flight."""
        if before:
            msg = f"{self.kind.start_failed}: {exc.message}"
        else:
            msg = f"{self.kind.what} failed during the EP: {exc.message}"
        log.info("grasp aborted by %s: %s", self.name, exc.message)
        return GraspAbortedFactory.make(msg, self.name, exc.hint)

    def dropped(self) -> int:
        """Samples the device lost since :meth:`start`."""
        return int(getattr(self.device.stats, "dropped", 0)) - self._dropped_at_start

    # -- the rig check ------------------------------------------------------------------------
    def watch(self, seconds: float) -> tuple[list, HapticError | None]:
        """Stream for ``seconds`` (the rig check): every sample, and the error that ended it
        early (a sample missing for ``timeout_s``, a disconnect), if any."""
        out: list = []
        error = None
        try:
            start = getattr(self.device, "start", None)
            if start is not None:
                start(self.rate_hz)
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                out += self.device.read(1, timeout_s=self.timeout_s)
        except HapticError as exc:
            error = exc
        finally:
            try:
                if getattr(self.device, "is_open", True):  # after a disconnect nothing is left
                    out += self.device.read_available()
            except HapticError as exc:
                error = error or exc
        return out, error

    def achieved_hz(self, samples: Sequence[Any]) -> float | None:
        """The rate on the device's own clock (host arrival times would blur it with USB and
        scheduler jitter; lost samples still lower it); None under two samples."""
        if len(samples) < 2:
            return None
        span = self.kind.device_time_s(samples[-1]) - self.kind.device_time_s(samples[0])
        return (len(samples) - 1) / span if span > 0 else float("inf")


def _adc_kind() -> StreamKind:
    from ..errors import AdcError

    return StreamKind(
        name="adc",
        label="ADC",
        errors=(AdcError,),
        what="potentiometer stream",
        stalled=lambda where, s: (
            f"the ADC board on {where} stopped streaming: no frame for {s:.2f} s in the EP"
        ),
        stall_hint="check the USB cable and the board's power",
        start_failed="the ADC board did not start streaming",
        device_time_s=lambda sample: sample.t_device_us * 1e-6,
    )


def _tekscan_kind() -> StreamKind:
    from ..errors import TekscanError

    return StreamKind(
        name="tekscan",
        label="Tekscan",
        errors=(TekscanError,),
        what="tactile stream",
        stalled=lambda where, s: (
            f"no frame from the Tekscan bridge at {where} for {s:.2f} s in the EP"
        ),
        stall_hint="check the sensor handle and the bridge PC",
        start_failed="the Tekscan bridge failed before the EP",
        device_time_s=lambda frame: frame.t_s,
    )


ADC = _adc_kind()
TEKSCAN = _tekscan_kind()
