"""JSON Schema export of wire types (used by the recorder for MCAP `jsonschema` channels)."""

from __future__ import annotations

import functools
from typing import Any

import msgspec
from triplebus.schemas import _messages as m

__all__ = ["all_message_types", "json_schema", "schema_name"]


def all_message_types() -> list[type[m.Message]]:
    """Every concrete wire message type."""
    out: list[type[m.Message]] = []
    stack: list[type[m.Message]] = [m.Message]
    while stack:
        cls = stack.pop()
        for sub in cls.__subclasses__():
            out.append(sub)
            stack.append(sub)
    return sorted(out, key=lambda c: c.__name__)


def schema_name(tp: Any) -> str:
    """A stable name for a (union) type: ``triplebus.A`` or ``triplebus.A|B``."""
    args = getattr(tp, "__args__", None)
    names = [a.__name__ for a in args] if args else [tp.__name__]
    return "triplebus." + "|".join(names)


@functools.cache
def json_schema(tp: Any) -> dict[str, Any]:
    """JSON Schema (draft 2020-12, internal `$defs` refs) of a message type or union."""
    schema = msgspec.json.schema(tp)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema.setdefault("title", schema_name(tp))
    return schema
