"""The triangular PWM profile of the exploratory procedure."""

from __future__ import annotations

import numpy as np
import pytest

from haptic.acquisition.profile import EpProfile
from haptic.config import EpConfig, parse_config
from haptic.errors import UsageError


def test_defaults_follow_the_paper():
    p = EpProfile.from_config(EpConfig())
    assert p.pwm_at(0.0) == pytest.approx(0.05)
    assert p.pwm_at(p.approach_s + p.ramp_s) == pytest.approx(0.90)
    assert p.pwm_at(p.duration_s) == pytest.approx(0.05)
    assert p.ramp_s == 20.0


def test_triangle_shape_and_phases():
    p = EpProfile(pwm_min=0.1, pwm_max=0.5, approach_s=1.0, ramp_s=2.0, hold_s=1.0, control_hz=50.0)
    assert p.duration_s == 6.0
    assert p.steps == 301
    t, pwm = p.schedule()
    assert t[-1] == pytest.approx(6.0)
    assert pwm.max() == pytest.approx(0.5) and pwm.min() == pytest.approx(0.1)
    up = (t >= 1.0) & (t < 3.0)
    assert np.all(np.diff(pwm[up]) > 0)
    down = (t >= 4.0) & (t <= 6.0)
    assert np.all(np.diff(pwm[down]) < 0)
    assert p.pwm_at(2.0) == pytest.approx(0.3)
    assert p.pwm_at(5.0) == pytest.approx(0.3)
    assert [p.phase_at(x) for x in (0.5, 1.5, 3.5, 4.5, 7.0)] == [
        "approach",
        "up",
        "hold",
        "down",
        "done",
    ]
    assert p.squeeze_window_s == (1.0, 4.0)


def test_scaled_keeps_shape():
    p = EpProfile.from_config(parse_config("[ep]\nhold_s = 4.0\n").ep)
    q = p.scaled_to(2.0)
    assert q.duration_s == pytest.approx(2.0)
    assert q.ramp_s / q.hold_s == pytest.approx(p.ramp_s / p.hold_s)
    assert q.approach_s / q.ramp_s == pytest.approx(p.approach_s / p.ramp_s)
    for frac in (0.1, 0.33, 0.5, 0.9):
        assert q.pwm_at(frac * q.duration_s) == pytest.approx(p.pwm_at(frac * p.duration_s))
    with pytest.raises(UsageError):
        p.scaled_to(0.0)
