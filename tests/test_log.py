"""Logging is off by default and one switch turns it on: retries and reconnects leave a trace."""

from __future__ import annotations

import logging

import pytest

from haptic import log as hlog
from haptic.errors import UsageError


def test_levels_from_the_flag_and_the_environment():
    assert hlog.level_from(0, env="") is None
    assert hlog.level_from(1, env="") == logging.INFO
    assert hlog.level_from(2, env="") == logging.DEBUG
    assert hlog.level_from(0, env="DEBUG") == logging.DEBUG
    assert hlog.level_from(1, env="debug") == logging.INFO  # the flag wins
    with pytest.raises(UsageError, match="HAPTIC_LOG='loud' is not a log level"):
        hlog.level_from(0, env="loud")


def test_servo_retries_are_logged(caplog):
    from haptic.drivers.dynamixel import ServoBus
    from haptic.virtual.rig import VirtualRig

    caplog.set_level(logging.INFO, logger="haptic")
    with VirtualRig(plant="simple", faults=["servos.drop_reply=0.1"], seed=1) as rig:
        cfg = rig.config().servos
        with ServoBus(cfg.port, baudrate=cfg.baudrate, ids=cfg.ids, retries=10) as bus:
            for _ in range(40):
                bus.read_sample()
        # after close: its torque-off writes may retry too, and log it
        retries = bus.stats.retries
    assert retries > 0
    logged = [
        r
        for r in caplog.records
        if r.name == "haptic.drivers.dynamixel" and "retry" in r.getMessage()
    ]
    assert len(logged) == retries
    assert cfg.port in logged[0].getMessage()
