"""What ends a grasp in flight without ending the session: below both the recorder (which
raises it) and the stream adapters (which raise it for their device), so neither imports
the other."""

from __future__ import annotations

from ..errors import AcquisitionError


class GraspAborted(AcquisitionError):
    """The grasp in flight could not be recorded; the session may go on."""

    def __init__(self, message: str, *, cause: str, hint: str | None = None) -> None:
        super().__init__(message, hint=hint)
        #: servos.hardware, servos.watchdog, servos.torque_lost, servos.bus, adc, tekscan,
        #: resample, deadline
        self.cause = cause
