"""The built-in robot API as the solver prompt lists it, from the table in `triplebus.policy.api`.

`BUILTIN_APIS` are the primitives the simulator implements. `ENCAPSULATED_APIS` are the three
higher-level calls LDIP's original system shipped ready-made; in triplebus the Summary stage
is meant to learn such APIs, so they are not listed by default (the simulator still accepts
them, so a baseline may list them with `builtin_apis(include_encapsulated=True)`).
Signatures are written without the `pri.` prefix; prompts add it for built-ins.
"""

from __future__ import annotations

from triplebus.policy.api import ENCAPSULATED_API_NAMES, builtin_api_defs
from triplebus.schemas import ApiDef

__all__ = ["BUILTIN_APIS", "ENCAPSULATED_APIS", "builtin_apis"]

BUILTIN_APIS: tuple[ApiDef, ...] = tuple(builtin_api_defs(include_encapsulated=False))

ENCAPSULATED_APIS: tuple[ApiDef, ...] = tuple(
    a for a in builtin_api_defs() if a.name in ENCAPSULATED_API_NAMES
)


def builtin_apis(*, include_encapsulated: bool = False) -> list[ApiDef]:
    """The built-in APIs a prompt lists, optionally with LDIP's three encapsulated ones."""
    return [*BUILTIN_APIS, *(ENCAPSULATED_APIS if include_encapsulated else ())]
