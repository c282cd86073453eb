"""Re-grounding: execute every reference code of an LDIP file and record the reached goals.

Published goals come from another simulator (MuJoCo, moves stopping within ~2.5 cm), so a
different simulator re-grounds the goals by running the reference code itself and reports
how close its goals are to the published ones under the published metric ("fidelity").
"""

from __future__ import annotations

import json
import re
import statistics
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from triplebus.policy.scoring import goal_from_state, is_success, parse_goal, state_error
from triplebus.schemas import Goal, WorldState
from triplebus.services.sim._errors import SimError
from triplebus.services.sim._executor import Outcome, Sandbox, SandboxPool
from triplebus.services.sim._scene import SceneSpec, load_scene, scene_names
from triplebus.services.sim.families import FAMILIES, classify_family

__all__ = [
    "LDIP1_ARM_DEPENDENT",
    "LdipTask",
    "RegroundReport",
    "TaskRun",
    "detect_scene",
    "goal_to_ldip",
    "load_ldip",
    "reground",
    "strip_fence",
]

LDIP1_ARM_DEPENDENT: tuple[int, ...] = (63, 66)
"""Tasks of LDIP1_v1 whose published goal depends on where the previous task left the arm."""


def strip_fence(code: str) -> str:
    """Reference code without its ```python ... ``` fence."""
    text = code.strip()
    if text.startswith("```"):
        first_nl = text.find("\n")
        text = text[first_nl + 1 :] if first_nl != -1 else ""
    if text.endswith("```"):
        text = text[:-3]
    return text.strip("\n") + "\n"


# A quoted identifier in policy code: where object names appear (`pri.grab('block1')`).
_QUOTED = re.compile(r"""['"]([A-Za-z_][A-Za-z0-9_]*)['"]""")


def _owners(names: Callable[[SceneSpec], Iterable[str]]) -> dict[str, str]:
    """Token -> the one scene that has it (tokens shared by scenes, like the mugs, tell nothing)."""
    seen: dict[str, set[str]] = {}
    for scene in scene_names():
        for token in names(load_scene(scene)):
            seen.setdefault(token, set()).add(scene)
    return {token: next(iter(s)) for token, s in seen.items() if len(s) == 1}


def _vote(tokens: Iterable[str], owners: Mapping[str, str]) -> str | None:
    counts = Counter(owners[t] for t in tokens if t in owners).most_common(2)
    if not counts or (len(counts) == 2 and counts[0][1] == counts[1][1]):
        return None
    return counts[0][0]


def detect_scene(raw: Sequence[Mapping[str, Any]]) -> str:
    """The scene an LDIP task list was written for, from its own object names.

    The first task that tells decides: its `scene` field, else the object keys of its
    `goal_pos` (`block1_goal` belongs to `partial`, `red_goal` to `observable`), else the object
    names quoted in its code. Names every scene has (the mugs) tell nothing; a list that names
    no scene's own objects is `observable`.

    Args:
        raw: the tasks as read from the JSON file (dicts with `goal_pos`, `code`, ...).

    Returns:
        A scene name `load_scene` accepts.
    """
    known = set(scene_names())
    goal_owner = _owners(lambda spec: (o.goal_key for o in spec.objects if o.goal_key))
    name_owner = _owners(lambda spec: spec.all_names())
    for t in raw:
        scene = t.get("scene")
        if isinstance(scene, str) and scene in known:
            return scene
        gp = t.get("goal_pos")
        keys = json.loads(gp) if isinstance(gp, str) and gp else gp
        if isinstance(keys, Mapping) and (hit := _vote(keys, goal_owner)) is not None:
            return hit
        code = t.get("code")
        if isinstance(code, str) and (hit := _vote(_QUOTED.findall(code), name_owner)):
            return hit
    return "observable"


@dataclass(frozen=True, slots=True)
class LdipTask:
    """One task of an LDIP file."""

    index: int
    instruction: str
    code: str
    goal: Goal | None
    family: str
    # Generated suites may place objects with a randomized layout (`triplebus bench generate
    # --layout-seed`); published files have none and use the scene file's layout.
    layout_seed: int | None = None


def _read_raw(path: str | Path) -> list[dict[str, Any]]:
    raw = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(raw, list):
        raise ValueError(f"{path}: expected a JSON list of tasks, got {type(raw).__name__}")
    return raw


