"""Fixtures shared by every test folder of the workspace."""

from __future__ import annotations

from pathlib import Path

import pytest

_REPO = Path(__file__).resolve().parent
LDIP_FIXTURE = _REPO / "tests" / "data" / "ldip_fixture.json"
"""20 LDIP-format tasks made by `triplebus bench generate` (the command: tests/data/README.md)."""


@pytest.fixture(scope="session")
def ldip_file() -> Path:
    """A small LDIP-format task file shipped in the repo (every family, every complexity level,
    every kind of implicit reference), read in place. Calibration against the published
    LDIP1_v1 file is `triplebus bench calibrate`, not a test (docs/DEVELOPING.md)."""
    return LDIP_FIXTURE
