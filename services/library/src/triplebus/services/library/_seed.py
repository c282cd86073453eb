"""The seed library shipped with the package (`seed.toml`): built-in APIs and demonstrations."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from typing import Any

from triplebus.policy.api import builtin_api_defs
from triplebus.policy.learned import used_apis
from triplebus.schemas import ApiDef, Demonstration

__all__ = ["SEED_FAMILIES", "Seed", "load_seed"]

SEED_FAMILIES = (
    "gripper",
    "gripper_relative",
    "object_relative",
    "pick_up",
    "place_next_to",
    "place_middle",
    "mug",
    "stack_block",
    "stack_mug",
    "combined",
    "mass",
    "cannot",
)
"""LDIP task families (docs/ARCHITECTURE.md, task files) the seed demonstrations are tagged with."""


@dataclass(frozen=True)
class Seed:
    """Parsed seed: built-in APIs, demonstrations and each demonstration's family."""

    apis: list[ApiDef]
    demos: list[Demonstration]
    families: dict[str, str]


def _read() -> dict[str, Any]:
    text = resources.files("triplebus.services.library").joinpath("seed.toml").read_text("utf-8")
    return tomllib.loads(text)


def load_seed() -> Seed:
    """Parse the packaged seed; each demonstration's `apis` is derived from its code.

    The built-in API *names* come from the seed file: LDIP's primitives only, so the
    encapsulated ones (`move_gripper_orientation`, ...) stay learnable by the Summary stage;
    their signatures and docs are the robot API's own (`triplebus.policy.api`).
    """
    raw = _read()
    table = {a.name: a for a in builtin_api_defs()}
    apis = [table[a["name"]] for a in raw["api"]]
    names = [a.name for a in apis]
    demos: list[Demonstration] = []
    families: dict[str, str] = {}
    for d in raw["demo"]:
        code = d["code"].strip("\n")
        demos.append(
            Demonstration(
                id=d["id"],
                task=d["task"],
                thought=d["thought"],
                code=code,
                apis=used_apis(code, names, ()),
                source="seed",
            )
        )
        families[d["id"]] = d["family"]
    return Seed(apis=apis, demos=demos, families=families)
