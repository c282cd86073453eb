"""`LibraryHandler`: the library's pure request handler (no Zenoh needed to test it)."""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from typing import Any

from triplebus.schemas import (
    Header,
    LibraryAppend,
    LibraryUpdate,
    LibraryVersion,
    LibraryVersionRequest,
    Message,
    RetrieveRequest,
    RetrieveResult,
)
from triplebus.services.library._errors import BadRequest
from triplebus.services.library._library import Library, Merge
from triplebus.services.library._store import Change

__all__ = ["LibraryHandler"]

HeaderMaker = Callable[..., Header]


def _local_headers(sender: str) -> HeaderMaker:
    # For a handler used without a bus (tests, the CLI); on the bus `Node.header` is used.
    counter = itertools.count(1)

    def header(parent: Message | None = None, episode_id: str | None = None) -> Header:
        seq = next(counter)
        return Header(
            msg_id=f"{sender}/{seq}",
            episode_id=episode_id
            if episode_id is not None
            else (parent.header.episode_id if parent is not None else ""),
            parent_id=parent.header.msg_id if parent is not None else "",
            sender=sender,
            sent_ns=time.time_ns(),
            seq=seq,
        )

    return header


class LibraryHandler:
    """Answers the library's requests.

    RetrieveRequest → RetrieveResult (demonstrations, scores, every API incl. learned ones,
    library version); LibraryAppend → LibraryUpdate; LibraryVersionRequest → LibraryVersion.

    Args:
        library: the library to serve.
        header: builds reply headers (`Node.header` / `FakeBus.header`); default: a local one.
        on_update: called with every `LibraryUpdate` that changed the library (the service
            publishes it on `topics.library_update(ns)`).
        default_k: k for a request that asks for k <= 0.
        merge: how per-query results combine (see `Library.retrieve`).
    """

    def __init__(
        self,
        library: Library,
        *,
        header: HeaderMaker | None = None,
        on_update: Callable[[LibraryUpdate], None] | None = None,
        default_k: int = 3,
        merge: Merge = "per_query",
    ) -> None:
        self.library = library
        self.header = header or _local_headers("library-local")
        self.on_update = on_update
        self.default_k = default_k
        self.merge: Merge = merge

    def handle(self, req: Any) -> Message:
        """Answer one request.

        Raises:
            BadRequest: an unknown request type or malformed fields.
            LibraryError: subclasses for refused appends (see `Library.append`).
        """
        match req:
            case RetrieveRequest():
                return self._retrieve(req)
            case LibraryAppend():
                return self._append(req)
            case LibraryVersionRequest():
                return self.version_message(parent=req)
            case _:
                raise BadRequest(
                    f"the library answers RetrieveRequest, LibraryAppend and "
                    f"LibraryVersionRequest, not {type(req).__name__}"
                )

    def _retrieve(self, req: RetrieveRequest) -> RetrieveResult:
        k = req.k if req.k > 0 else self.default_k
        hits = self.library.retrieve(req.queries, k, merge=self.merge)
        return RetrieveResult(
            header=self.header(parent=req),
            demos=[h.demo for h in hits],
            scores=[round(h.score, 6) for h in hits],
            # Only what was learned: the built-in APIs are the robot's own (triplebus.policy.api).
            apis=[a for a in self.library.apis() if not a.builtin],
            library_version=self.library.version,
        )

    def _append(self, req: LibraryAppend) -> LibraryUpdate:
        change: Change = self.library.append(
            api=req.api, demo=req.demo, delete_similar=req.delete_similar
        )
        update = LibraryUpdate(
            header=self.header(parent=req),
            version=change.version,
            added=change.added,
            deleted=change.deleted,
        )
        if self.on_update is not None and (change.added or change.deleted):
            self.on_update(update)
        return update

    def version_message(self, parent: Message | None = None) -> LibraryVersion:
        """The library's current version as a message (also published at start-up)."""
        apis = self.library.apis()
        return LibraryVersion(
            header=self.header(parent=parent),
            version=self.library.version,
            n_demos=len(self.library.demos()),
            n_apis=len(apis),
            apis=[a.name for a in apis],
        )
