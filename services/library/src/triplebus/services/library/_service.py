"""The library process: `run_service` shell around `LibraryHandler` (a thin shell around a pure
handler, docs/ARCHITECTURE.md)."""

from __future__ import annotations

import atexit
import logging
from collections.abc import Sequence

from triplebus.runtime import Node
from triplebus.runtime.service import run_service
from triplebus.schemas import LibraryUpdate, topics
from triplebus.services.library._config import LibraryConfig
from triplebus.services.library._embed import Embedder, HashEmbedder, default_embedder
from triplebus.services.library._handler import LibraryHandler
from triplebus.services.library._library import Library

__all__ = ["build_handler", "main", "make_embedder", "open_library"]

log = logging.getLogger("triplebus.library")


def make_embedder(cfg: LibraryConfig) -> Embedder:
    """The embedder the config names (the MiniLM one is shared per process)."""
    if cfg.embedder == "hash":
        return HashEmbedder()
    return default_embedder(cfg.threads, cfg.query_threads)


def open_library(cfg: LibraryConfig, embedder: Embedder | None = None) -> Library:
    """Open the library the config describes.

    Raises:
        StoreError: the database cannot be opened.
        EmbedderUnavailable: the embedder cannot be loaded.
    """
    return Library.open(
        cfg.db_path,
        embedder if embedder is not None else make_embedder(cfg),
        threshold=cfg.threshold,
        protect_seed=cfg.protect_seed,
        seed=cfg.seed,
        query_cache=cfg.query_cache,
    )


def build_handler(cfg: LibraryConfig, node: Node) -> LibraryHandler:
    """Open the library and wire its handler to `node`.

    Every change is published as a `LibraryUpdate` on `topics.library_update(ns)`, and the
    current `LibraryVersion` once at start, so subscribers learn the version without asking.
    The model loads here, before `serve()` announces the node, so a peer that sees the
    library's liveliness token can use it at once.
    """
    library = open_library(cfg)
    atexit.register(library.close)
    update_topic = topics.library_update(node.ns)

    def publish(update: LibraryUpdate) -> None:
        node.publish(update_topic, update)

    handler = LibraryHandler(
        library, header=node.header, on_update=publish, default_k=cfg.k, merge=cfg.merge
    )
    node.publish(update_topic, handler.version_message())
    log.info(
        "library: %d demos, %d APIs, version %d, from %s (embedder %s)",
        len(library.demos()), len(library.apis()), library.version, cfg.db_path,
        library.embedder.name,
    )  # fmt: skip
    return handler


def main(argv: Sequence[str] | None = None) -> int:
    """Console script `triplebus-library --config FILE.toml [--set path=value ...]`."""
    # HasNode declares a settable `node`; our frozen config's is read-only, which is all
    # run_service needs.
    return run_service(
        "triplebus-library",
        "library",
        LibraryConfig,
        lambda cfg, node: build_handler(cfg, node).handle,
        argv,
    )
