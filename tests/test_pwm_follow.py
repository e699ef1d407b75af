"""``validate``'s ep.pwm_mismatch: a grasp whose servos did not drive the commanded PWM over
the squeeze is an error, from the raw streams alone (a file of any recorder version)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from haptic.dataset.pwm_follow import PWM_FOLLOW_MAX_S, pwm_disagreements
from haptic.dataset.store import DatasetStore
from haptic.dataset.synthetic import synthetic_grasp
from haptic.dataset.validate import validate


def _grasp():
    return synthetic_grasp("sponge", seed=3, ep_s=4.0)  # 100 Hz; squeeze 0..2 s of the EP


def _present_zero(g, finger: int, from_s: float, to_s: float):
    """The servo read Present PWM 0 (torque off) from ``from_s`` to ``to_s`` of the EP."""
    t = g.servos.t_s - g.servos.t_s[0]
    pwm = g.servos.pwm_frac.copy()
    pwm[(t >= from_s) & (t < to_s), finger] = 0.0
    return dataclasses.replace(g, servos=dataclasses.replace(g.servos, pwm_frac=pwm))


def _mismatches(tmp_path, g) -> list:
    d = tmp_path / "d"
    DatasetStore(d).write(g)
    report = validate(str(d))
    return [f for f in report.findings if f.code == "ep.pwm_mismatch"]


def test_torque_off_for_part_of_the_squeeze_is_an_error(tmp_path):
    g = _present_zero(_grasp(), 0, 1.0, 1.8)
    found = _mismatches(tmp_path, g)
    assert len(found) == 1 and found[0].severity == "error"
    assert "the left servo" in found[0].message and "Present PWM 0 %" in found[0].message
    (d,) = pwm_disagreements(g)
    assert d.finger == "left" and d.off_s == pytest.approx(0.8, abs=0.02)


def test_a_servo_that_follows_passes(tmp_path):
    assert _mismatches(tmp_path, _grasp()) == []


def test_a_readback_one_step_behind_on_a_steep_ramp_passes():
    g = _grasp()
    # a command swinging 0.05 <-> 0.90 every 5 steps: 0.17 per 10 ms step, the whole EP
    k = np.arange(len(g.commands.t_s))
    tri = np.abs((k % 10) - 5) / 5.0
    steep = np.repeat((0.05 + 0.85 * tri)[:, None], 2, axis=1).astype(np.float32)
    g = dataclasses.replace(
        g,
        commands=dataclasses.replace(g.commands, pwm_frac=steep),
        resample={**g.resample, "window_start_s": g.commands.t_s[0], "window_end_s": 1e9},
    )
    lagged = np.vstack([steep[:1], steep[:-1]])  # each read shows the goal of the step before
    g = dataclasses.replace(g, servos=dataclasses.replace(g.servos, pwm_frac=lagged))
    assert pwm_disagreements(g) == []


def test_off_for_less_than_the_bound_passes_and_outside_the_squeeze_too():
    short = _present_zero(_grasp(), 1, 1.0, 1.0 + PWM_FOLLOW_MAX_S / 2)
    assert pwm_disagreements(short) == []
    release = _present_zero(_grasp(), 1, 2.5, 3.9)  # the release is not the squeeze
    assert pwm_disagreements(release) == []


def test_no_raw_streams_nothing_to_judge():
    assert pwm_disagreements(synthetic_grasp("sponge", seed=3, with_raw=False)) == []
