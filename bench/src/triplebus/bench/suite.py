"""An LDIP-format task file as the benchmark sees it: tasks with family and complexity, the
published goals, and goals re-grounded by our simulator (cached by file hash).

The file is read in place. Re-grounding executes every reference code from a reset scene in
sandboxes of the sim service (what `triplebus.services.sim.reground` does, task by task so a
`--limit` run grounds only its tasks); the result is cached as
``<cache_dir>/regrounded-<sha256[:16]>.json`` so a resumed or repeated run does not redo it.

Tasks 63 and 66 of LDIP1_v1 depend on where the previous task left the arm. The pipeline
resets the scene for every episode, and so does re-grounding, so our goals are consistent with
what the pipeline can reach; the published goals of those two tasks are reported as they are.
"""

from __future__ import annotations

import hashlib
import json
import statistics
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
from triplebus.bench.levels import complexity
from triplebus.schemas import Goal, WorldState
from triplebus.services.sim.reground import detect_scene

__all__ = ["BenchTask", "Suite", "detect_scene", "file_digest", "load_suite"]

_CACHE_VERSION = 1


@dataclass(frozen=True, slots=True)
class BenchTask:
    """One task: its index in the file, text, reference code and both goals."""

    index: int
    instruction: str
    code: str
    family: str
    level: int
    implicit: int
    api_calls: int
    published: Goal | None
    goal: Goal | None = None  # re-grounded by our simulator
    reground_error: str = ""
    layout_seed: int | None = None


@dataclass
class Suite:
    """The tasks of a file plus what re-grounding measured."""

    path: str
    digest: str
    scene: str
    tasks: list[BenchTask]
    initial: WorldState | None
    fidelity: dict[str, Any]
    layout_seeds: list[int]


def file_digest(path: str | Path) -> str:
    """sha256 of the file's bytes (the re-grounding cache key)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _goal_dict(g: Goal | None) -> dict[str, Any] | None:
    return None if g is None else msgspec.to_builtins(g)


def load_suite(
    path: str | Path,
    *,
    cache_dir: str | Path,
    workers: int = 2,
    scene: str | None = None,
    only: Sequence[int] | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> Suite:
    """Load a task file and its re-grounded goals (computing and caching what is missing).

    Args:
        path: the LDIP-format file (read in place).
        cache_dir: where `regrounded-<hash>.json` lives.
        workers: sandbox processes for re-grounding.
        scene: force a scene (default: detected from the file).
        only: re-ground only these task indices now (the rest keeps `goal=None` until a
            later call needs them); default every task.
        on_progress: `(done, total)` while re-grounding.
    """
    from triplebus.services.sim import load_scene
    from triplebus.services.sim.reground import load_ldip

    path = Path(path)
    raw = json.loads(path.read_text(encoding="utf-8"))
    scene = scene or detect_scene(raw)
    spec = load_scene(scene)
    digest = file_digest(path)
    cache = Path(cache_dir) / f"regrounded-{digest[:16]}.json"
    ldip = load_ldip(path, spec)
    data = _read_cache(cache, digest, scene, len(ldip)) or {
        "version": _CACHE_VERSION,
        "digest": digest,
        "scene": scene,
        "initial": None,
        "goals": [None] * len(ldip),
        "reground_wall_s": 0.0,
    }
    want = range(len(ldip)) if only is None else sorted(set(only))
    missing = [i for i in want if data["goals"][i] is None]
    if missing or data["initial"] is None:
        t0 = time.perf_counter()
        _reground(ldip, missing, scene, workers, data, on_progress)
        data["reground_wall_s"] += time.perf_counter() - t0
        data["fidelity"] = _fidelity(data["goals"])
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=1), encoding="utf-8")
        tmp.replace(cache)  # atomic: a crash never leaves half a cache
    tasks = []
    for t in ldip:
        c = complexity(t.instruction, t.code)
        g = data["goals"][t.index] or {}
        fam = raw[t.index].get("family")
        tasks.append(
            BenchTask(
                index=t.index,
                instruction=t.instruction,
                code=t.code,
                # A generated suite knows each task's family; a published file is classified.
                family=fam if isinstance(fam, str) and fam else t.family,
                level=c.level,
                implicit=c.implicit,
                api_calls=c.api_calls,
                published=t.goal,
                goal=msgspec.convert(g["goal"], Goal) if g.get("goal") else None,
                reground_error=g.get("error", ""),
                layout_seed=t.layout_seed,
            )
        )
    initial = msgspec.convert(data["initial"], WorldState) if data.get("initial") else None
    seeds = sorted({int(t["layout_seed"]) for t in raw if t.get("layout_seed") is not None})
    return Suite(
        path=str(path),
        digest=digest,
        scene=scene,
        tasks=tasks,
        initial=initial,
        fidelity=data.get("fidelity", {}),
        layout_seeds=seeds,
    )


def _read_cache(cache: Path, digest: str, scene: str, n: int) -> dict[str, Any] | None:
    if not cache.is_file():
        return None
    try:
        data: dict[str, Any] = json.loads(cache.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        return None
    ok = (
        data.get("version") == _CACHE_VERSION
        and data.get("digest") == digest
        and data.get("scene") == scene
        and len(data.get("goals", [])) == n
    )
    return data if ok else None


def _fidelity(goals: list[dict[str, Any] | None]) -> dict[str, Any]:
    """Our goals vs the published ones (published metric), over the tasks re-grounded."""
    l1 = [g["published_l1"] for g in goals if g and g.get("published_l1") is not None]
    return {
        "n": len(l1),
        "match_rate": sum(1 for e in l1 if e < 0.05) / len(l1) if l1 else 0.0,
        "mean_l1": statistics.fmean(l1) if l1 else 0.0,
        "median_l1": statistics.median(l1) if l1 else 0.0,
    }


def _reground(
    ldip: Sequence[Any],
    indices: Sequence[int],
    scene: str,
    workers: int,
    data: dict[str, Any],
    on_progress: Callable[[int, int], None] | None,
) -> None:
    """Execute the reference codes of `indices` from a reset scene each (as
    `triplebus.services.sim.reground` does) and store the reached goals in `data`."""
    from triplebus.policy.scoring import goal_from_state, state_error
    from triplebus.services.sim import SandboxPool, load_scene

    blocks = [o.name for o in load_scene(scene).blocks]
    lock = threading.Lock()
    done = 0
    with SandboxPool(max(1, min(workers, len(indices) or 1))) as pool:
        if data["initial"] is None:
            # The state a task that never ran leaves behind: the reset scene (Err of a failure).
            start = pool.execute("pri.get_current_pose()\n", scene=scene)
            data["initial"] = msgspec.to_builtins(start.final_state) if start.final_state else None

        def run(i: int) -> None:
            nonlocal done
            task = ldip[i]
            out = pool.execute(task.code, scene=scene, layout_seed=task.layout_seed, timeout_s=60.0)
            st = out.final_state
            goal = goal_from_state(st, blocks) if (out.ok and st is not None) else None
            pub = None
            if goal is not None and st is not None and task.goal is not None:
                pub = state_error(goal_from_state(st, task.goal.objects), task.goal, norm="l1")
            data["goals"][i] = {
                "goal": _goal_dict(goal),
                "error": "" if out.ok else f"{out.error_kind}: {out.error_message}",
                "published_l1": pub,
            }
            with lock:
                done += 1
                if on_progress is not None:
                    on_progress(done, len(indices))

        with ThreadPoolExecutor(max_workers=len(pool.sandboxes)) as ex:
            list(ex.map(run, indices))
