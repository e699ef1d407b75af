"""The virtual rig in simulated time: one grasp in a fraction of the EP's wall time.

The same plant (:class:`~haptic.virtual.gripper.VirtualGripper`) as the byte-level rig, but
on a simulated clock and read directly, with each device's own measurement model applied
here as its emulator applies it: the servo's Present Position in pulses of 0.088 deg,
Present PWM in 1/885 and Present Load in 1/1000; the ADC board's counts through the
inverse of the rig's calibration, 1 count of noise, rounding and clipping to 12 bits; the
Tekscan frames as ``plant.tactile()`` gives them, at the bridge's frame rate. The control
loop follows the recorder's schedule (``t0 + k / control_hz``, PWM from ``EpProfile``),
the streams run from just before the EP to just after it, and the grasp is resampled by
:func:`haptic.signal.resample_streams` over the same squeeze window, so a generated grasp
has the schema, provenance fields and resampling of one from ``haptic collect --virtual``.

What it leaves out is the transport: no packets, no retries, no late control steps, no
faults. Those are the byte-level rig's to test.
"""

from __future__ import annotations

import datetime as _dt
import uuid as _uuid
from dataclasses import dataclass

import numpy as np

from .. import __version__
from ..acquisition.profile import EpProfile
from ..config import RigConfig, to_dict
from ..drivers.potentiometer import counts_to_deg, deg_to_counts
from ..grasp import Grasp, PotentiometerStream, PwmCommandStream, ServoStream, TactileStream
from ..signal import resample_streams
from .gripper import VirtualGripper
from .objects import ObjectSpec

#: the servo's and the ADC's units, from the XL430 e-manual and the board (as the emulators)
POSITION_DEG = 0.088
PWM_UNITS = 885
LOAD_UNITS = 1000
ADC_FULL_SCALE = (1 << 12) - 1
ADC_NOISE_COUNTS = 1.0
TEKSCAN_HZ = 100.0
#: the streams start this long before the EP's first step and stop this long after its end,
#: as the recorder starts them before t0 and drains them once more after the release
STREAM_LEAD_S = 0.05
STREAM_TAIL_S = 0.1
#: limp fingers open this long between grasps (the recorder's wait_open)
OPEN_S = 1.0


class SimClock:
    """A clock that only moves when told to: the plant reads it as ``time.monotonic``."""

    def __init__(self, t0: float = 0.0) -> None:
        self.t = float(t0)

    def __call__(self) -> float:
        return self.t


@dataclass(frozen=True)
class SimOptions:
    """What the simulated devices measure; the defaults are the virtual rig's devices."""

    tekscan_hz: float = TEKSCAN_HZ
    tactile: bool = True
    adc_noise_counts: float = ADC_NOISE_COUNTS
    #: the plant's integration step; the byte-level rig's is finer, the quasi-static
    #: equilibrium it settles to is the same
    substep_s: float = 0.004


