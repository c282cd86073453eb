"""An LDIP-format task file as the benchmark sees it: tasks with family and complexity, the
published goals, and goals re-grounded by our simulator (cached by file hash).

The file is read in place. Re-grounding executes every reference code from a reset scene in
sandboxes of the sim service (`triplebus.services.sim.reground`); the result is cached as
``<cache_dir>/regrounded-<sha256[:16]>.json`` so a resumed or repeated run does not redo it.

Tasks 63 and 66 of LDIP1_v1 depend on where the previous task left the arm. The pipeline
resets the scene for every episode, and so does re-grounding, so our goals are consistent with
what the pipeline can reach; the published goals of those two tasks are reported as they are.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from triplebus.bench.levels import complexity
from triplebus.schemas import Goal, WorldState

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


def detect_scene(raw: list[dict[str, Any]]) -> str:
    """`partial` when the file scores `block1_goal`..., or says so in a `scene` field;
    otherwise `observable`."""
    for t in raw:
        if t.get("scene") in ("observable", "partial"):
            return str(t["scene"])
        gp = t.get("goal_pos")
        if gp:
            keys = json.loads(gp) if isinstance(gp, str) else gp
            return "partial" if any(k.startswith("block") for k in keys) else "observable"
    return "observable"


def _goal_dict(g: Goal | None) -> dict[str, Any] | None:
    return None if g is None else msgspec.to_builtins(g)


def load_suite(path: str | Path, *, cache_dir: str | Path, workers: int = 2,
               scene: str | None = None,
               on_progress: Callable[[int, int], None] | None = None) -> Suite:
    """Load a task file and its re-grounded goals (computing and caching them if needed).

    Args:
        path: the LDIP-format file (read in place).
        cache_dir: where `regrounded-<hash>.json` lives.
        workers: sandbox processes for re-grounding.
        scene: force a scene (default: detected from the file).
        on_progress: `(done, total)` while re-grounding.
    """
    from triplebus.services.sim._scene import load_scene
    from triplebus.services.sim.reground import load_ldip

    path = Path(path)
    raw = json.loads(path.read_text(encoding="utf-8"))
    scene = scene or detect_scene(raw)
    spec = load_scene(scene)
    digest = file_digest(path)
    cache = Path(cache_dir) / f"regrounded-{digest[:16]}.json"
    ldip = load_ldip(path, spec)
    cached = _read_cache(cache, digest, scene, len(ldip))
    if cached is None:
        cached = _reground(path, scene, workers, len(ldip), on_progress)
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps(cached, indent=1), encoding="utf-8")
    goals = cached["goals"]
    tasks = []
    for t in ldip:
        c = complexity(t.instruction, t.code)
        g = goals[t.index]
        tasks.append(BenchTask(
            index=t.index, instruction=t.instruction, code=t.code, family=t.family,
            level=c.level, implicit=c.implicit, api_calls=c.api_calls, published=t.goal,
            goal=msgspec.convert(g["goal"], Goal) if g["goal"] else None,
            reground_error=g.get("error", ""),
        ))
    initial = msgspec.convert(cached["initial"], WorldState) if cached.get("initial") else None
    seeds = sorted({int(t["layout_seed"]) for t in raw if t.get("layout_seed") is not None})
    return Suite(path=str(path), digest=digest, scene=scene, tasks=tasks, initial=initial,
                 fidelity=cached.get("fidelity", {}), layout_seeds=seeds)


def _read_cache(cache: Path, digest: str, scene: str, n: int) -> dict[str, Any] | None:
    if not cache.is_file():
        return None
    try:
        data: dict[str, Any] = json.loads(cache.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        return None  # a cut-off cache (crash while writing) is simply recomputed
    ok = (data.get("version") == _CACHE_VERSION and data.get("digest") == digest
          and data.get("scene") == scene and len(data.get("goals", [])) == n)
    return data if ok else None


def _reground(path: Path, scene: str, workers: int, n: int,
              on_progress: Callable[[int, int], None] | None) -> dict[str, Any]:
    from triplebus.services.sim import SandboxPool
    from triplebus.services.sim._scene import load_scene
    from triplebus.services.sim.reground import reground
    from triplebus.services.sim.scoring import goal_from_state

    blocks = [o.name for o in load_scene(scene).blocks()]
    done = 0

    def tick(_: object) -> None:
        nonlocal done
        done += 1
        if on_progress is not None:
            on_progress(done, n)

    with SandboxPool(workers) as pool:
        report = reground(path, scene=scene, pool=pool, on_done=tick)
        # The state a task that never ran leaves behind: the reset scene (Err of a failure).
        start = pool.execute("pri.get_current_pose()\n", scene=scene)
    goals: list[dict[str, Any]] = [{} for _ in range(n)]
    for r in report.runs:
        st = r.outcome.final_state
        goal = goal_from_state(st, blocks) if (r.outcome.ok and st is not None) else None
        goals[r.task.index] = {
            "goal": _goal_dict(goal),
            "error": "" if r.outcome.ok else f"{r.outcome.error_kind}: {r.outcome.error_message}",
            "published_l1": r.fidelity_l1,
        }
    return {
        "version": _CACHE_VERSION,
        "digest": file_digest(path),
        "scene": scene,
        "initial": msgspec.to_builtins(start.final_state) if start.final_state else None,
        "fidelity": report.fidelity(),
        "reground_wall_s": report.wall_time_s,
        "goals": goals,
    }
