"""Shared test fixtures. Tests never need hardware or network; ``../shared`` is optional."""

from __future__ import annotations

from pathlib import Path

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