def load_ldip(path: str | Path, scene: SceneSpec | None = None) -> list[LdipTask]:
    """Read an LDIP task file in place (JSON list of instruction / code / goal_pos)."""
    raw = _read_raw(path)
    tasks = []
    for i, t in enumerate(raw):
        names = scene.goal_key_to_name() if scene is not None else None
        goal = parse_goal(t["goal_pos"], names) if t.get("goal_pos") else None
        tasks.append(
            LdipTask(
                index=i,
                instruction=t["instruction"],
                code=strip_fence(t.get("code", "")),
                goal=goal,
                family=classify_family(t["instruction"]),
                layout_seed=t.get("layout_seed"),
            )
        )
    return tasks


def goal_to_ldip(state: WorldState, scene: SceneSpec) -> str:
    """A reached state as an LDIP `goal_pos` JSON string (blocks only; mugs are not scored)."""
    out: dict[str, Any] = {
        "gripper_pos": list(state.gripper_pos),
        "gripper_state": state.gripper_state,
    }
    for o in scene.objects:
        if o.goal_key:
            out[o.goal_key] = list(state.objects[o.name].position)
    return json.dumps(out)


@dataclass(frozen=True, slots=True)
class TaskRun:
    """One re-grounded task: execution outcome and the distance to the published goal."""

    task: LdipTask
    outcome: Outcome
    fidelity_l1: float | None
    fidelity_l2: float | None
    chained_l1: float | None = None  # after running the previous task without a reset


@dataclass
class RegroundReport:
    """Everything `reground` measured."""

    path: str
    scene: str
    workers: int
    runs: list[TaskRun]
    wall_time_s: float
    chained: list[int] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.runs)

    @property
    def n_executed(self) -> int:
        return sum(1 for r in self.runs if r.outcome.ok)

    def fidelity(self, runs: Sequence[TaskRun] | None = None) -> dict[str, float | int]:
        """Our goals vs the published ones: share within the success threshold, mean and
        median L1 error (published metric), mean L2 error."""
        rs = [r for r in (self.runs if runs is None else runs) if r.fidelity_l1 is not None]
        l1 = [r.fidelity_l1 for r in rs if r.fidelity_l1 is not None]
        l2 = [r.fidelity_l2 for r in rs if r.fidelity_l2 is not None]
        return {
            "n": len(rs),
            "match_rate": sum(1 for e in l1 if is_success(e)) / len(l1) if l1 else 0.0,
            "mean_l1": statistics.fmean(l1) if l1 else 0.0,
            "median_l1": statistics.median(l1) if l1 else 0.0,
            "mean_l2": statistics.fmean(l2) if l2 else 0.0,
        }

    def per_family(self) -> dict[str, dict[str, float | int]]:
        return {
            fam: self.fidelity([r for r in self.runs if r.task.family == fam])
            for fam in FAMILIES
            if any(r.task.family == fam for r in self.runs)
        }

    def as_dict(self) -> dict[str, Any]:
        """The figures as one JSON-able dict."""
        walls = [r.outcome.wall_time_s for r in self.runs]
        return {
            "file": self.path,
            "scene": self.scene,
            "workers": self.workers,
            "tasks": self.n,
            "executed": self.n_executed,
            "execute_rate": self.n_executed / self.n if self.n else 0.0,
            "failures": [
                {
                    "index": r.task.index,
                    "kind": r.outcome.error_kind,
                    "message": r.outcome.error_message,
                    "line": r.outcome.error_line,
                }
                for r in self.runs
                if not r.outcome.ok
            ],
            "fidelity": self.fidelity(),
            "fidelity_per_family": self.per_family(),
            "chained": [
                {"index": r.task.index, "reset_l1": r.fidelity_l1, "chained_l1": r.chained_l1}
                for r in self.runs
                if r.task.index in self.chained
            ],
            "wall_time_s": self.wall_time_s,
            "task_wall_mean_s": statistics.fmean(walls) if walls else 0.0,
            "task_wall_max_s": max(walls) if walls else 0.0,
            "sim_time_total_s": sum(r.outcome.sim_time_s for r in self.runs),
        }

    def write_goals(self, out: str | Path) -> None:
        """Write an LDIP-format file with our re-grounded goals (plus diagnostics)."""
        scene = load_scene(self.scene)
        rows = []
        for r in self.runs:
            state = r.outcome.final_state
            rows.append(
                {
                    "instruction": r.task.instruction,
                    "code": f"```python\n{r.task.code}```",
                    "goal_pos": goal_to_ldip(state, scene) if state is not None else "",
                    "executed": r.outcome.ok,
                    "error_kind": r.outcome.error_kind,
                    "published_goal_error_l1": r.fidelity_l1,
                    "family": r.task.family,
                }
            )
        Path(out).write_text(json.dumps(rows, indent=1), encoding="utf-8")


