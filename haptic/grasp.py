"""The grasp: what one exploratory procedure produces, and what the dataset stores.

Plain typed values (NumPy arrays with documented shapes), shared by the acquisition layer
that makes grasps and the dataset layer that stores them; this module imports nothing of
either. Every time stamp ``t_s`` is host ``time.monotonic()`` seconds; devices that give
their own clock or counter add ``t_device_*`` and ``seq``.

Channel order of the kinesthetic arrays is the published dataset's:
``theta_2l, theta_2r, theta_al, theta_ar`` (distal potentiometers first, then the
actuated servo joints), all in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

KINESTHETIC_CHANNELS = ("theta_2l", "theta_2r", "theta_al", "theta_ar")
KINESTHETIC_STEPS = 41
TACTILE_STEPS = 21
TACTILE_ROWS = 28
TACTILE_COLS = 50
#: one resampled grasp, the classifiers' inputs: (41, 4) degrees and (21, 28, 50) raw units
KINESTHETIC_SHAPE = (KINESTHETIC_STEPS, len(KINESTHETIC_CHANNELS))
TACTILE_FRAME_SHAPE = (TACTILE_ROWS, TACTILE_COLS)
TACTILE_SHAPE = (TACTILE_STEPS, *TACTILE_FRAME_SHAPE)
SOURCES = ("real", "virtual", "imported")


@dataclass
class PwmCommandStream:
    """The Goal PWM sent at each control step."""

    t_s: np.ndarray  #: (n,) float64
    pwm_frac: np.ndarray  #: (n, 2) float32, left and right, -1..1 of 885


@dataclass
class ServoStream:
    """What one GroupSyncRead per sample returned for both actuated joints."""

    t_s: np.ndarray  #: (n,) float64
    seq: np.ndarray  #: (n,) int64, sample counter (servos give no device clock)
    position_deg: np.ndarray  #: (n, 2) float32, theta_al, theta_ar (zero offsets applied)
    pwm_frac: np.ndarray  #: (n, 2) float32, Present PWM / 885
    load_frac: np.ndarray  #: (n, 2) float32, Present Load / 1000


@dataclass
class PotentiometerStream:
    """Frames of the ADC board: the two distal joints."""

    t_s: np.ndarray  #: (n,) float64, host receive time
    t_device_us: np.ndarray  #: (n,) int64, board clock (unwrapped)
    seq: np.ndarray  #: (n,) int64, board frame counter (unwrapped)
    counts: np.ndarray  #: (n, 2) uint16
    angle_deg: np.ndarray  #: (n, 2) float32, theta_2l, theta_2r


@dataclass
class TactileStream:
    """Tekscan frames as they arrived."""

    t_s: np.ndarray  #: (n,) float64, host receive time
    t_device_s: np.ndarray  #: (n,) float64, sensor/bridge clock
    seq: np.ndarray  #: (n,) int64, frame counter
    frames: np.ndarray  #: (n, rows, cols) uint8 raw


@dataclass(frozen=True)
class EarlyStop:
    """How a squeeze that was stopped once its object was known ended (``collect
    --stop-when-sure``). The resampled arrays keep their full shapes; the grid steps after
    the stop were never recorded and hold NaN (rows ``kinesthetic_steps:`` and
    ``tactile_steps:``), so no step is ever extrapolated."""

    #: share of the squeeze window (ramp + hold) reached when the EP was stopped, 0..1
    fraction: float
    #: grid steps recorded: the first ``kinesthetic_steps`` of 41 and ``tactile_steps`` of 21
    kinesthetic_steps: int
    tactile_steps: int
    #: the fused posterior that stopped it: object names and their probabilities
    classes: tuple[str, ...]
    posterior: tuple[float, ...]
    #: the probability asked for (``--stop-when-sure P``)
    threshold: float

    @property
    def top(self) -> tuple[str, float]:
        i = max(range(len(self.posterior)), key=self.posterior.__getitem__)
        return self.classes[i], self.posterior[i]

    def to_dict(self) -> dict[str, Any]:
        return {
            "fraction": self.fraction,
            "kinesthetic_steps": self.kinesthetic_steps,
            "tactile_steps": self.tactile_steps,
            "classes": list(self.classes),
            "posterior": list(self.posterior),
            "threshold": self.threshold,
        }


@dataclass
class Grasp:
    """One labelled grasp. A missing modality is ``None``, never zeros."""

    label: str
    uuid: str
    source: str  #: one of SOURCES
    started_utc: str  #: ISO 8601, UTC
    session_id: str = ""
    operator: str = ""
    #: (41, 4) float32 degrees, KINESTHETIC_CHANNELS order
    kinesthetic: np.ndarray | None = None
    #: (21, 28, 50) float32 raw sensor units (0..255), time first
    tactile: np.ndarray | None = None
    commands: PwmCommandStream | None = None
    servos: ServoStream | None = None
    potentiometers: PotentiometerStream | None = None
    tactile_raw: TactileStream | None = None
    rig: dict[str, Any] = field(default_factory=dict)  #: rig description incl. calibration
    ep: dict[str, Any] = field(default_factory=dict)  #: EP parameters
    resample: dict[str, Any] = field(default_factory=dict)  #: resampling window and parameters
    #: e.g. source files of an import; ``provenance["group"]`` (e.g. "sponge_tube/7") names
    #: one physical grasp for grouped train/test splits (GraspArrays.groups; default the uuid)
    provenance: dict[str, Any] = field(default_factory=dict)
    software_version: str = ""
    notes: dict[str, Any] = field(default_factory=dict)  #: anything else worth keeping (JSON-able)
    #: set when the EP was stopped early because the object was recognised; None otherwise
    early_stop: EarlyStop | None = None

    @property
    def modalities(self) -> tuple[str, ...]:
        out = []
        if self.kinesthetic is not None:
            out.append("kinesthetic")
        if self.tactile is not None:
            out.append("tactile")
        return tuple(out)
