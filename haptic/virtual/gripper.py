"""The virtual gripper: two underactuated fingers closing an object onto the fixed finger.

Quasi-static, one state per finger (the actuated proximal angle), stepped to the clock on
every call:

* **Motor.** An XL430-W250 at 11.1 V: stall torque 1.4 N m, no-load speed 57 rpm, a DC
  motor line between them (back-EMF): ``speed = w0 * (pwm - torque / stall)``. The gearbox
  loses a little torque while moving, but once the joint has rested it needs a breakaway
  torque (``STATIC_FRICTION_NM``) to move again; that is why the published grasps stay flat
  for the first few samples after contact. It is hard to backdrive (``BACKDRIVE_NM``), so
  on the release ramp the fingers open only as far as the object pushes them.
* **Finger.** 1 mm of travel at the contact per degree of the proximal joint; the finger
  itself (links, pads) gives ``FINGER_COMPLIANCE`` in series with the object. The distal
  phalanx is spring loaded: it rests at ``DISTAL_REST_DEG``, wraps onto the object in the
  last ``WRAP_ZONE_DEG`` before contact and then wraps further as the object gives and as
  the force grows.
* **Object.** Contact at a proximal angle set by the object's size and the random pose;
  compression from force ``d = dmax * (1 - exp(-(F / k)^(1/n) / dmax))`` (stiffening,
  bottoming out near ``dmax``), hard inclusions (much stiffer beyond a depth), loose parts
  that rearrange (sudden extra compression at random forces), and hysteresis (a share of
  the peak compression stays set while unloading).
* **Tactile.** The fixed finger takes the sum of both finger forces, spread over a patch
  whose shape comes from the object's family and grows with compression for soft
  objects; sensor response ``255 * (load / F_SAT)^GAMMA``, a fixed background pattern,
  noise, the I-Scan noise threshold (below 4 raw reads 0), 8-bit quantisation and
  saturation at 255.

Full PWM against a blocked finger for ``OVERLOAD_S`` trips the servo's overload protection
(``ServoPlantState.overload``), as the real XL430 does; the default EP (90 %) never does.

A new object pose is drawn every time torque goes on after both fingers were limp.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..grasp import TACTILE_FRAME_SHAPE
from .catalog import get_object
from .objects import ObjectSpec
from .plant import ServoPlantState

STALL_TORQUE_NM = 1.4
NO_LOAD_SPEED_DPS = 57.0 * 6.0
#: gearbox friction while moving: a little, plus a share of the transmitted torque
KINETIC_FRICTION_NM = 0.01
FRICTION_SHARE = 0.1
#: breakaway torque once the joint has rested DWELL_S against an object (static friction
#: grows with dwell time and needs the mesh loaded); each object's ``breakaway_nm``, this
#: unless fitted
STATIC_FRICTION_NM = 0.2
DWELL_S = 0.25
REST_DPS = 0.05
STICK_DPS = 0.5
BACKDRIVE_NM = 0.35
#: return spring of the proximal joint: a preload plus a slope
RETURN_NM = 0.01
RETURN_NM_PER_DEG = 0.0001
#: moment arm of the contact force about the proximal joint
ARM_M = 0.05
MM_PER_DEG = 1.0
FINGER_COMPLIANCE = 2.5  #: N/mm of the finger itself
DISTAL_N_PER_DEG = 8.0
DISTAL_REST_DEG = 0.0
WRAP_ZONE_DEG = 10.0
TRAVEL_DEG = (0.0, 130.0)
#: limp fingers are opened by their return springs at about this speed
OPEN_SPEED_DPS = 120.0
#: the XL430's overload protection: this much PWM against a blocked joint for this long
OVERLOAD_PWM = 0.95
OVERLOAD_S = 3.0
#: finger geometry: the gap to the fixed finger is GAP0 - LINK * sin(theta_a)
GAP0_MM = 100.0
LINK_MM = 80.0
#: tactile sensor
ROWS, COLS = TACTILE_FRAME_SHAPE
F_SAT_N = 0.55  #: load on one sensel that saturates it
GAMMA = 1.25
NOISE_RAW = 1.2
THRESHOLD_RAW = 4
_SUBSTEP_S = 0.004
_PATCH_GRID_MM = 0.25
_F_MAX = 120.0
_STIFF_BEYOND = 60.0  #: N/mm once beyond the force table


def _interp(x: float, xs: list[float], ys: list[float]) -> float:
    """``np.interp`` for one float over increasing ``xs``: the plant calls it ~10^5 times a
    grasp, where numpy's per-call overhead would dominate the simulated-time run."""
    if x <= xs[0]:
        return ys[0]
    i = bisect.bisect_right(xs, x)
    if i >= len(xs):
        return ys[-1]
    x0, x1 = xs[i - 1], xs[i]
    return ys[i - 1] + (ys[i] - ys[i - 1]) * (x - x0) / (x1 - x0)


