"""Fixtures of the perception tests: real frames from the sim's pybullet camera (rendered once
per session at small resolutions) and the ground truth behind them."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest


def sim_world_type() -> Any:
    """The sim's `SimWorld` and `load_scene`."""
    from triplebus.services.sim._scene import load_scene
    from triplebus.services.sim._world import SimWorld

    return SimWorld, load_scene


@pytest.fixture(scope="session")
def observable_world() -> Iterator[Any]:
    """A DIRECT-mode pybullet world of the observable scene (closed after the session)."""
    SimWorld, load_scene = sim_world_type()
    world = SimWorld(load_scene("observable"))
    yield world
    world.close()


@pytest.fixture(scope="session")
def partial_world() -> Iterator[Any]:
    """A DIRECT-mode pybullet world of the partially observable scene."""
    SimWorld, load_scene = sim_world_type()
    world = SimWorld(load_scene("partial"))
    yield world
    world.close()
