"""Fixtures shared by every test folder of the workspace."""

from __future__ import annotations

from pathlib import Path

import pytest

_REPO = Path(__file__).resolve().parent
_LDIP = _REPO.parent / "shared" / "ldip" / "LDIP1_v1.json"


@pytest.fixture(scope="session")
def ldip_file() -> Path:
    """The published LDIP1_v1 task file (read in place, never copied into the repo)."""
    if not _LDIP.is_file():
        pytest.skip(f"LDIP task file not found at {_LDIP}: ../shared is absent in this clone")
    return _LDIP
