"""Fixtures of the library's tests: one real MiniLM per session, cheap stand-ins otherwise."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from triplebus.services.library import HashEmbedder, Library, MiniLMEmbedder, default_embedder


class CountingEmbedder:
    """Wraps an embedder and counts the texts it was asked to encode."""

    def __init__(self, inner: HashEmbedder | MiniLMEmbedder) -> None:
        self.inner = inner
        self.encoded = 0

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def dim(self) -> int:
        return self.inner.dim

    def encode(self, texts: Sequence[str]) -> npt.NDArray[np.float32]:
        self.encoded += len(texts)
        return self.inner.encode(texts)


@pytest.fixture
def counting() -> type[CountingEmbedder]:
    """The `CountingEmbedder` class (test modules cannot import conftest in importlib mode)."""
    return CountingEmbedder


@pytest.fixture(scope="session")
def minilm() -> MiniLMEmbedder:
    """The real all-MiniLM-L6-v2, loaded once for the whole session."""
    return default_embedder()


@pytest.fixture
def hash_embedder() -> HashEmbedder:
    return HashEmbedder()


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    return tmp_path / "lib" / "library.sqlite"


@pytest.fixture
def hash_lib(db_path: Path, hash_embedder: HashEmbedder) -> Iterator[Library]:
    with Library.open(db_path, hash_embedder) as lib:
        yield lib


@pytest.fixture(scope="session")
def real_lib(minilm: MiniLMEmbedder) -> Iterator[Library]:
    """A seeded in-memory library on the real model (read-only use: shared by the session)."""
    with Library.open(None, minilm) as lib:
        yield lib
