"""Errors of the library service.

TriplebusError (triplebus.runtime.errors)
└── LibraryError               anything the library refuses or cannot do
    ├── BadRequest             a request is malformed (empty query, k < 0, nothing to append)
    ├── UnknownDemo            a demonstration id that is not in the library
    ├── DuplicateDemo          a demonstration id that is already taken
    ├── ApiRejected            an API failed the static check (fields: name, problems)
    ├── DemoRejected           a demonstration's code failed the static check
    ├── StoreError             the SQLite file is unreadable, of another schema, or locked
    └── EmbedderUnavailable    sentence-transformers or the bundled model is missing
"""

from __future__ import annotations

from triplebus.runtime.errors import TriplebusError

__all__ = [
    "ApiRejected",
    "BadRequest",
    "DemoRejected",
    "DuplicateDemo",
    "EmbedderUnavailable",
    "LibraryError",
    "StoreError",
    "UnknownDemo",
]


class LibraryError(TriplebusError):
    """Base of the library's errors."""


class BadRequest(LibraryError):
    """A request to the library is malformed; the message says which field and why."""


class UnknownDemo(LibraryError):
    """A demonstration id is not in the library."""

    def __init__(self, demo_id: str, known: int) -> None:
        super().__init__(
            f"no demonstration with id {demo_id!r} (the library holds {known}); "
            "list them with `triplebus library list`"
        )
        self.demo_id = demo_id


class DuplicateDemo(LibraryError):
    """A demonstration id is already taken by a different demonstration."""

    def __init__(self, demo_id: str) -> None:
        super().__init__(
            f"a different demonstration with id {demo_id!r} is already in the library; "
            "send an empty id to have one assigned, or pick another"
        )
        self.demo_id = demo_id


class ApiRejected(LibraryError):
    """An API was refused by the static check; `problems` lists every reason."""

    def __init__(self, name: str, problems: list[str]) -> None:
        super().__init__(
            f"API {name!r} refused: " + "; ".join(problems) + ". "
            "A learned API must be one `def <name>(...)` that calls only existing APIs "
            "(built-ins as `pri.<api>`, learned ones as `<api>` or `pri.<api>`)"
        )
        self.name = name
        self.problems = problems


class DemoRejected(LibraryError):
    """A demonstration was refused by the static check; `problems` lists every reason."""

    def __init__(self, demo_id: str, problems: list[str]) -> None:
        super().__init__(
            f"demonstration {demo_id!r} refused: " + "; ".join(problems) + ". "
            "Its code may call only the library's APIs (and the one appended with it)"
        )
        self.demo_id = demo_id
        self.problems = problems


class StoreError(LibraryError):
    """The SQLite store cannot be opened or used."""


class EmbedderUnavailable(LibraryError):
    """The sentence-transformers embedder cannot be loaded."""
