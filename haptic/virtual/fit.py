"""System identification of the virtual objects: each object's plant parameters fitted to
real grasps (``haptic twin fit``).

Per object, independently: the mean of the real grasps' 41 kinesthetic steps (both distal
and both proximal joints) is the target; the twin's squeeze is simulated noise-free, in
simulated time, with the object at its mean pose, and resampled over the same window;
``scipy.optimize.least_squares`` moves the contact width and asymmetry, the distal wrap
at contact (left, right), the stiffness, the give (compression where the object bottoms
out) and the distal wrap gain and the gearbox's breakaway torque (the contact onset) to bring the two together. The grasp-to-grasp spread is not
fitted by simulation: the pose spreads are set from the real spread of the first step's
proximal and distal angles. With tactile grasps, the family's pressure gain is scaled per
object so the simulated total load at the end of the squeeze matches the real one.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..acquisition.profile import EpProfile
from ..config import EpConfig
from ..errors import DatasetError
from ..writes import output_path
from .catalog import active_catalog, dump_catalog
from .gripper import GAP0_MM, LINK_MM, VirtualGripper
from .objects import ObjectSpec

#: the fit's own control rate: the plant is quasi-static, so the resampled curve barely
#: depends on it, and a tenth of the rig's 100 Hz moves the resampled curve by < 0.1 deg on average
FIT_CONTROL_HZ = 10.0
FIT_SUBSTEP_S = 0.1
#: (field, lower, upper); stiffness and give are fitted in log space
_PARAMS = (
    ("size_mm", 5.0, 95.0),
    ("bias_deg", -20.0, 20.0),
    ("wrap_l", 0.0, 85.0),
    ("wrap_r", 0.0, 85.0),
    ("log_stiffness", math.log(0.02), math.log(300.0)),
    ("log_max_compression_mm", math.log(0.3), math.log(120.0)),
    ("wrap_gain_deg_per_mm", 0.0, 6.0),
    ("breakaway_nm", 0.0, 1.2),
)


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def simulate_mean(spec: ObjectSpec, profile: EpProfile, steps: int = 41) -> np.ndarray:
    """The noise-free squeeze of ``spec`` at its mean pose: (steps, 4) degrees in the
    published channel order (theta_2l, theta_2r, theta_al, theta_ar)."""
    still = dataclasses.replace(spec, pose_sd_deg=0.0, wrap_sd_deg=0.0)
    clock = _Clock()
    g = VirtualGripper(still, seed=0, clock=clock, substep_s=FIT_SUBSTEP_S)
    ws, we = profile.squeeze_window_s
    t, pwm = profile.schedule()
    keep = (t >= ws - 2.0 / profile.control_hz) & (t <= we + 2.0 / profile.control_hz)
    rows = []
    for ti, p, k in zip(t, pwm, keep, strict=True):
        clock.t = float(ti)
        g.command(0, float(p), True)
        g.command(1, float(p), True)
        if k:
            d = g.distal_deg()
            rows.append(
                (ti, d[0], d[1], g.servo_state(0).position_deg, g.servo_state(1).position_deg)
            )
    a = np.asarray(rows)
    grid = np.linspace(ws, we, steps)
    return np.stack([np.interp(grid, a[:, 0], a[:, c]) for c in range(1, 5)], axis=1)


def _vector(s: ObjectSpec) -> np.ndarray:
    return np.array(
        [
            s.size_mm,
            s.bias_deg,
            s.wrap_deg[0],
            s.wrap_deg[1],
            math.log(s.stiffness),
            math.log(s.max_compression_mm),
            s.wrap_gain_deg_per_mm,
            s.breakaway_nm,
        ]
    )


def _spec(base: ObjectSpec, x: np.ndarray) -> ObjectSpec:
    return dataclasses.replace(
        base,
        size_mm=float(x[0]),
        bias_deg=float(x[1]),
        wrap_deg=(float(x[2]), float(x[3])),
        stiffness=float(math.exp(x[4])),
        max_compression_mm=float(math.exp(x[5])),
        wrap_gain_deg_per_mm=float(x[6]),
        breakaway_nm=float(x[7]),
    )


@dataclass(frozen=True)
class ObjectFit:
    name: str
    grasps: int
    rms_before_deg: float  #: starting catalog entry vs the real mean, over 41 x 4
    rms_after_deg: float
    evaluations: int
    spec: ObjectSpec

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "grasps": self.grasps,
            "rms_before_deg": round(self.rms_before_deg, 3),
            "rms_after_deg": round(self.rms_after_deg, 3),
            "evaluations": self.evaluations,
        }


def fit_object(
    base: ObjectSpec, real: np.ndarray, profile: EpProfile, budget: int = 60
) -> ObjectFit:
    """Fit ``base``'s parameters to ``real`` (n, 41, 4) grasps of that object."""
    from scipy.optimize import least_squares

    target = real.mean(0)
    lo = np.array([p[1] for p in _PARAMS])
    hi = np.array([p[2] for p in _PARAMS])
    x0 = np.clip(_vector(base), lo + 1e-6, hi - 1e-6)
    # a first guess from the real curve itself: the proximal angles at the window's start
    # are about where the fingers met the object, the distal ones its wrap there
    c0 = math.radians(float(target[0, 2:].mean()) - 1.0)
    x0[0] = GAP0_MM - LINK_MM * math.sin(min(max(c0, 0.05), 1.5))
    x0[1] = float(target[0, 3] - target[0, 2]) / 2.0
    x0[2:4] = target[0, :2]
    x0 = np.clip(x0, lo + 1e-6, hi - 1e-6)
    evals = [0]

    def residual(x: np.ndarray) -> np.ndarray:
        evals[0] += 1
        return (simulate_mean(_spec(base, x), profile, real.shape[1]) - target).ravel()

    r0 = residual(_vector(base).clip(lo + 1e-6, hi - 1e-6))
    # least_squares counts the calls of its own steps, not those of the Jacobian's finite
    # differences: ``budget`` is simulated squeezes in all, so it is split here, over two
    # starts (the onset's breakaway makes the fit's surface step-shaped: a fit started
    # without it rarely finds it)
    res = None
    for breakaway in (0.02, 0.3):
        x = x0.copy()
        x[-1] = breakaway
        r = least_squares(
            residual,
            x,
            bounds=(lo, hi),
            max_nfev=max(2, budget // (2 * (len(_PARAMS) + 1))),
            diff_step=1e-2,
            x_scale="jac",
        )
        if res is None or r.cost < res.cost:
            res = r
    rms = float(np.sqrt(np.mean(res.fun**2)))
    spec = _spec(base, res.x)
    first = real[:, 0, :]
    spec = dataclasses.replace(
        spec,
        pose_sd_deg=float(np.std(first[:, 2:].mean(1))),
        wrap_sd_deg=float(np.std(first[:, :2], axis=0).mean()),
    )
    return ObjectFit(base.name, len(real), float(np.sqrt(np.mean(r0**2))), rms, evals[0], spec)


def fit_pressure(spec: ObjectSpec, real_tactile: np.ndarray, rounds: int = 2) -> ObjectSpec:
    """Scale the object's pressure so the simulated sensor's mean total load over the
    squeeze matches ``real_tactile`` (n, 21, rows, cols) raw; the response goes as
    load^GAMMA, so the scale moves by the ratio's GAMMA-th root each round."""
    from ..config import RigConfig
    from .gripper import GAMMA
    from .simtime import SimOptions, SimulatedRig

    cfg = RigConfig()
    target = float(real_tactile.sum((2, 3)).mean())
    for _ in range(rounds):
        rig = SimulatedRig(spec, cfg, EpProfile.from_config(cfg.ep), 0, SimOptions(substep_s=0.04))
        got = float(rig.grasp(spec.name, {}).tactile.sum((1, 2)).mean())
        if got <= 0 or target <= 0:
            break
        scale = float(np.clip(spec.pressure_scale * (target / got) ** (1.0 / GAMMA), 0.05, 20.0))
        spec = dataclasses.replace(spec, pressure_scale=scale)
    return spec


@dataclass
class FitReport:
    version: str
    out: str
    rows: list[ObjectFit] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "version": self.version,
            "out": self.out,
            "objects": [r.to_dict() for r in self.rows],
        }


