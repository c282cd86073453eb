"""Scene descriptions as data: one JSON file per scene under `scenes/` (no pybullet here)."""

from __future__ import annotations

import json
import math
import random
from dataclasses import dataclass, replace
from functools import cache
from importlib import resources
from typing import Any, Literal

from triplebus.services.sim._errors import UnknownObjectError, UnknownSceneError

__all__ = ["ObjectSpec", "SceneSpec", "load_scene", "scene_names"]

Kind = Literal["block", "mug"]


@dataclass(frozen=True, slots=True)
class ObjectSpec:
    """One object of a scene. `position` is the world position of its centre (mugs: base)."""

    name: str
    kind: Kind
    aliases: tuple[str, ...]
    goal_key: str
    color: str
    rgba: tuple[float, float, float, float]
    shape: str
    visual: str
    position: tuple[float, float, float]
    yaw: float
    size: tuple[float, float, float]
    mass: float
    fixed: bool


@dataclass(frozen=True, slots=True)
class SceneSpec:
    """A whole scene: table, robot base, home pose and objects."""

    name: str
    description: str
    table_top_z: float
    robot_base: tuple[float, float, float]
    home_flange: tuple[float, float, float]
    objects: tuple[ObjectSpec, ...]

    @property
    def names(self) -> list[str]:
        """Canonical object names, in file order."""
        return [o.name for o in self.objects]

    @property
    def blocks(self) -> list[ObjectSpec]:
        return [o for o in self.objects if o.kind == "block"]

    def all_names(self) -> list[str]:
        """Canonical names and aliases: everything an API accepts as an object name."""
        return [n for o in self.objects for n in (o.name, *o.aliases)]

    def resolve(self, name: object) -> ObjectSpec:
        """The object called `name` (canonical name or alias); `UnknownObjectError` otherwise."""
        if isinstance(name, str):
            for o in self.objects:
                if name == o.name or name in o.aliases:
                    return o
        raise UnknownObjectError(name, self.all_names())

    def goal_key_to_name(self) -> dict[str, str]:
        """Map LDIP goal keys (`red_goal`, `block1_goal`) to canonical object names."""
        return {o.goal_key: o.name for o in self.objects if o.goal_key}

    def randomized(self, seed: int) -> SceneSpec:
        """The same objects at a random, collision-free layout on the reachable table area.

        Deterministic in `seed`; blocks keep their height, yaws are uniform in ±60°.
        """
        rng = random.Random(seed)
        placed: list[tuple[float, float]] = []
        objects = []
        for o in self.objects:
            clearance = 0.12 if o.kind == "mug" else 0.09
            for _ in range(1000):
                x, y = rng.uniform(0.36, 0.72), rng.uniform(-0.28, 0.28)
                if all(math.hypot(x - px, y - py) >= clearance for px, py in placed):
                    break
            else:  # pragma: no cover - the area is far larger than six objects need
                raise RuntimeError("could not place objects without overlap")
            placed.append((x, y))
            yaw = math.radians(rng.uniform(-60.0, 60.0))
            objects.append(replace(o, position=(x, y, o.position[2]), yaw=yaw))
        return replace(self, objects=tuple(objects))


def _object(raw: dict[str, Any]) -> ObjectSpec:
    return ObjectSpec(
        name=raw["name"],
        kind=raw["kind"],
        aliases=tuple(raw.get("aliases", ())),
        goal_key=raw.get("goal_key", ""),
        color=raw["color"],
        rgba=tuple(raw["rgba"]),
        shape=raw["shape"],
        visual=raw["visual"],
        position=tuple(raw["position"]),
        yaw=math.radians(raw["yaw_deg"]),
        size=tuple(raw["size"]),
        mass=float(raw["mass"]),
        fixed=bool(raw["fixed"]),
    )


def scene_names() -> list[str]:
    """Names of the scenes shipped with the package."""
    folder = resources.files("triplebus.services.sim") / "scenes"
    return sorted(
        p.name.removesuffix(".json") for p in folder.iterdir() if p.name.endswith(".json")
    )


@cache
def load_scene(name: str) -> SceneSpec:
    """Load the scene file `scenes/<name>.json` shipped with the package."""
    if name not in scene_names():
        raise UnknownSceneError(name, scene_names())
    text = (resources.files("triplebus.services.sim") / "scenes" / f"{name}.json").read_text()
    raw = json.loads(text)
    return SceneSpec(
        name=raw["name"],
        description=raw.get("description", ""),
        table_top_z=float(raw["table_top_z"]),
        robot_base=tuple(raw["robot_base"]),
        home_flange=tuple(raw["home_flange"]),
        objects=tuple(_object(o) for o in raw["objects"]),
    )