class SimulatedRig:
    """One object in the virtual gripper, grasped again and again in simulated time.

    Grasps come in the order a ``collect --virtual`` session with the same seed gives them:
    the plant draws a new pose each time torque goes on after both fingers were limp.
    """

    def __init__(
        self,
        spec: ObjectSpec,
        cfg: RigConfig,
        profile: EpProfile,
        seed: int | None,
        options: SimOptions | None = None,
    ) -> None:
        options = options or SimOptions()
        self.cfg, self.profile, self.options = cfg, profile, options
        self.clock = SimClock(1000.0)
        s = cfg.servos
        self._zero = (float(s.left_zero_deg), float(s.right_zero_deg))
        self.plant = VirtualGripper(
            spec,
            seed=seed,
            clock=self.clock,
            servo_zero_deg=self._zero,
            substep_s=options.substep_s,
        )
        self._noise = np.random.default_rng(None if seed is None else [int(seed), 7])
        self._cal = (cfg.adc.left, cfg.adc.right)
        self._pot_seq = 0
        self._tac_seq = 0

    # -- the devices' measurement models ------------------------------------------------------
    def _servo(self, finger: int) -> tuple[float, float, float]:
        st = self.plant.servo_state(finger)
        pos = round(st.position_deg / POSITION_DEG) * POSITION_DEG - self._zero[finger]
        return (
            pos,
            round(st.pwm_frac * PWM_UNITS) / PWM_UNITS,
            round(st.load_frac * LOAD_UNITS) / LOAD_UNITS,
        )

    def _pots(self, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Counts and degrees of the ADC frames whose true distal angles are ``angles``."""
        counts = np.empty(angles.shape, dtype=np.uint16)
        deg = np.empty(angles.shape, dtype=np.float32)
        noise = self._noise.normal(0.0, self.options.adc_noise_counts, angles.shape)
        for ch, cal in enumerate(self._cal):
            c = np.rint(deg_to_counts(angles[:, ch], cal) + noise[:, ch])
            counts[:, ch] = np.clip(c, 0, ADC_FULL_SCALE)
            deg[:, ch] = counts_to_deg(counts[:, ch].astype(np.float64), cal)
        return counts, deg

    # -- one grasp ------------------------------------------------------------------------------
    def run_ep(self):
        """The raw streams of one EP, on the simulated clock; the EP's start time."""
        p, clock = self.profile, self.clock
        period = 1.0 / p.control_hz
        # limp and opening, as between two grasps of a session
        for f in (0, 1):
            self.plant.command(f, 0.0, False)
        clock.t += OPEN_S
        t0 = clock.t + STREAM_LEAD_S
        end = t0 + p.duration_s
        events = [(t0 + k * period, 0, k) for k in range(p.steps) if k * period <= p.duration_s]
        pot_period = 1.0 / self.cfg.adc.rate_hz
        n_pot = int((end + STREAM_TAIL_S - clock.t) / pot_period)
        events += [(clock.t + j * pot_period, 1, j) for j in range(n_pot)]
        if self.options.tactile:
            tac_period = 1.0 / self.options.tekscan_hz
            n_tac = int((end + STREAM_TAIL_S - clock.t) / tac_period)
            events += [(clock.t + j * tac_period, 2, j) for j in range(n_tac)]
        events.sort()
        cmd_t, cmd_p, srv_t, srv = [], [], [], []
        pot_t, pot_a, tac_t, tac_s = [], [], [], []
        torque_off = False
        for t, kind, _ in events:
            clock.t = t
            if kind == 0:
                pwm = p.pwm_at(t - t0)
                for f in (0, 1):
                    self.plant.command(f, pwm, True)
                cmd_t.append(t)
                cmd_p.append(pwm)
                srv_t.append(t)
                srv.append((self._servo(0), self._servo(1)))
            else:
                if not torque_off and t > end:
                    for f in (0, 1):  # the EP is over: torque off, the streams run on
                        self.plant.command(f, 0.0, False)
                    torque_off = True
                if kind == 1:
                    pot_t.append(t)
                    pot_a.append(self.plant.distal_deg())
                else:
                    tac_t.append(t)
                    tac_s.append(self.plant.tactile_state())
        for f in (0, 1):
            self.plant.command(f, 0.0, False)
        srv_a = np.asarray(srv, dtype=np.float32)  # (n, finger, field)
        n, m, k = len(srv_t), len(pot_t), len(tac_t)
        pot_c, pot_d = self._pots(np.asarray(pot_a, dtype=np.float64).reshape(m, 2))
        commands = PwmCommandStream(
            t_s=np.asarray(cmd_t, dtype=np.float64),
            pwm_frac=np.repeat(np.asarray(cmd_p, dtype=np.float32)[:, None], 2, axis=1),
        )
        servos = ServoStream(
            t_s=np.asarray(srv_t, dtype=np.float64),
            seq=np.arange(n, dtype=np.int64),
            position_deg=srv_a[:, :, 0].copy(),
            pwm_frac=srv_a[:, :, 1].copy(),
            load_frac=srv_a[:, :, 2].copy(),
        )
        t_pot = np.asarray(pot_t, dtype=np.float64)
        pots = PotentiometerStream(
            t_s=t_pot,
            t_device_us=np.round((t_pot - t_pot[0]) * 1e6).astype(np.int64),
            seq=np.arange(self._pot_seq, self._pot_seq + m, dtype=np.int64),
            counts=pot_c,
            angle_deg=pot_d,
        )
        self._pot_seq += m
        tac = None
        if k:
            t_tac = np.asarray(tac_t, dtype=np.float64)
            tac = TactileStream(
                t_s=t_tac,
                t_device_s=t_tac - t_tac[0],
                seq=np.arange(self._tac_seq, self._tac_seq + k, dtype=np.int64),
                frames=self.plant.render_tactile(tac_s),
            )
            self._tac_seq += k
        stats = {"control_steps": n, "servo_samples": n, "potentiometer_samples": m}
        stats.update(tactile_frames=k, late_steps=0, simulated_time=True)
        return (commands, servos, pots, tac), t0, stats

    def grasp(self, label: str, notes: dict) -> Grasp:
        """One grasp, resampled and labelled as ``haptic collect`` labels it."""
        started = _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")
        (commands, servos, pots, tac), t0, stats = self.run_ep()
        ws, we = self.profile.squeeze_window_s
        res = resample_streams(
            servos=servos,
            potentiometers=pots,
            tactile=tac,
            commands=commands,
            kinesthetic_steps=self.cfg.ep.kinesthetic_steps,
            tactile_steps=self.cfg.ep.tactile_steps,
            window=(t0 + ws, t0 + we),
        )
        res.params["window_from_ep_start_s"] = [ws, we]
        ep = self.profile.to_dict()
        ep["achieved"] = stats
        return Grasp(
            label=label,
            uuid=str(_uuid.uuid4()),
            source="virtual",
            started_utc=started.replace("+00:00", "Z"),
            kinesthetic=res.kinesthetic,
            tactile=res.tactile,
            commands=commands,
            servos=servos,
            potentiometers=pots,
            tactile_raw=tac,
            rig=to_dict(self.cfg),
            ep=ep,
            resample=res.params,
            software_version=__version__,
            notes=dict(notes),
        )
