"""Shared test fixtures. Tests never need hardware or network; ``../shared`` is optional."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def shared_path(*parts: str) -> Path:
    """A path under ../shared, or skip the test when it is not there (a user's clone)."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"{p} is not present (../shared is only in the project's own checkouts)")
    return p


@pytest.fixture
def lhf_dir() -> Path:
    return shared_path("datasets", "lstm-haptic-fusion")


@pytest.fixture
def iscan_fixture() -> Path:
    return shared_path("fixtures", "tekscan", "iscan_test.csv")


#: dynamixel-sdk's LATENCY_TIMER (ms) for the tests' bare-SDK calls to the virtual rig. The
#: SDK waits 2 x LATENCY_TIMER + 2 ms for a reply (34 ms by default, tuned for a USB adapter);
#: behind the virtual rig's pty answers a process that shares a busy machine's CPUs and may
#: be scheduled later than that. The SDK's own knob, as a user sets it for a slow adapter;
#: the driver does the same by itself on a pty (dynamixel.VIRTUAL_PACKET_TIMEOUT_MS).
SDK_LATENCY_TIMER_MS = 250


@pytest.fixture(autouse=True, scope="session")
def _sdk_timeouts_for_a_shared_machine():
    from dynamixel_sdk import port_handler

    old, port_handler.LATENCY_TIMER = port_handler.LATENCY_TIMER, SDK_LATENCY_TIMER_MS
    yield
    port_handler.LATENCY_TIMER = old


@pytest.fixture
def no_config(tmp_path, monkeypatch):
    """Run in an empty directory with no haptic.toml to be found (not $HAPTIC_CONFIG, not the
    user's config dir): the defaults, or an explicit --config, decide."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HAPTIC_CONFIG", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    return tmp_path


class StillPlant:
    """Fingers that hold still and a pad pressed in one patch: enough of the Plant protocol
    for the ADC board and the Tekscan bridge emulators in the test process."""

    def __init__(self, distal_deg: tuple[float, float] = (15.0, 40.0)) -> None:
        self.angles = distal_deg

    def distal_deg(self) -> tuple[float, float]:
        return self.angles

    def tactile(self) -> np.ndarray:
        img = np.zeros((28, 50), dtype=np.uint8)
        img[3:6, 4:9] = 90
        return img


@pytest.fixture
def still_plant() -> StillPlant:
    return StillPlant()
