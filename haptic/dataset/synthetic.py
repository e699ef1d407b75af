"""Plausible synthetic grasps with raw streams, for tests and benchmarks of the dataset layer.

The resampled arrays are derived from the raw streams by the acquisition layer's own
resampler, so a synthetic grasp passes the "resampled follows from raw" check.
"""

from __future__ import annotations

import uuid as uuidlib
from datetime import UTC, datetime

import numpy as np

from ..grasp import (
    TACTILE_COLS,
    TACTILE_ROWS,
    Grasp,
    PotentiometerStream,
    PwmCommandStream,
    ServoStream,
    TactileStream,
)


def synthetic_grasp(
    label: str = "sponge_tube",
    *,
    seed: int = 0,
    ep_s: float = 2.0,
    control_hz: float = 100.0,
    tactile_hz: float = 50.0,
    with_tactile: bool = True,
    with_raw: bool = True,
) -> Grasp:
    rng = np.random.default_rng(seed)
    t0 = 1000.0 + seed
    n = int(ep_s * control_hz) + 1
    t = t0 + np.arange(n) / control_hz
    ramp = np.clip(np.arange(n) / (n // 2), 0, None)
    level = np.where(ramp <= 1, 0.05 + 0.85 * ramp, 0.9 - 0.85 * (ramp - 1)).astype(np.float32)
    commands = PwmCommandStream(t_s=t.copy(), pwm_frac=np.stack([level, level], 1))
    close = np.minimum(ramp, 1.0)
    softness = 20 + 10 * rng.random()
    act = np.stack([40 + softness * close, 42 + softness * close], 1) + rng.normal(0, 0.1, (n, 2))
    servos = ServoStream(
        t_s=t + 0.001,
        seq=np.arange(n, dtype=np.int64),
        position_deg=act.astype(np.float32),
        pwm_frac=commands.pwm_frac.copy(),
        load_frac=(0.5 * close[:, None] * np.ones((1, 2))).astype(np.float32),
    )
    t_dev_us = (np.arange(n) * (1e6 / control_hz)).astype(np.int64)
    distal = np.stack([20 + 0.8 * softness * close, 21 + 0.8 * softness * close], 1)
    counts = (512 + distal / 90 * 3072).astype(np.uint16)
    pots = PotentiometerStream(
        t_s=t + 0.002,
        t_device_us=t_dev_us,
        seq=np.arange(n, dtype=np.int64),
        counts=counts,
        angle_deg=distal.astype(np.float32),
    )
    tac = None
    if with_tactile:
        m = int(ep_s * tactile_hz) + 1
        tt = t0 + np.arange(m) / tactile_hz
        rr, cc = np.mgrid[0:TACTILE_ROWS, 0:TACTILE_COLS]
        r0, c0 = 14 + rng.normal(0, 1), 25 + rng.normal(0, 2)
        patch = np.exp(-(((rr - r0) / 5) ** 2 + ((cc - c0) / 12) ** 2))
        amp = 200 * np.minimum(np.clip(np.arange(m) / (m // 2), 0, None), 1.0)
        frames = np.clip(
            amp[:, None, None] * patch[None] + rng.normal(0, 1, (m, TACTILE_ROWS, TACTILE_COLS)),
            0,
            255,
        ).astype(np.uint8)
        tac = TactileStream(
            t_s=tt + 0.003, t_device_s=tt - t0, seq=np.arange(m, dtype=np.int64), frames=frames
        )
    from ..signal import resample_streams

    res = resample_streams(servos=servos, potentiometers=pots, tactile=tac, commands=commands)
    g = Grasp(
        label=label,
        uuid=str(uuidlib.UUID(bytes=rng.bytes(16), version=4)),
        source="virtual",
        started_utc=datetime(2026, 1, 1, tzinfo=UTC).isoformat(),
        session_id="synthetic",
        operator="test",
        kinesthetic=res.kinesthetic,
        tactile=res.tactile,
        commands=commands,
        servos=servos,
        potentiometers=pots,
        tactile_raw=tac,
        rig={"name": "synthetic"},
        ep={"pwm_min": 0.05, "pwm_max": 0.9, "ramp_s": ep_s / 2},
        resample=res.params,
        software_version="test",
    )
    if not with_raw:
        g.commands = g.servos = g.potentiometers = g.tactile_raw = None
    return g
