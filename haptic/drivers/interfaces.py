"""What the rig is made of, as interfaces: a servo bus, a joint-angle sensor, a tactile source.

Each real driver (``dynamixel.ServoBus``, ``potentiometer.PotentiometerBoard``,
``tekscan_bridge.TekscanBridgeClient``) satisfies one of these protocols, and so does its
virtual twin (the same driver over the device emulator, ``haptic.virtual.twin``), so the
layers above (the recorder, the rig check, the live view) name the protocol, never a class.
The protocols are ``runtime_checkable``: ``isinstance(dev, JointAngleSensor)`` checks that
the methods exist (not their signatures; the tests in tests/test_interfaces.py run each pair
for real). A new device kind gets a protocol here and a stream adapter in
``haptic.acquisition.streams``; see docs/adding_a_device.md.

Only the methods the recorder and the rig check use are part of an interface; a driver's
own extras (``ServoBus.read_register``, ``PotentiometerBoard.stuck_channels``) are not.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager
from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class Device(Protocol):
    """Open/close, usable as a context manager, with counters since open in ``stats``."""

    #: where the device is, for messages: a port, a URL, "host:port"
    where: str
    #: counters since open (dataclass); every driver has ``dropped`` or ``retries``
    stats: Any

    def open(self) -> Any:
        """Connect and identify the device; what it said about itself."""

    def close(self) -> None:
        """Release the device; safe to call twice and after a failed open."""

    def __enter__(self) -> Any: ...

    def __exit__(self, *exc: object) -> None: ...


@runtime_checkable
class ServoBus(Device, Protocol):
    """The two actuated fingers: PWM in, position/PWM/load out, torque only inside ``ep_session``."""

    ids: tuple[int, int]

    def ep_session(self) -> AbstractContextManager[Any]:
        """Torque on for the block; off on every way out (exception, signal, Ctrl-C)."""

    def write_pwm(self, pwm_frac: tuple[float, float]) -> None: ...

    def read_sample(self) -> Any:
        """One sample of both servos (``t_s``, ``position_deg``, ``pwm_frac``, ``load_frac``)."""

    def check_hardware_errors(self) -> None:
        """Raise ``ServoHardwareError`` / ``ServoWatchdogError`` if a servo has faulted, and
        inside an EP ``ServoTorqueLostError`` if one is not driving (torque off, restarted)."""

    def torque_off(self) -> None: ...


@runtime_checkable
class StreamSource(Device, Protocol):
    """A device that streams samples: drained without blocking, bounded by the driver."""

    def read_available(self) -> Sequence[Any]:
        """What has arrived, without blocking; bounded in bytes and time by the driver."""

    def read(self, n: int = 1, timeout_s: float | None = None) -> Sequence[Any]:
        """Block for ``n`` samples (rig check, calibration); raises after ``timeout_s``."""


@runtime_checkable
class JointAngleSensor(StreamSource, Protocol):
    """The distal joints' potentiometers: samples with ``t_s``, ``t_device_us``, ``seq``,
    ``counts`` and ``angle_deg`` (one value per joint)."""

    streaming: bool

    @property
    def is_open(self) -> bool: ...

    def start(self, rate_hz: float | None = None) -> None: ...

    def stop(self) -> None: ...


@runtime_checkable
class TactileSource(StreamSource, Protocol):
    """A pressure image source: frames with ``t_s`` (device clock), ``t_host_s``, ``index``
    and ``raw`` (rows x cols uint8). It streams from ``open`` on."""
