"""Retrieval benchmark: a synthetic library of templated demonstrations, timed queries."""

from __future__ import annotations

import itertools
import random
import time
from typing import Any

import numpy as np
from triplebus.schemas import Demonstration
from triplebus.services.library._embed import Embedder, default_embedder
from triplebus.services.library._library import Library

__all__ = ["bench_retrieval", "synthetic_tasks"]

_BLOCKS = ("red_block", "green_block", "blue_block", "yellow_block")
_MUGS = ("white_mug", "black_mug")
_DIRS = ("left", "right", "forward", "backward")
_PLACE_DIRS = ("left of", "right of", "in front of", "behind")


def synthetic_tasks(n: int, seed: int = 0) -> list[str]:
    """`n` distinct minimal tasks in the simplifier's templated style, across LDIP families."""
    rng = random.Random(seed)
    objects = (*_BLOCKS, *_MUGS)

    def one() -> str:
        dist = f"{rng.randint(1, 40) / 100:.2f}"
        a, b, c = rng.sample(_BLOCKS, 3)
        mug = rng.choice(_MUGS)
        return rng.choice(
            (
                f"move the gripper {dist} m {rng.choice(_DIRS)}",
                f"move the gripper {dist} m {rng.choice(_DIRS)} then {dist} m upward",
                f"move the gripper {dist} m above {rng.choice(objects)}",
                f"move the gripper {dist} m {rng.choice(_PLACE_DIRS)} {rng.choice(objects)}",
                f"pick up {a}",
                f"pick up the block {rng.choice(('closest to', 'farthest from'))} {a}",
                f"place {a} {dist} m {rng.choice(_PLACE_DIRS)} {b}",
                f"place {a} in the middle of {b} and {c}",
                f"put {a} in {mug}",
                f"stack {a} on {b}",
                f"stack {a} on {mug}",
                f"stack {a} on {b} then stack {c} on {a}",
                f"place {a} {dist} m {rng.choice(_PLACE_DIRS)} {b} then put {c} in {mug}",
                "pick up the lightest movable block",
                f"stack the heaviest movable block on {mug}",
                f"{rng.choice(('open', 'close'))} the gripper",
            )
        )

    seen: dict[str, None] = {}
    for _ in itertools.count():
        if len(seen) >= n:
            break
        t = one()
        if t not in seen:
            seen[t] = None
        elif rng.random() < 0.5:
            # Templates run out of distinct text for large n: tag duplicates with a step number.
            seen[f"{t} (variant {len(seen)})"] = None
    return list(seen)[:n]


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) * 1e3


def bench_retrieval(
    n_demos: int = 1000,
    n_queries: int = 200,
    *,
    k: int = 3,
    embedder: Embedder | None = None,
) -> dict[str, Any]:
    """Time single-query retrieval (query encoding included) on an in-memory library.

    The library holds `n_demos` synthetic demonstrations (no seed); each of `n_queries`
    distinct queries is retrieved once with the query cache off, so every timing includes
    encoding the query with the real model.

    Args:
        n_demos: library size.
        n_queries: timed queries (all distinct, none equal to a demonstration's task).
        k: demonstrations per query.
        embedder: defaults to the process's all-MiniLM-L6-v2.

    Returns:
        A flat dict: sizes, `p50_ms`, `p95_ms`, `p99_ms`, `mean_ms`, `max_ms` of whole
        retrievals, `encode_p50_ms` / `search_p50_ms` (the two parts), `build_s` (encoding
        the library), `load_s` (model load, 0 if it was loaded already), `embedder`,
        `query_path` (how a single query is encoded).
    """
    t0 = time.perf_counter()
    emb = embedder if embedder is not None else default_embedder()
    load_s = time.perf_counter() - t0
    tasks = synthetic_tasks(n_demos + n_queries, seed=7)
    demo_tasks, queries = tasks[:n_demos], tasks[n_demos:]
    t0 = time.perf_counter()
    lib = Library.open(None, emb, seed=False, query_cache=len(queries))
    lib.add_many(
        [
            Demonstration(id=f"bench-{i}", task=t, code="pri.reset_robot()", source="bench")
            for i, t in enumerate(demo_tasks)
        ],
        reason="bench",
    )
    build_s = time.perf_counter() - t0
    try:
        for q in queries[:10]:  # warm-up: first calls allocate and pick kernels
            lib.retrieve([q], k, use_cache=False)
        total, enc, search = [], [], []
        for q in queries:
            t1 = time.perf_counter()
            lib.retrieve([q], k, use_cache=False)
            total.append(time.perf_counter() - t1)
        for q in queries:
            t1 = time.perf_counter()
            emb.encode([q])
            enc.append(time.perf_counter() - t1)
        cached = queries[:128]
        for i in range(0, len(cached), 64):  # fill the query cache, then time search alone
            lib.retrieve(cached[i : i + 64], k)
        for q in cached:
            t1 = time.perf_counter()
            lib.retrieve([q], k)
            search.append(time.perf_counter() - t1)
    finally:
        lib.close()
    return {
        "n_demos": len(demo_tasks),
        "n_queries": len(queries),
        "k": k,
        "embedder": emb.name,
        "query_path": getattr(emb, "query_path", "n/a"),
        "p50_ms": _pct(total, 50),
        "p95_ms": _pct(total, 95),
        "p99_ms": _pct(total, 99),
        "mean_ms": float(np.mean(total)) * 1e3,
        "max_ms": max(total) * 1e3,
        "encode_p50_ms": _pct(enc, 50),
        "search_p50_ms": _pct(search, 50),
        "build_s": build_s,
        "load_s": load_s,
    }
