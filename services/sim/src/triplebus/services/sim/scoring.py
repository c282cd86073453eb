"""Scene-aware LDIP goal parsing; the metric itself is `triplebus.runtime.scoring`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from triplebus.runtime import scoring
from triplebus.schemas import Goal
from triplebus.services.sim._scene import SceneSpec

__all__ = ["parse_goal"]


def parse_goal(goal_pos: str | Mapping[str, Any], scene: SceneSpec | None = None) -> Goal:
    """`triplebus.runtime.scoring.parse_goal` with the scene's goal-key -> name table."""
    return scoring.parse_goal(goal_pos, scene.goal_key_to_name() if scene is not None else None)