def contact_deg_for_size(size_mm: float) -> float:
    s = (GAP0_MM - size_mm) / LINK_MM
    return math.degrees(math.asin(min(0.99, max(0.05, s))))


@dataclass
class _Finger:
    theta_deg: float = 0.0
    velocity_dps: float = 0.0
    pwm: float = 0.0
    torque_on: bool = False
    peak_mm: float = 0.0  #: largest total compression in this grasp
    contact_deg: float = 60.0
    wrap_deg: float = 10.0
    rest_deg: float = DISTAL_REST_DEG
    d_tab: np.ndarray = field(
        default_factory=lambda: np.zeros(2)
    )  #: total compression (mm) at F_tab
    obj_tab: np.ndarray = field(
        default_factory=lambda: np.zeros(2)
    )  #: object's own compression at F_tab
    obj_list: list[float] = field(default_factory=lambda: [0.0, 0.0])
    d_list: list[float] = field(default_factory=lambda: [0.0, 0.0])
    force_n: float = 0.0
    load_nm: float = 0.0
    rested_s: float = 0.0  #: how long the joint has not moved
    stalled_s: float = 0.0  #: how long it has been blocked at (nearly) full PWM


@dataclass
class _Pose:
    center: tuple[float, float] = (14.0, 25.0)
    parts: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  #: row, col, weight
    inclusions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  #: row, col, depth_mm
    texture: np.ndarray = field(default_factory=lambda: np.ones((ROWS, COLS)))


