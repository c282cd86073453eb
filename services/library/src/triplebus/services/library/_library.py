"""The library: demonstrations and APIs, embedding retrieval, append with delete-by-similarity.

Policy decisions (documented here because callers depend on them):

- **Retrieval** returns the top `k` demonstrations *for each* minimal-task query, as the
  Triple-S paper does; the per-query lists are merged (a demonstration found by several queries
  appears once, with its best score) and sorted by score, best first. `merge="overall"` caps
  the merged list at `k` instead.
- **Delete by similarity**: appending a demonstration deletes every existing demonstration
  whose task-description cosine similarity to the new one is *greater than* `threshold`,
  seed demonstrations included (the paper replaces low-level examples by ones that use the new
  API); `protect_seed=True` keeps seed demonstrations. Deleted items stay in the change log.
- **Versions**: every change that alters the library (seeding, append, delete, reset) is one
  new version. Re-appending an identical API/demonstration is a no-op (same version), so a
  retried request does not grow the library.
- Built-in APIs are always present (they are the simulator's, not a seed choice); `seed`
  controls only the seed demonstrations.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from triplebus.policy.learned import check_learned_api, check_learned_demo
from triplebus.schemas import ApiDef, Demonstration
from triplebus.services.library._embed import Embedder
from triplebus.services.library._errors import (
    ApiRejected,
    BadRequest,
    DemoRejected,
    DuplicateDemo,
    UnknownDemo,
)
from triplebus.services.library._seed import load_seed
from triplebus.services.library._store import Change, LibraryStore

__all__ = ["Hit", "Library", "Merge"]

Merge = Literal["per_query", "overall"]
Vectors = npt.NDArray[np.float32]

_MAX_K = 100
_MAX_QUERIES = 64


@dataclass(frozen=True)
class Hit:
    """One retrieved demonstration, its cosine similarity, and the query that found it best."""

    demo: Demonstration
    score: float
    query: str


def _api_problems(api: ApiDef, builtin: list[str], learned: list[str]) -> list[str]:
    """The one check of learned APIs (`triplebus.policy.learned`), as the supervisor runs it."""
    return check_learned_api(api.name, api.source, builtin, learned).problems


class Library:
    """Demonstrations and APIs with embedding retrieval; persistent in a `LibraryStore`.

    Thread-safe: every public method holds one lock (retrieval is ~ms, changes are rare).

    Args:
        store: the SQLite store (owned: `close()` closes it).
        embedder: the embedder for task descriptions and queries.
        threshold: delete-by-similarity threshold on cosine similarity.
        protect_seed: never delete seed demonstrations by similarity.
        seed: seed an empty store with the packaged demonstrations.
        query_cache: how many query embeddings to keep (0 disables the cache).
    """

    def __init__(
        self,
        store: LibraryStore,
        embedder: Embedder,
        *,
        threshold: float = 0.9,
        protect_seed: bool = False,
        seed: bool = True,
        query_cache: int = 1024,
    ) -> None:
        if not -1.0 <= threshold <= 1.0:
            raise BadRequest(f"threshold must be a cosine similarity in [-1, 1], got {threshold}")
        self.store = store
        self.embedder = embedder
        self.threshold = threshold
        self.protect_seed = protect_seed
        self._lock = threading.RLock()
        self._cache: OrderedDict[str, Vectors] = OrderedDict()
        self._cache_size = query_cache
        if store.version == 0:
            self._initialise(seed)
        self._load()

    @classmethod
    def open(
        cls,
        path: str | Path | None,
        embedder: Embedder,
        *,
        threshold: float = 0.9,
        protect_seed: bool = False,
        seed: bool = True,
        query_cache: int = 1024,
    ) -> Library:
        """Open (or create) the library stored at `path` (None: in memory).

        Raises:
            StoreError: the file cannot be opened or is of another schema.
        """
        return cls(
            LibraryStore(None if path is None else Path(path)),
            embedder,
            threshold=threshold,
            protect_seed=protect_seed,
            seed=seed,
            query_cache=query_cache,
        )

    def close(self) -> None:
        """Close the store (idempotent)."""
        self.store.close()

    def __enter__(self) -> Library:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- state ---------------------------------------------------------------------------

    def _initialise(self, seed: bool, reset: bool = False) -> Change:
        s = load_seed()
        demos = s.demos if seed else []
        vecs = self.embedder.encode([d.task for d in demos])
        have = {a.name for a in self.store.apis()}
        return self.store.commit(
            ("reset" if reset else "init") + (" with seed" if seed else " without seed"),
            add_apis=[a for a in s.apis if a.name not in have],
            add_demos=[(d, v, self.embedder.name) for d, v in zip(demos, vecs, strict=True)],
            delete_all=reset,
        )

    def _load(self) -> None:
        rows = self.store.demos(self.embedder.name, self.embedder.dim)
        stale = [r.demo for r in rows if r.embedding is None]
        fresh: dict[str, Vectors] = {}
        if stale:
            # Cached under another embedder (or never): encode once and cache in the file.
            enc = self.embedder.encode([d.task for d in stale])
            fresh = {d.id: enc[i] for i, d in enumerate(stale)}
            self.store.cache_embeddings(list(fresh.items()), self.embedder.name)
        self._demos: list[Demonstration] = [r.demo for r in rows]
        self._index: dict[str, int] = {d.id: i for i, d in enumerate(self._demos)}
        mat = [r.embedding if r.embedding is not None else fresh[r.demo.id] for r in rows]
        self._matrix: Vectors = (
            np.vstack(mat).astype(np.float32)
            if mat
            else np.zeros((0, self.embedder.dim), dtype=np.float32)
        )
        self._apis: list[ApiDef] = self.store.apis()
        self._version = self.store.version

    @property
    def version(self) -> int:
        """The current version number."""
        return self._version

    def demos(self) -> list[Demonstration]:
        """Every demonstration, oldest first."""
        with self._lock:
            return list(self._demos)

    def apis(self) -> list[ApiDef]:
        """Every API, built-ins first, then learned ones in the order they were added."""
        with self._lock:
            return list(self._apis)

    def get_demo(self, demo_id: str) -> Demonstration:
        """The demonstration with `demo_id`.

        Raises:
            UnknownDemo: no such id.
        """
        with self._lock:
            i = self._index.get(demo_id)
            if i is None:
                raise UnknownDemo(demo_id, len(self._demos))
            return self._demos[i]

    def history(self, limit: int | None = None) -> list[Change]:
        """Versions, newest first."""
        return self.store.history(limit)

    def _api_names(self) -> tuple[list[str], list[str]]:
        builtin = [a.name for a in self._apis if a.builtin]
        learned = [a.name for a in self._apis if not a.builtin]
        return builtin, learned

    # --- retrieval -----------------------------------------------------------------------

    def _embed_queries(self, queries: Sequence[str], use_cache: bool) -> Vectors:
        if not use_cache or self._cache_size == 0:
            return self.embedder.encode(queries)
        missing = [q for q in dict.fromkeys(queries) if q not in self._cache]
        if missing:
            for q, v in zip(missing, self.embedder.encode(missing), strict=True):
                self._cache[q] = v
                if len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
        for q in queries:
            self._cache.move_to_end(q)
        return np.vstack([self._cache[q] for q in queries])

    def retrieve(
        self,
        queries: Sequence[str],
        k: int = 3,
        *,
        merge: Merge = "per_query",
        use_cache: bool = True,
    ) -> list[Hit]:
        """Top-`k` demonstrations by cosine similarity of task descriptions.

        Args:
            queries: minimal tasks (one or more).
            k: demonstrations per query (`per_query`) or in total (`overall`).
            merge: see the module docstring.
            use_cache: reuse cached embeddings of queries seen before.

        Returns:
            Hits sorted by score, best first, each demonstration at most once.

        Raises:
            BadRequest: no queries, an empty query, too many queries, or k outside 1..100.
        """
        if not queries:
            raise BadRequest("retrieve needs at least one query (a minimal task), got none")
        if len(queries) > _MAX_QUERIES:
            raise BadRequest(f"at most {_MAX_QUERIES} queries per request, got {len(queries)}")
        if any(not q.strip() for q in queries):
            raise BadRequest(f"queries must be non-empty text, got {list(queries)!r}")
        if not 1 <= k <= _MAX_K:
            raise BadRequest(f"k must be in 1..{_MAX_K}, got {k}")
        with self._lock:
            n = len(self._demos)
            if n == 0:
                return []
            qv = self._embed_queries(queries, use_cache)
            scores = qv @ self._matrix.T  # (queries, demos): cosine, rows are unit length
            kk = min(k, n)
            best: dict[int, tuple[float, int]] = {}
            for qi in range(len(queries)):
                row = scores[qi]
                top = np.argpartition(-row, kk - 1)[:kk] if kk < n else np.arange(n)
                for di in top.tolist():
                    s = float(row[di])
                    if di not in best or s > best[di][0]:
                        best[di] = (s, qi)
            # Ties broken by library order so results are deterministic.
            order = sorted(best, key=lambda di: (-best[di][0], di))
            if merge == "overall":
                order = order[:k]
            return [Hit(self._demos[di], best[di][0], queries[best[di][1]]) for di in order]

    def similar(self, text: str, threshold: float | None = None) -> list[Hit]:
        """Demonstrations whose task is more similar to `text` than `threshold` (default: the
        library's), most similar first."""
        limit = self.threshold if threshold is None else threshold
        with self._lock:
            if not self._demos:
                return []
            v = self.embedder.encode([text])[0]
            return self._similar_to(v, limit, text)

    def _similar_to(self, v: Vectors, limit: float, text: str) -> list[Hit]:
        row = self._matrix @ v
        idx = [int(i) for i in np.flatnonzero(row > limit)]
        idx.sort(key=lambda i: -float(row[i]))
        return [Hit(self._demos[i], float(row[i]), text) for i in idx]

    # --- changes -------------------------------------------------------------------------

    def append(
        self,
        *,
        api: ApiDef | None = None,
        demo: Demonstration | None = None,
        delete_similar: bool = True,
    ) -> Change:
        """Append a learned API and/or a demonstration as one new version.

        The API and the demonstration are checked statically by `triplebus.policy.learned`
        (the sandbox's allow-list and provenance, as the supervisor checks them); the
        demonstration's code may call the library's APIs and the new one.
        A demonstration with an empty id gets `learned-<version>`; its `apis` are derived from
        its code when empty. With `delete_similar`, demonstrations more similar than the
        threshold are deleted (module docstring).

        Returns:
            The change; a no-op (identical re-append) returns the current version with nothing
            added or deleted.

        Raises:
            BadRequest: neither api nor demo, or an empty task/code.
            ApiRejected: the API failed its check or clashes with an existing API.
            DemoRejected: the demonstration's code calls something not in the library.
            DuplicateDemo: the id is taken by a different demonstration.
        """
        if api is None and demo is None:
            raise BadRequest("LibraryAppend carries neither an api nor a demo: nothing to append")
        with self._lock:
            builtin, learned = self._api_names()
            new_api: ApiDef | None = None
            if api is not None:
                new_api = self._vet_api(api, builtin, learned)
            new_demo: Demonstration | None = None
            vec: Vectors | None = None
            if demo is not None:
                extra = [new_api.name] if new_api else ([api.name] if api else [])
                new_demo = self._vet_demo(demo, builtin, [*learned, *extra])
            if new_api is None and new_demo is None:
                return Change(self._version, [], [], "no-op: already in the library")
            doomed: list[str] = []
            if new_demo is not None:
                vec = self.embedder.encode([new_demo.task])[0]
                if delete_similar:
                    doomed = [
                        h.demo.id
                        for h in self._similar_to(vec, self.threshold, new_demo.task)
                        if not (self.protect_seed and h.demo.source == "seed")
                    ]
            change = self.store.commit(
                "append",
                add_apis=[new_api] if new_api else [],
                add_demos=[(new_demo, vec, self.embedder.name)]
                if new_demo is not None and vec is not None
                else [],
                delete_demos=doomed,
            )
            self._apply(change, new_api, new_demo, vec, doomed)
            return change

    def _vet_api(self, api: ApiDef, builtin: list[str], learned: list[str]) -> ApiDef | None:
        existing = next((a for a in self._apis if a.name == api.name), None)
        if existing is not None and not existing.builtin:
            if existing.source.strip() == api.source.strip():
                return None  # identical re-append
            raise ApiRejected(
                api.name,
                ["a different learned API of this name exists (learned APIs are not replaced)"],
            )
        if not api.source.strip():
            raise ApiRejected(api.name, ["it has no source (only built-ins may lack source)"])
        problems = _api_problems(api, builtin, learned)
        if problems:
            raise ApiRejected(api.name, problems)
        return ApiDef(
            name=api.name,
            signature=api.signature or api.name + "(...)",
            doc=api.doc,
            source=api.source.strip("\n") + "\n",
            builtin=False,
        )

    def _vet_demo(
        self, demo: Demonstration, builtin: list[str], learned: list[str]
    ) -> Demonstration | None:
        if not demo.task.strip() or not demo.code.strip():
            raise BadRequest(f"demonstration {demo.id!r} needs a non-empty task and code")
        if demo.id and demo.id in self._index:
            old = self._demos[self._index[demo.id]]
            if (old.task, old.code) == (demo.task, demo.code):
                return None  # identical re-append
            raise DuplicateDemo(demo.id)
        if not demo.id and any(
            (d.task, d.code) == (demo.task.strip(), demo.code) for d in self._demos
        ):
            return None  # a retry of an append that was given no id
        report = check_learned_demo(demo.code, [*builtin, *learned], learned)
        problems = report.problems
        if problems:
            raise DemoRejected(demo.id or "(new)", problems)
        demo_id = demo.id or f"learned-{self._version + 1}"
        while demo_id in self._index:  # an id a caller chose earlier; keep the new one unique
            demo_id += "-1"
        return Demonstration(
            id=demo_id,
            task=demo.task.strip(),
            thought=demo.thought,
            code=demo.code,
            apis=demo.apis or report.apis,
            # `Demonstration.source` defaults to "seed" on the wire; only the packaged seed is.
            source=demo.source if demo.source != "seed" else "learned",
        )

    def _apply(
        self,
        change: Change,
        api: ApiDef | None,
        demo: Demonstration | None,
        vec: Vectors | None,
        deleted: Sequence[str],
    ) -> None:
        # Incremental index update: drop deleted rows, append the new one; no re-encoding.
        if deleted:
            gone = {self._index[d] for d in deleted}
            keep = [i for i in range(len(self._demos)) if i not in gone]
            self._demos = [self._demos[i] for i in keep]
            self._matrix = self._matrix[keep]
        if demo is not None and vec is not None:
            self._demos.append(demo)
            self._matrix = np.vstack([self._matrix, vec[None, :]])
        if deleted or demo is not None:
            self._index = {d.id: i for i, d in enumerate(self._demos)}
        if api is not None:
            self._apis.append(api)
        self._version = change.version

    def add_many(self, demos: Sequence[Demonstration], *, reason: str = "import") -> Change:
        """Add several demonstrations as one version, with no delete-by-similarity.

        For bulk imports and benchmarks; each demonstration passes the same code check as
        `append`.

        Raises:
            DemoRejected, DuplicateDemo, BadRequest: as for `append`.
        """
        with self._lock:
            builtin, learned = self._api_names()
            vetted: list[Demonstration] = []
            ids = set(self._index)
            for demo in demos:
                v = self._vet_demo(demo, builtin, learned)
                if v is None:
                    continue
                if v.id in ids:
                    raise DuplicateDemo(v.id)
                ids.add(v.id)
                vetted.append(v)
            if not vetted:
                return Change(self._version, [], [], "no-op: already in the library")
            vecs = self.embedder.encode([d.task for d in vetted])
            change = self.store.commit(
                reason,
                add_demos=[(d, v, self.embedder.name) for d, v in zip(vetted, vecs, strict=True)],
            )
            self._demos.extend(vetted)
            self._matrix = np.vstack([self._matrix, vecs])
            self._index = {d.id: i for i, d in enumerate(self._demos)}
            self._version = change.version
            return change

    def delete(self, demo_id: str) -> Change:
        """Delete one demonstration (a new version).

        Raises:
            UnknownDemo: no such id.
        """
        with self._lock:
            self.get_demo(demo_id)
            change = self.store.commit("delete", delete_demos=[demo_id])
            self._apply(change, None, None, None, [demo_id])
            return change

    def reset(self, *, seed: bool = True) -> Change:
        """Drop every demonstration and learned API and re-seed (a new version)."""
        with self._lock:
            change = self._initialise(seed, reset=True)
            self._load()
            return change
