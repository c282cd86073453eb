"""Golden final states: digests of the final world state of every LDIP1_v1 reference program,
recorded before the isolated policy process existed (`golden/ldip1_v1_final_states.json`), so
that any change to how programs run can be checked to leave the physics bit for bit as it was.
"""

from __future__ import annotations

import hashlib
import json
from importlib import resources
from pathlib import Path

import msgspec
from triplebus.schemas import WorldState

__all__ = ["golden_digests", "state_digest"]


def state_digest(state: WorldState | None) -> str:
    """First 12 hex digits of the sha256 of a state's msgspec JSON (exact floats)."""
    if state is None:
        return ""
    return hashlib.sha256(msgspec.json.encode(state)).hexdigest()[:12]


def golden_digests(task_file: Path) -> dict[int, str] | None:
    """The recorded final-state digests for this task file, or None if none were recorded."""
    text = (
        resources.files("triplebus.services.sim")
        .joinpath("golden/ldip1_v1_final_states.json")
        .read_text(encoding="utf-8")
    )
    golden = json.loads(text)
    if hashlib.sha256(task_file.read_bytes()).hexdigest() != golden["task_file_sha256"]:
        return None
    return {int(k): v for k, v in golden["digests"].items()}
