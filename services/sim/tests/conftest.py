"""Shared fixtures: one pybullet world per scene and one sandbox process for the session."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from triplebus.services.sim import Sandbox, SimWorld, load_scene


@pytest.fixture(scope="session")
def world() -> Iterator[SimWorld]:
    w = SimWorld(load_scene("observable"))
    yield w
    w.close()


@pytest.fixture(scope="session")
def partial_world() -> Iterator[SimWorld]:
    w = SimWorld(load_scene("partial"))
    yield w
    w.close()


@pytest.fixture(scope="session")
def sandbox() -> Iterator[Sandbox]:
    with Sandbox() as box:
        yield box
