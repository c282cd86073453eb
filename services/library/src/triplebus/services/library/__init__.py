"""triplebus library service: demonstrations and APIs, embedding retrieval, learning.

- `Library`: the store + in-memory index; `retrieve`, `append` (with delete-by-similarity),
  `delete`, `reset`, `history`. Policies are documented in `triplebus.services.library._library`.
- `LibraryHandler`: the pure request handler the process wraps.
- `LibraryConfig` / `main`: the `triplebus-library` process.
- `Embedder`, `MiniLMEmbedder` (all-MiniLM-L6-v2, offline), `HashEmbedder` (tests).
- `bench_retrieval`: the retrieval latency benchmark `triplebus bench pipeline` calls.
- `cli.register`: the `triplebus library …` commands.
"""

from triplebus.services.library._bench import bench_retrieval, synthetic_tasks
from triplebus.services.library._config import LibraryConfig
from triplebus.services.library._embed import (
    MINILM_NAME,
    Embedder,
    HashEmbedder,
    MiniLMEmbedder,
    default_embedder,
)
from triplebus.services.library._errors import (
    ApiRejected,
    BadRequest,
    DemoRejected,
    DuplicateDemo,
    EmbedderUnavailable,
    LibraryError,
    StoreError,
    UnknownDemo,
)
from triplebus.services.library._handler import LibraryHandler
from triplebus.services.library._library import Hit, Library, Merge
from triplebus.services.library._seed import SEED_FAMILIES, Seed, load_seed
from triplebus.services.library._service import build_handler, main, make_embedder, open_library
from triplebus.services.library._store import SCHEMA, Change, LibraryStore, StoredDemo

__all__ = [
    "MINILM_NAME",
    "SCHEMA",
    "SEED_FAMILIES",
    "ApiRejected",
    "BadRequest",
    "Change",
    "DemoRejected",
    "DuplicateDemo",
    "Embedder",
    "EmbedderUnavailable",
    "HashEmbedder",
    "Hit",
    "Library",
    "LibraryConfig",
    "LibraryError",
    "LibraryHandler",
    "LibraryStore",
    "Merge",
    "MiniLMEmbedder",
    "Seed",
    "StoreError",
    "StoredDemo",
    "UnknownDemo",
    "bench_retrieval",
    "build_handler",
    "default_embedder",
    "load_seed",
    "main",
    "make_embedder",
    "open_library",
    "synthetic_tasks",
]