def fit_profile() -> EpProfile:
    return dataclasses.replace(EpProfile.from_config(EpConfig()), control_hz=FIT_CONTROL_HZ)


def fit_catalog(
    dataset: str | Path,
    names: list[str],
    out: str | Path,
    *,
    budget: int = 60,
    start: str = "builtin",
    on_object: Callable[[ObjectFit], None] | None = None,
) -> FitReport:
    """Fit ``names`` to the real grasps of ``dataset``; write the catalog file ``out``."""
    from ..dataset.arrays import load_arrays

    arrays = load_arrays(dataset)
    base = active_catalog(start).objects
    profile = fit_profile()
    version = "fitted-" + _dt.date.today().isoformat()
    report = FitReport(version, str(out))
    fitted: dict[str, ObjectSpec] = {}
    for name in names:
        rows = (arrays.labels == name) & arrays.has_kinesthetic
        if not rows.any():
            raise DatasetError(
                f"{dataset}: no kinesthetic grasp labelled {name!r}",
                hint="fit the objects the dataset holds (--object), e.g. the published grasps",
            )
        row = fit_object(base[name], arrays.kinesthetic[rows].astype(np.float64), profile, budget)
        tac = (arrays.labels == name) & arrays.has_tactile
        if tac.any():
            row = dataclasses.replace(row, spec=fit_pressure(row.spec, arrays.tactile[tac]))
        fitted[name] = row.spec
        report.rows.append(row)
        if on_object is not None:
            on_object(row)
    specs = [fitted.get(n, s) for n, s in base.items() if n in fitted]
    header = (
        f"Virtual objects fitted by 'haptic twin fit {Path(dataset).name}' ({budget} evaluations"
        " per object).\nRMS error of the mean kinesthetic curve (deg), per object:\n"
        + "\n".join(f"  {r.name}: {r.rms_after_deg:.2f}" for r in report.rows)
    )
    with output_path(out, what="catalog") as tmp:
        tmp.write_text(dump_catalog(version, specs, header), encoding="utf-8")
    return report
