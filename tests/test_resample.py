"""Resampling of raw streams onto the EP window (haptic.signal, re-exported by haptic.acquisition.resample)."""

from __future__ import annotations

import numpy as np
import pytest

from haptic.acquisition.resample import resample_grasp, resample_streams, squeeze_window
from haptic.errors import AcquisitionError
from haptic.grasp import Grasp, PotentiometerStream, PwmCommandStream, ServoStream, TactileStream


def _commands(t0=100.0, approach=0.5, ramp=2.0, hold=0.5, hz=100.0, lo=0.05, hi=0.9):
    t = t0 + np.arange(0, approach + 2 * ramp + hold, 1 / hz)
    rel = t - t0
    p = np.where(
        rel < approach,
        lo,
        np.where(
            rel < approach + ramp,
            lo + (hi - lo) * (rel - approach) / ramp,
            np.where(
                rel < approach + ramp + hold,
                hi,
                hi - (hi - lo) * (rel - approach - ramp - hold) / ramp,
            ),
        ),
    )
    p = np.clip(p, lo, hi)
    return PwmCommandStream(t_s=t, pwm_frac=np.stack([p, p], 1).astype(np.float32))


def _streams(cmd, rng, *, pot_jitter_s=0.0):
    t = cmd.t_s
    n = t.size
    ang = np.linspace(10, 70, n)
    servos = ServoStream(
        t_s=t.copy(),
        seq=np.arange(n),
        position_deg=np.stack([ang, ang + 1], 1).astype(np.float32),
        pwm_frac=cmd.pwm_frac.copy(),
        load_frac=np.zeros((n, 2), np.float32),
    )
    tp = np.arange(t[0], t[-1], 1 / 200.0)
    dev_us = ((tp - tp[0]) * 1e6).astype(np.int64) + 123456
    host = tp + 0.001 + (rng.uniform(0, pot_jitter_s, tp.size) if pot_jitter_s else 0.0)
    pa = 2.0 * (tp - t[0])  # deg, linear in true sample time
    pots = PotentiometerStream(
        t_s=host,
        t_device_us=dev_us,
        seq=np.arange(tp.size),
        counts=np.zeros((tp.size, 2), np.uint16),
        angle_deg=np.stack([pa, pa + 5], 1).astype(np.float32),
    )
    tf = np.arange(t[0], t[-1], 1 / 30.0)
    frames = np.zeros((tf.size, 28, 50), np.uint8)
    frames[:, 10, 20] = np.linspace(0, 200, tf.size).astype(np.uint8)
    tac = TactileStream(
        t_s=tf + 0.002, t_device_s=tf - tf[0], seq=np.arange(tf.size), frames=frames
    )
    return servos, pots, tac


def test_squeeze_window_is_ramp_up_and_hold():
    cmd = _commands(approach=0.5, ramp=2.0, hold=0.5)
    ws, we = squeeze_window(cmd)
    assert ws - 100.0 == pytest.approx(0.5, abs=0.011)
    assert we - 100.0 == pytest.approx(3.0, abs=0.011)


def test_shapes_and_values():
    rng = np.random.default_rng(0)
    cmd = _commands()
    servos, pots, tac = _streams(cmd, rng)
    r = resample_streams(servos=servos, potentiometers=pots, tactile=tac, commands=cmd)
    assert r.kinesthetic.shape == (41, 4) and r.kinesthetic.dtype == np.float32
    assert r.tactile.shape == (21, 28, 50) and r.tactile.dtype == np.float32
    ws, we = r.params["window_start_s"], r.params["window_end_s"]
    grid = np.linspace(ws, we, 41)
    # the servo angle is linear in host time: interpolation reproduces it
    expect = np.interp(grid, servos.t_s, servos.position_deg[:, 0].astype(np.float64))
    np.testing.assert_allclose(r.kinesthetic[:, 2], expect, atol=1e-3)
    # potentiometers: the device-clock fit undoes the constant 1 ms delivery latency
    np.testing.assert_allclose(r.kinesthetic[:, 0], 2.0 * (grid - cmd.t_s[0]), atol=0.01)
    assert r.params["potentiometer_clock"] == "device_fit"
    # tactile grows monotonically at the loaded sensel, other sensels stay zero
    col = r.tactile[:, 10, 20]
    assert np.all(np.diff(col) >= 0) and col[-1] > col[0]
    assert r.tactile[:, 0, 0].max() == 0
    import json

    json.dumps(r.params)


def test_device_clock_removes_delivery_jitter():
    rng = np.random.default_rng(1)
    cmd = _commands()
    servos, pots, tac = _streams(cmd, rng, pot_jitter_s=0.008)
    r = resample_streams(servos=servos, potentiometers=pots, tactile=None, commands=cmd)
    grid = np.linspace(r.params["window_start_s"], r.params["window_end_s"], 41)
    err_fit = np.abs(r.kinesthetic[:, 0] - 2.0 * (grid - cmd.t_s[0])).max()
    naive = np.interp(grid, pots.t_s, pots.angle_deg[:, 0].astype(np.float64))
    err_host = np.abs(naive - 2.0 * (grid - cmd.t_s[0])).max()
    assert err_fit < err_host
    assert r.tactile is None


def test_missing_modalities_are_none():
    rng = np.random.default_rng(2)
    cmd = _commands()
    servos, pots, tac = _streams(cmd, rng)
    r = resample_streams(servos=servos, potentiometers=None, tactile=tac, commands=cmd)
    assert r.kinesthetic is None and r.tactile is not None


def test_stream_that_stops_early_is_an_error():
    rng = np.random.default_rng(3)
    cmd = _commands()
    servos, pots, tac = _streams(cmd, rng)
    keep = pots.t_s < cmd.t_s[0] + 1.5  # stopped in the middle of the ramp
    short = PotentiometerStream(
        pots.t_s[keep],
        pots.t_device_us[keep],
        pots.seq[keep],
        pots.counts[keep],
        pots.angle_deg[keep],
    )
    with pytest.raises(AcquisitionError, match="potentiometer"):
        resample_streams(servos=servos, potentiometers=short, tactile=tac, commands=cmd)


def test_no_window_without_commands():
    with pytest.raises(AcquisitionError, match="window"):
        resample_streams(servos=None, potentiometers=None, tactile=None, commands=None)


def test_resample_grasp_reproduces_stored_arrays():
    rng = np.random.default_rng(4)
    cmd = _commands()
    servos, pots, tac = _streams(cmd, rng, pot_jitter_s=0.003)
    r = resample_streams(
        servos=servos, potentiometers=pots, tactile=tac, commands=cmd, kinesthetic_steps=11
    )
    g = Grasp(
        label="x",
        uuid="u",
        source="virtual",
        started_utc="2026-01-01T00:00:00Z",
        kinesthetic=r.kinesthetic,
        tactile=r.tactile,
        commands=cmd,
        servos=servos,
        potentiometers=pots,
        tactile_raw=tac,
        resample=r.params,
    )
    again = resample_grasp(g)
    assert again.kinesthetic.shape == (11, 4)
    np.testing.assert_array_equal(again.kinesthetic, r.kinesthetic)
    np.testing.assert_array_equal(again.tactile, r.tactile)
    assert again.params == r.params