def _score(state: WorldState | None, goal: Goal | None) -> tuple[float | None, float | None]:
    if state is None or goal is None:
        return None, None
    ours = goal_from_state(state, goal.objects)
    return state_error(ours, goal, norm="l1"), state_error(ours, goal, norm="l2")


def _check_goals(path: str | Path, tasks: Sequence[LdipTask], spec: SceneSpec) -> None:
    for t in tasks:
        missing = sorted(set(t.goal.objects) - set(spec.names)) if t.goal is not None else []
        if missing:
            detected = detect_scene(_read_raw(path))
            raise SimError(
                f"{path}: task {t.index}'s goal scores {', '.join(missing)}, which the "
                f"{spec.name!r} scene does not have (it has {', '.join(spec.names)}). Leave "
                f"the scene out (no --scene) to use the one detected from the file's object "
                f"names ({detected!r}), or name the scene the file was written for."
            )


def reground(
    path: str | Path,
    *,
    scene: str | None = None,
    workers: int = 2,
    chain: Sequence[int] = (),
    timeout_s: float = 60.0,
    pool: SandboxPool | None = None,
    on_done: Callable[[TaskRun], None] | None = None,
) -> RegroundReport:
    """Execute every reference code of an LDIP file (each from a reset scene).

    Args:
        path: the task file, read in place.
        scene: scene the codes run in; default `detect_scene` of the file.
        workers: sandbox processes in parallel (ignored when `pool` is given).
        chain: task indices also run right after their predecessor without a reset (their
            published goal depends on the previous arm pose); reported as `chained_l1`.
        timeout_s: per-task budget.
        pool: an already started pool to use.
        on_done: called after each task (progress display).

    Raises:
        SimError: a published goal scores an object the scene does not have.
    """
    name = detect_scene(_read_raw(path)) if scene is None else scene
    spec = load_scene(name)
    tasks = load_ldip(path, spec)
    _check_goals(path, tasks, spec)
    own = pool is None
    box_pool = SandboxPool(workers) if pool is None else pool
    t0 = time.perf_counter()
    try:
        if own:
            box_pool.start()

        def run(task: LdipTask) -> TaskRun:
            with box_pool.acquire() as box:
                outcome = box.execute(
                    task.code, scene=name, layout_seed=task.layout_seed, timeout_s=timeout_s
                )
                chained = None
                if task.index in chain and task.index > 0:
                    chained = _run_chained(box, tasks[task.index - 1], task, name, timeout_s)
            l1, l2 = _score(outcome.final_state, task.goal)
            result = TaskRun(task, outcome, l1, l2, chained)
            if on_done is not None:
                on_done(result)
            return result

        with ThreadPoolExecutor(max_workers=len(box_pool.sandboxes)) as ex:
            runs = list(ex.map(run, tasks))
    finally:
        if own:
            box_pool.close()
    return RegroundReport(
        path=str(path),
        scene=name,
        workers=len(box_pool.sandboxes),
        runs=runs,
        wall_time_s=time.perf_counter() - t0,
        chained=[i for i in chain if 0 < i < len(tasks)],
    )


def _run_chained(
    box: Sandbox, prev: LdipTask, task: LdipTask, scene: str, timeout_s: float
) -> float | None:
    first = box.execute(prev.code, scene=scene, layout_seed=prev.layout_seed, timeout_s=timeout_s)
    if not first.ok:
        return None
    second = box.execute(task.code, scene=scene, reset=False, timeout_s=timeout_s)
    return _score(second.final_state, task.goal)[0]