class VirtualGripper:
    """The :class:`~haptic.virtual.plant.Plant` of the virtual rig, for one catalog object."""

    def __init__(
        self,
        obj: ObjectSpec | str = "sponge",
        seed: int | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        servo_zero_deg: tuple[float, float] = (0.0, 0.0),
        substep_s: float = _SUBSTEP_S,
    ) -> None:
        self.spec = get_object(obj) if isinstance(obj, str) else obj
        self._rng = np.random.default_rng(seed)
        # the sensor noise draws from its own stream, so the poses of a seed do not depend on
        # how many frames were read between grasps (real-time rig vs simulated time)
        self._noise_rng = np.random.default_rng(None if seed is None else [int(seed), 1])
        self._lock = threading.Lock()
        self._clock = clock
        self._zero = (float(servo_zero_deg[0]), float(servo_zero_deg[1]))
        self._substep_s = float(substep_s)
        self._patch_cache: dict[tuple[int, int], np.ndarray] = {}
        self._f_tab = np.concatenate([[0.0], np.geomspace(1e-3, _F_MAX, 400)])
        self._f_list = self._f_tab.tolist()
        self._fingers = [_Finger(), _Finger()]
        rr, cc = np.mgrid[0:ROWS, 0:COLS]
        self._rr, self._cc = rr.astype(np.float64), cc.astype(np.float64)
        # the sensor's own fixed pattern: a few sensels read a little even when unloaded
        bg = self._rng.exponential(6.0, (ROWS, COLS)) * (self._rng.random((ROWS, COLS)) < 0.35)
        self._background = bg
        self.poses_drawn = 0
        self._draw_pose()
        self._t = clock()

    # -- the pose of one grasp ------------------------------------------------------------
    def _draw_pose(self) -> None:
        s, tr, rng = self.spec, self.spec.traits, self._rng
        c0 = contact_deg_for_size(s.size_mm)
        common = float(
            np.clip(rng.normal(0, s.pose_sd_deg), -2.5 * s.pose_sd_deg, 2.5 * s.pose_sd_deg)
        )
        diff = float(rng.normal(0, 0.35 * s.pose_sd_deg))
        k_factor = float(np.exp(rng.normal(0, 0.12))) if not s.rigid_distal else 1.0
        slips = []
        if tr.slips > 0:
            for _ in range(rng.poisson(tr.slips)):
                slips.append((float(rng.uniform(1.0, 20.0)), float(rng.exponential(1.2))))
        depth_incl = 0.6 * s.max_compression_mm * float(rng.uniform(0.85, 1.15))
        for i, f in enumerate(self._fingers):
            sign = -1.0 if i == 0 else 1.0
            f.contact_deg = float(np.clip(c0 + common + sign * (s.bias_deg + diff), 3.0, 115.0))
            wrap = s.wrap_deg[i] + (0.0 if s.rigid_distal else rng.normal(0, s.wrap_sd_deg))
            f.wrap_deg = float(np.clip(wrap, DISTAL_REST_DEG, 85.0))
            f.rest_deg = s.wrap_deg[i] if s.rigid_distal else DISTAL_REST_DEG
            f.peak_mm = 0.0
            f.obj_tab, f.d_tab = self._compression_table(
                s, k_factor, slips, depth_incl if tr.inclusions else None
            )
            f.obj_list, f.d_list = f.obj_tab.tolist(), f.d_tab.tolist()
        pose = _Pose()
        pose.center = (14.0 + rng.normal(0, 2.0), 25.0 + rng.normal(0, 3.5))
        if tr.parts:
            n = tr.parts
            pr = pose.center[0] + rng.uniform(-tr.rows, tr.rows, n)
            pc = pose.center[1] + rng.uniform(-tr.cols, tr.cols, n)
            pose.parts = np.stack([pr, pc, rng.uniform(0.4, 1.0, n)], axis=1)
        if tr.inclusions:
            n = tr.inclusions
            ir = pose.center[0] + rng.uniform(-0.6, 0.6, n) * tr.rows
            ic = pose.center[1] + rng.uniform(-0.6, 0.6, n) * tr.cols
            pose.inclusions = np.stack([ir, ic, np.full(n, depth_incl)], axis=1)
        if tr.texture > 0:
            coarse = rng.lognormal(0.0, 0.6 * tr.texture, (ROWS // 2 + 1, COLS // 2 + 1))
            pose.texture = np.kron(coarse, np.ones((2, 2)))[:ROWS, :COLS] * rng.lognormal(
                0.0, 0.4 * tr.texture, (ROWS, COLS)
            )
        self._pose = pose
        self.poses_drawn += 1

    def _compression_table(self, s: ObjectSpec, k_factor: float, slips, depth_incl: float | None):
        F = self._f_tab
        k = s.stiffness * k_factor
        dmax = s.max_compression_mm
        lin = (F / k) ** (1.0 / s.exponent)
        obj = dmax * (1.0 - np.exp(-lin / dmax))
        if depth_incl is not None and depth_incl < obj[-1]:
            f_at = float(np.interp(depth_incl, obj, F))
            beyond = F > f_at
            # a hard inclusion: past its depth the object gives about 10x less
            obj = np.where(beyond, depth_incl + (obj - depth_incl) * 0.1, obj)
        for f_k, s_k in slips:
            obj = obj + s_k * np.clip((F - f_k) / 0.4, 0.0, 1.0)
        total = obj + F / FINGER_COMPLIANCE + 1e-9 * np.arange(F.size)  # strictly increasing
        return obj, total

    # -- mechanics -------------------------------------------------------------------------
    def _force(self, f: _Finger, theta: float) -> float:
        d = (theta - f.contact_deg) * MM_PER_DEG
        if d <= 0.0:
            return 0.0
        peak = f.peak_mm
        if d >= peak:
            return self._load_curve(f, d)
        h = self.spec.hysteresis
        d_set = h * peak
        if d <= d_set:
            return 0.0
        return self._load_curve(f, peak) * ((d - d_set) / (peak - d_set)) ** 2

    def _load_curve(self, f: _Finger, d: float) -> float:
        if d <= f.d_tab[-1]:
            return _interp(d, f.d_list, self._f_list)
        return float(self._f_tab[-1] + (d - f.d_tab[-1]) * _STIFF_BEYOND)

    def _load_nm(self, f: _Finger, theta: float) -> float:
        return RETURN_NM + RETURN_NM_PER_DEG * theta + self._force(f, theta) * ARM_M

    def _excess(self, f: _Finger, theta: float) -> float:
        return f.pwm * STALL_TORQUE_NM - self._load_nm(f, theta)

    def _speed(self, f: _Finger, theta: float) -> float:
        if not f.torque_on:
            return -OPEN_SPEED_DPS if theta > TRAVEL_DEG[0] else 0.0
        load = self._load_nm(f, theta)
        e = f.pwm * STALL_TORQUE_NM - load
        if f.rested_s >= DWELL_S and f.force_n > 0.0:
            # a loaded gear mesh that has rested sticks; in free air only the spring loads it
            friction = self.spec.breakaway_nm
        else:
            friction = KINETIC_FRICTION_NM + FRICTION_SHARE * abs(load)
        if e > friction:
            w = NO_LOAD_SPEED_DPS * (e - friction) / STALL_TORQUE_NM
            # a loaded gear mesh creeping slower than this sticks (then needs the breakaway)
            return 0.0 if w < STICK_DPS and f.force_n > 0.0 else w
        if e < -BACKDRIVE_NM:
            return NO_LOAD_SPEED_DPS * (e + BACKDRIVE_NM) / STALL_TORQUE_NM
        return 0.0

    def _step(self, f: _Finger, h: float) -> None:
        theta = f.theta_deg
        w = self._speed(f, theta)
        new = min(max(theta + w * h, TRAVEL_DEG[0]), TRAVEL_DEG[1])
        if f.torque_on and w != 0.0 and self._speed(f, new) * w <= 0.0:
            # the step would cross the equilibrium: find where the gearbox stops it
            lo, hi = theta, new
            for _ in range(14):
                mid = 0.5 * (lo + hi)
                if self._speed(f, mid) * w > 0.0:
                    lo = mid
                else:
                    hi = mid
            new = lo
        f.velocity_dps = (new - theta) / h if h > 0 else 0.0
        # creeping onto its equilibrium (bisection steps of micro-degrees) counts as at rest
        f.rested_s = f.rested_s + h if abs(new - theta) < REST_DPS * h + 1e-6 else 0.0
        blocked = f.torque_on and abs(f.pwm) >= OVERLOAD_PWM and abs(f.velocity_dps) < 1.0
        f.stalled_s = f.stalled_s + h if blocked else 0.0
        f.theta_deg = new
        d = (new - f.contact_deg) * MM_PER_DEG
        if d > f.peak_mm:
            f.peak_mm = d
        if not f.torque_on and new <= TRAVEL_DEG[0] + 1e-9:
            f.peak_mm = 0.0  # open and released: the object recovers
        f.force_n = self._force(f, new)
        f.load_nm = self._load_nm(f, new)

    def _advance(self) -> None:
        now = self._clock()
        dt = now - self._t
        if dt <= 1e-9:  # calls at the same instant (rounding of the callers' schedules)
            return
        self._t = now
        n = max(1, min(5000, int(math.ceil(dt / self._substep_s))))
        h = dt / n
        for f in self._fingers:
            for _ in range(n):
                self._step(f, h)

    def _object_mm(self, f: _Finger) -> float:
        return _interp(f.force_n, self._f_list, f.obj_list) if f.force_n > 0 else 0.0

    # -- the Plant protocol -----------------------------------------------------------------
    def command(self, finger: int, pwm_frac: float, torque_on: bool) -> None:
        with self._lock:
            self._advance()
            if torque_on and not any(f.torque_on for f in self._fingers):
                self._draw_pose()
            f = self._fingers[finger]
            f.pwm = float(min(1.0, max(-1.0, pwm_frac)))
            f.torque_on = bool(torque_on)

    def servo_state(self, finger: int) -> ServoPlantState:
        with self._lock:
            self._advance()
            f = self._fingers[finger]
            pwm = f.pwm if f.torque_on else 0.0
            load = f.load_nm / STALL_TORQUE_NM if f.torque_on else 0.0
            return ServoPlantState(
                position_deg=self._zero[finger] + f.theta_deg,
                velocity_dps=f.velocity_dps,
                pwm_frac=pwm,
                load_frac=float(min(1.0, max(-1.0, load))),
                overload=f.stalled_s >= OVERLOAD_S,
            )

    def _distal(self, f: _Finger) -> float:
        engage = (f.theta_deg - (f.contact_deg - WRAP_ZONE_DEG)) / WRAP_ZONE_DEG
        engage = min(1.0, max(0.0, engage))
        engage = engage * engage * (3.0 - 2.0 * engage)
        if self.spec.rigid_distal:
            return DISTAL_REST_DEG + (f.wrap_deg - DISTAL_REST_DEG) * engage
        wrap = f.rest_deg + (f.wrap_deg - f.rest_deg) * engage
        wrap += self.spec.wrap_gain_deg_per_mm * self._object_mm(f) + f.force_n / DISTAL_N_PER_DEG
        return min(95.0, wrap)

    def distal_deg(self) -> tuple[float, float]:
        with self._lock:
            self._advance()
            return self._distal(self._fingers[0]), self._distal(self._fingers[1])

    def _patch(self, compression_mm: float) -> np.ndarray:
        tr, pose = self.spec.traits, self._pose
        grow = 1.0 + tr.growth_per_mm * compression_mm
        r0, c0 = pose.center
        ar, ac = tr.rows * grow, tr.cols * grow
        rr, cc = self._rr, self._cc

        def disk(rc, cc_, a_r, a_c):
            rho2 = ((rr - rc) / a_r) ** 2 + ((cc - cc_) / a_c) ** 2
            return np.sqrt(np.clip(1.0 - rho2, 0.0, None))

        if tr.patch == "disk":
            w = disk(r0, c0, ar, ac)
        elif tr.patch == "two_blobs":
            w = disk(r0, c0 - 16.0, ar, ac) + disk(r0, c0 + 16.0, ar, ac)
        elif tr.patch == "band":
            w = disk(r0, c0, ar, ac) ** 0.5
        elif tr.patch == "box":
            inside = (np.abs(rr - r0) <= ar) & (np.abs(cc - c0) <= ac)
            edge = inside & ((np.abs(rr - r0) > ar - 1.5) | (np.abs(cc - c0) > ac - 1.5))
            w = inside * 1.0 + edge * 0.8
        elif tr.patch == "diffuse":
            w = disk(r0, c0, ar, ac) ** 0.3
        elif tr.patch == "parts":
            w = np.zeros((ROWS, COLS))
            for pr, pc, pw in pose.parts:
                w += pw * disk(pr, pc, 3.2, 3.2)
        else:
            raise ValueError(tr.patch)
        if tr.texture > 0:
            w = w * pose.texture
        total = float(w.sum())
        if total <= 0:
            return w
        w = w / total
        for ir, ic, depth in pose.inclusions:
            if compression_mm > depth:
                # the foam around a hard inclusion has given way: it carries a growing share
                spot = disk(ir, ic, 2.0, 2.0)
                share = 0.5 * min(1.0, (compression_mm - depth) / 1.5)
                w = w + share * spot / max(float(spot.sum()), 1e-9)
        return w

    def tactile_state(self) -> tuple[float, float]:
        """What the tactile image depends on now: the fixed finger's load (N) and the mean
        compression of the object (mm)."""
        with self._lock:
            self._advance()
            return self._tactile_state()

    def _tactile_state(self) -> tuple[float, float]:
        gain = self.spec.traits.pressure_gain * self.spec.pressure_scale
        force = sum(f.force_n for f in self._fingers) * gain
        comp = 0.5 * sum(self._object_mm(f) for f in self._fingers)
        return force, comp

    def _response(self, comp: float) -> np.ndarray:
        """``255 * (w / F_SAT)^GAMMA`` of the normalised patch at ``comp``, cached per pose on
        a 0.25 mm grid: the image is then ``force^GAMMA`` times it, one multiply a frame."""
        key = (self.poses_drawn, round(comp / _PATCH_GRID_MM))
        hit = self._patch_cache.get(key)
        if hit is None:
            if len(self._patch_cache) > 512:
                self._patch_cache.clear()
            w = self._patch(key[1] * _PATCH_GRID_MM)
            total = float(w.sum())
            w = w / total if total > 0 else np.zeros_like(w)
            hit = 255.0 * (w / F_SAT_N) ** GAMMA
            self._patch_cache[key] = hit
        return hit

    def render_tactile(self, states, noise: np.ndarray | None = None) -> np.ndarray:
        """Tekscan images (n, rows, cols) uint8 for ``states`` [(force, comp), ...] of the
        current pose: noise, the I-Scan threshold, quantisation and saturation included."""
        n = len(states)
        if noise is None:
            noise = self._noise_rng.standard_normal((n, ROWS, COLS), dtype=np.float32)
            noise *= NOISE_RAW
        raw = noise + self._background.astype(np.float32)
        groups: dict[int, list[int]] = {}
        for i, (force, comp) in enumerate(states):
            if force > 0.0:
                groups.setdefault(round(comp / _PATCH_GRID_MM), []).append(i)
        if groups:
            gain = np.array([f for f, _ in states], dtype=np.float64) ** GAMMA
            for key, idx in groups.items():
                resp = self._response(key * _PATCH_GRID_MM).astype(np.float32)
                raw[idx] += gain[idx, None, None].astype(np.float32) * resp
        raw[raw < THRESHOLD_RAW] = 0.0
        np.rint(raw, out=raw)
        return np.clip(raw, 0, 255, out=raw).astype(np.uint8)

    def tactile(self) -> np.ndarray:
        with self._lock:
            self._advance()
            return self.render_tactile([self._tactile_state()])[0]

    # -- for tests and the docs ---------------------------------------------------------------
    def snapshot(self) -> dict:
        """Internal state (forces, compressions) without advancing the clock."""
        with self._lock:
            return {
                "theta_deg": [f.theta_deg for f in self._fingers],
                "force_n": [f.force_n for f in self._fingers],
                "contact_deg": [f.contact_deg for f in self._fingers],
                "object_mm": [self._object_mm(f) for f in self._fingers],
                "poses_drawn": self.poses_drawn,
            }
