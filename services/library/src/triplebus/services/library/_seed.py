"""The seed library shipped with the package (`seed.toml`): built-in APIs and demonstrations."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from typing import Any

from triplebus.schemas import ApiDef, Demonstration
from triplebus.services.library._check import used_apis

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
"""LDIP task families (LDIP.md) the seed demonstrations are tagged with."""


@dataclass(frozen=True)
class Seed:
    """Parsed seed: built-in APIs, demonstrations and each demonstration's family."""

    apis: list[ApiDef]
    demos: list[Demonstration]
    families: dict[str, str]


def _read() -> dict[str, Any]:
    text = resources.files("triplebus.services.library").joinpath("seed.toml").read_text("utf-8")
    return tomllib.loads(text)


def _runtime_docs() -> dict[str, ApiDef]:
    """The solver prompt's API docs (`triplebus.runtime.llm._api_docs`), when importable.

    Using them keeps the library's API table word for word what the prompts describe; the
    seed file's own docs are the fallback for a runtime without them.
    """
    try:
        from triplebus.runtime.llm import _api_docs
    except ImportError:
        return {}
    return {a.name: a for a in (*_api_docs.BUILTIN_APIS, *_api_docs.ENCAPSULATED_APIS)}


def load_seed() -> Seed:
    """Parse the packaged seed; each demonstration's `apis` is derived from its code.

    The built-in API *names* come from the seed file: LDIP's primitives only, so the
    encapsulated ones (`move_gripper_orientation`, ...) stay learnable by the Summary stage;
    signatures and docs come from the runtime's prompt docs where those define the name.
    """
    raw = _read()
    docs = _runtime_docs()
    apis = []
    for a in raw["api"]:
        ref = docs.get(a["name"])
        signature, doc = (ref.signature, ref.doc) if ref else (a["signature"], a["doc"])
        apis.append(ApiDef(name=a["name"], signature=signature, doc=doc, builtin=True))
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
