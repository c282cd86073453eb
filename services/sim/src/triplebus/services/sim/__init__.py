"""triplebus simulator service: pybullet LDIP scenes, the `pri` robot API, a sandboxed
executor, LDIP scoring and re-grounding, and the bus worker `triplebus-sim`.

Public API (pybullet-backed names load lazily, so importing the package for scoring, the
executor's parent side or the CLI does not load pybullet):

- scenes: `load_scene`, `scene_names`, `SceneSpec`, `ObjectSpec`
- simulation: `SimWorld` (one pybullet client), `RobotAPI` (the `pri` object),
  `render_rgbd`, `camera_info`, `ground_truth_objects`, `ground_truth_observation`
- execution: `Sandbox`, `SandboxPool`, `Outcome`, `preflight`, `builtin_api_defs`
- scoring: `triplebus.policy.scoring` (a scene's goal keys: `SceneSpec.goal_key_to_name`);
  families: `triplebus.services.sim.families`;
  re-grounding: `triplebus.services.sim.reground`
- the bus worker: `SimHandler`, `main`
"""

from __future__ import annotations

import importlib
import typing

from triplebus.policy.api import API_DOCS, BUILTIN_API_NAMES, builtin_api_defs
from triplebus.services.sim._errors import (
    ApiUsageError,
    SandboxError,
    SimError,
    UnknownObjectError,
    UnknownSceneError,
    UnreachableError,
)
from triplebus.services.sim._executor import Outcome, Sandbox, SandboxPool, preflight
from triplebus.services.sim._scene import ObjectSpec, SceneSpec, load_scene, scene_names

__all__ = [
    "API_DOCS",
    "BUILTIN_API_NAMES",
    "ApiUsageError",
    "ObjectSpec",
    "Outcome",
    "RobotAPI",
    "Sandbox",
    "SandboxError",
    "SandboxPool",
    "SceneSpec",
    "SimError",
    "SimHandler",
    "SimWorld",
    "UnknownObjectError",
    "UnknownSceneError",
    "UnreachableError",
    "builtin_api_defs",
    "camera_info",
    "ground_truth_objects",
    "ground_truth_observation",
    "load_scene",
    "main",
    "preflight",
    "render_rgbd",
    "scene_names",
]

_LAZY = {
    "SimWorld": "triplebus.services.sim._world",
    "camera_info": "triplebus.services.sim._world",
    "RobotAPI": "triplebus.services.sim._api",
    "ground_truth_objects": "triplebus.services.sim._observe",
    "ground_truth_observation": "triplebus.services.sim._observe",
    "render_rgbd": "triplebus.services.sim._render",
    "SimHandler": "triplebus.services.sim._handler",
    "main": "triplebus.services.sim._handler",
}


def __getattr__(name: str) -> typing.Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
