"""The library process: config → library → node; the behaviour is `LibraryHandler`."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence

from triplebus.runtime import Node, load_config
from triplebus.schemas import LibraryUpdate, topics
from triplebus.services.library._config import LibraryConfig
from triplebus.services.library._embed import Embedder, HashEmbedder, default_embedder
from triplebus.services.library._handler import LibraryHandler
from triplebus.services.library._library import Library

__all__ = ["main", "make_embedder", "open_library", "run"]

log = logging.getLogger("triplebus.library")


def make_embedder(cfg: LibraryConfig) -> Embedder:
    """The embedder the config names (the MiniLM one is shared per process)."""
    if cfg.embedder == "hash":
        return HashEmbedder()
    return default_embedder(cfg.threads)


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


def run(cfg: LibraryConfig, embedder: Embedder | None = None) -> None:
    """Serve the library on the bus until SIGINT/SIGTERM.

    Publishes a `LibraryVersion` on `topics.library_update(ns)` once serving, and a
    `LibraryUpdate` there after every change.
    """
    with open_library(cfg, embedder) as library, Node(cfg.node) as node:
        update_topic = topics.library_update(node.ns)

        def publish(update: LibraryUpdate) -> None:
            node.publish(update_topic, update)

        handler = LibraryHandler(
            library, header=node.header, on_update=publish, default_k=cfg.k, merge=cfg.merge
        )
        node.serve(handler.handle, concurrency=cfg.concurrency)
        node.publish(update_topic, handler.version_message())
        log.info(
            "library %s serving %d demos, %d APIs (version %d) from %s",
            node.instance, len(library.demos()), len(library.apis()), library.version,
            cfg.db_path,
        )  # fmt: skip
        node.run_forever()


def main(argv: Sequence[str] | None = None) -> None:
    """Console script `triplebus-library`: ``--config FILE`` and ``--set a.b=value`` overrides."""
    parser = argparse.ArgumentParser(prog="triplebus-library", description=__doc__)
    parser.add_argument("--config", help="LibraryConfig TOML file (default: all defaults)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="override a config field, e.g. --set threshold=0.85 --set node.ns=lab",
    )
    parser.add_argument("--data-dir", help="shorthand for --set data_dir=DIR")
    args = parser.parse_args(argv)
    # NodeConfig requires `role`; this process is always the library, so a config that sets
    # only `node.ns` (or a `[node]` table without `role`) still validates.
    overrides = ['node.role="library"', *args.overrides]
    if args.data_dir:
        overrides.append(f"data_dir={args.data_dir}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    run(load_config(LibraryConfig, args.config, overrides))
