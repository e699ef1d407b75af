"""The errors a person can act on.

Every user mistake or device fault raises a :class:`HapticError` subclass whose message
says what happened, where (file and line, port, servo id) and what to do. The CLI prints
the message on one line and exits with :attr:`HapticError.exit_code`; anything else that
escapes is a bug and shows a traceback.
"""

from __future__ import annotations


class HapticError(Exception):
    """Base of every error meant for a person rather than a programmer."""

    exit_code = 1

    def __init__(self, message: str, *, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        if self.hint:
            return f"{self.message} ({self.hint})"
        return self.message


def did_you_mean(name: str, choices) -> str:
    """``": did you mean sponge?"`` for a near miss among ``choices``, else ``""``.

    For messages about a mistyped name: the caller appends it to "unknown object 'spnge'".
    """
    import difflib

    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=3, cutoff=0.6)
    if not close:
        return ""
    return ": did you mean " + " or ".join(close) + "?"


class UsageError(HapticError):
    """The command line itself is wrong (exit code 2, like click's own usage errors)."""

    exit_code = 2


class ConfigError(HapticError):
    """The rig description (TOML) is missing, malformed or out of range."""


class DeviceError(HapticError):
    """A device of the rig is absent, misconfigured, or misbehaving."""

    def __init__(self, message: str, *, port: str | None = None, hint: str | None = None) -> None:
        super().__init__(message, hint=hint)
        self.port = port


class DeviceInUseError(DeviceError):
    """Another session or program holds the device; nothing was sent to it."""


class DeviceLostError(DeviceError):
    """A device disappeared while in use (unplugged, or the program behind it was killed).

    ``remedy`` says what brings it back ("plug it back in"); the session that meets one
    ends, since nothing it would record without the device is worth keeping."""

    def __init__(
        self, message: str, *, port: str | None = None, remedy: str = "plug it back in"
    ) -> None:
        super().__init__(message, port=port, hint=f"{remedy}, then start again")
        self.remedy = remedy


class ServoError(DeviceError):
    """A Dynamixel servo (or its bus) failed."""

    def __init__(
        self,
        message: str,
        *,
        port: str | None = None,
        servo_id: int | None = None,
        hint: str | None = None,
    ) -> None:
        super().__init__(message, port=port, hint=hint)
        self.servo_id = servo_id


class ServoCommunicationError(ServoError):
    """No reply, a corrupt reply, or retries exhausted on the servo bus."""


class ServoWatchdogError(ServoError):
    """A servo's Bus Watchdog tripped mid-EP: it heard no instruction for too long and stopped."""


class ServoTorqueLostError(ServoError):
    """A servo stopped driving mid-EP without a fault of its own: its Torque Enable reads 0
    (switched off from outside) or it restarted (a power cycle, a REBOOT from another program)."""


class ServoHardwareError(ServoError):
    """A servo reported a Hardware Error Status bit (overload, overheating, voltage...)."""

    def __init__(self, message: str, *, status: int = 0, **kwargs) -> None:
        super().__init__(message, **kwargs)
        self.status = status


class AdcError(DeviceError):
    """The potentiometer ADC board failed or sent something unexpected."""


class TekscanError(DeviceError):
    """The Tekscan live bridge failed."""


class FormatError(HapticError):
    """A file is not in the expected format; names the file and, where known, the line."""

    def __init__(
        self,
        message: str,
        *,
        path: str | None = None,
        line: int | None = None,
        hint: str | None = None,
    ) -> None:
        where = ""
        if path is not None:
            where = f"{path}:{line}: " if line is not None else f"{path}: "
        super().__init__(where + message, hint=hint)
        self.path = path
        self.line = line


class DatasetError(HapticError):
    """A dataset cannot be read, written or understood."""


class AcquisitionError(HapticError):
    """The exploratory procedure could not be carried out or recorded."""


class ModelError(HapticError):
    """A model bundle is unusable: wrong version, shapes or classes."""
