"""`LibraryConfig`: the library service's one typed config (TOML, unknown fields refused)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import msgspec
from triplebus.runtime import NodeConfig

__all__ = ["LibraryConfig"]


def _library_node() -> NodeConfig:
    return NodeConfig(role="library")


class LibraryConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Where the library lives and how it retrieves and replaces demonstrations.

    Attributes:
        node: bus identity (role is normally ``library``).
        data_dir: directory of the SQLite file (created if missing).
        db_file: file name inside `data_dir`.
        threshold: appending a demonstration deletes those whose task similarity to it is
            greater than this cosine similarity.
        protect_seed: never delete seed demonstrations by similarity.
        k: demonstrations per query when a request asks for k <= 0.
        merge: ``per_query`` returns top-k for each minimal task (the paper), ``overall``
            caps the merged list at k.
        seed: seed an empty library with the packaged demonstrations.
        embedder: ``minilm`` (all-MiniLM-L6-v2, the real one) or ``hash`` (a deterministic
            bag-of-words stand-in with no model, for offline smoke tests only).
        query_cache: query embeddings kept in memory (0: none).
        threads: torch threads for the embedder's batches (0: torch's default; 1 is robust
            on a shared host, see `MiniLMEmbedder`).
        query_threads: ONNX Runtime threads for single queries (0: one per core; see
            `MiniLMEmbedder`).
        concurrency: handler threads (retrieval holds one lock, so 1 is usually right).
    """

    node: NodeConfig = msgspec.field(default_factory=_library_node)
    data_dir: str = "data/library"
    db_file: str = "library.sqlite"
    threshold: float = 0.9
    protect_seed: bool = False
    k: int = 3
    merge: Literal["per_query", "overall"] = "per_query"
    seed: bool = True
    embedder: Literal["minilm", "hash"] = "minilm"
    query_cache: int = 1024
    threads: int = 1
    query_threads: int = 2
    concurrency: int = 1

    def __post_init__(self) -> None:
        if not -1.0 <= self.threshold <= 1.0:
            raise ValueError(
                f"threshold must be a cosine similarity in [-1, 1], got {self.threshold}"
            )
        if not 1 <= self.k <= 100:
            raise ValueError(f"k must be in 1..100, got {self.k}")
        if min(self.query_cache, self.threads, self.query_threads) < 0 or self.concurrency < 1:
            raise ValueError(
                "query_cache, threads and query_threads must be >= 0, concurrency >= 1"
            )

    @property
    def db_path(self) -> Path:
        """The SQLite file."""
        return Path(self.data_dir) / self.db_file
