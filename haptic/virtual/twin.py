"""Virtual twins: the real drivers, each over the emulator of its device in a virtual rig.

A twin IS the real driver (a subclass): the same wire protocol, the same dynamixel-sdk and
pyserial code, the same errors; only ``open`` first starts a virtual rig (a subprocess, see
``haptic.virtual.rig``) and points the driver at its endpoint, and ``close`` stops it. So a
twin satisfies the driver's interface (``haptic.drivers.interfaces``) by construction.

This is what ``haptic.devices.make`` gives for a lone ``virtual://`` URL. A whole rig of
``virtual://`` devices is served by one shared rig instead (``haptic.devices.served``), so
that one plant moves the fingers every sensor measures.
"""

from __future__ import annotations

from typing import Any

from ..config import RigConfig
from ..drivers.dynamixel import ServoBus
from ..drivers.potentiometer import PotentiometerBoard
from ..drivers.tekscan_bridge import TekscanBridgeClient
from .rig import VirtualRig, endpoint_overrides

#: a port name for messages before open (the pty exists only once the rig runs)
PENDING = "virtual://(not started)"


class _Twin:
    """Mixin: a virtual rig around the driver's own open/close."""

    _kind = ""
    _rig: VirtualRig | None = None

    def _twin_init(self, params, cfg: RigConfig) -> None:
        self._params = params
        self._cfg = cfg
        self._rig = None

    def _point_at(self, values: dict) -> None:
        raise NotImplementedError

    def open(self) -> Any:
        if self._rig is None:
            rig = self._params.rig(self._cfg.path)
            rig.__enter__()
            self._rig = rig
            try:
                self._point_at(endpoint_overrides(rig.endpoints)[self._kind])
            except BaseException:
                self._stop_rig()
                raise
        try:
            return super().open()  # type: ignore[misc]
        except BaseException:
            self._stop_rig()
            raise

    def close(self) -> None:
        try:
            super().close()  # type: ignore[misc]
        finally:
            self._stop_rig()

    def _stop_rig(self) -> None:
        rig, self._rig = self._rig, None
        if rig is not None:
            rig.__exit__(None, None, None)


class VirtualServoBus(_Twin, ServoBus):
    _kind = "servos"

    def __init__(self, params, cfg: RigConfig, **options: Any) -> None:
        s = cfg.servos
        super().__init__(
            PENDING,
            baudrate=s.baudrate,
            ids=s.ids,
            pwm_limit=s.pwm_limit,
            retries=s.retries,
            zero_deg=(s.left_zero_deg, s.right_zero_deg),
            **options,
        )
        self._twin_init(params, cfg)

    def _point_at(self, values: dict) -> None:
        self.port_name = values["port"]


class VirtualPotentiometerBoard(_Twin, PotentiometerBoard):
    _kind = "adc"

    def __init__(self, params, cfg: RigConfig, **options: Any) -> None:
        a = cfg.adc
        super().__init__(
            PENDING,
            baudrate=a.baudrate,
            calibration=(a.left, a.right),
            rate_hz=a.rate_hz,
            timeout_s=a.timeout_s,
            **options,
        )
        self._twin_init(params, cfg)

    def _point_at(self, values: dict) -> None:
        self.port = values["port"]


class VirtualTekscanClient(_Twin, TekscanBridgeClient):
    _kind = "tekscan"

    def __init__(self, params, cfg: RigConfig, **options: Any) -> None:
        super().__init__("127.0.0.1", cfg.tekscan.port, timeout_s=cfg.tekscan.timeout_s, **options)
        self.where = PENDING
        self._twin_init(params, cfg)

    def _point_at(self, values: dict) -> None:
        self.host, self.port = values["host"], int(values["port"])
        self.where = f"{self.host}:{self.port}"


_TWINS = {
    "servos": VirtualServoBus,
    "adc": VirtualPotentiometerBoard,
    "tekscan": VirtualTekscanClient,
}


def make_twin(kind: str, params, cfg: RigConfig, **options: Any) -> Any:
    return _TWINS[kind](params, cfg, **options)
