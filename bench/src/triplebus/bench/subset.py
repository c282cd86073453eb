"""Which tasks of a file a run takes: all of them (optionally shuffled and cut by `--limit`),
or a stratified subset, the same number from every complexity level (`--per-level N`).

The stratified subset is chosen by `--seed S` alone: for each level present in the file (in
level order) ``random.Random(f"{S}/{level}").sample(<the level's task indices in file order>,
N)``. Each level draws from a generator of its own, so the tasks picked for one level do not
depend on how many tasks the other levels have. The run order interleaves the levels (the first
pick of every level, then the second of every level, ...), so a run stopped half-way has about
as many tasks of each level behind it. A level with fewer than N tasks is an error (the subset
would not be balanced); a level the file has no task of is not part of the subset.

LDIP1_v1 (224 tasks) has 27 / 65 / 30 / 54 / 5 / 11 / 32 tasks at levels 1..7, so
``--per-level 5`` (35 tasks) is the largest balanced subset of it.

The indices (0-based positions in the file, as in ``results.jsonl``) are written to the run's
``options.json`` when the run starts, and a resumed run keeps them even if the level rules
change later.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from triplebus.bench.levels import complexity

__all__ = ["Selection", "select", "stratified", "task_levels"]


def task_levels(path: str | Path) -> list[int]:
    """The complexity level of every task of an LDIP-format file, in file order (the same
    levels the runner reports: `triplebus.bench.levels.complexity` of instruction and code)."""
    from triplebus.services.sim.reground import load_ldip

    return [complexity(t.instruction, t.code).level for t in load_ldip(path)]


@dataclass(frozen=True)
class Selection:
    """The tasks of a run in run order, and how they were chosen."""

    order: list[int]
    how: str  # one line for reports
    per_level: int | None = None
    seed: int | None = None
    by_level: dict[int, list[int]] = field(default_factory=dict)  # stratified only


def stratified(levels: Sequence[int], per_level: int, seed: int) -> Selection:
    """`per_level` tasks of every level present in `levels` (one level per task), chosen by
    `seed` (module docstring).

    Raises:
        ValueError: `per_level` < 1, or a level has fewer than `per_level` tasks.
    """
    if per_level < 1:
        raise ValueError(f"--per-level {per_level}: give at least 1")
    pools: dict[int, list[int]] = {}
    for i, lv in enumerate(levels):
        pools.setdefault(lv, []).append(i)
    short = {lv: len(p) for lv, p in sorted(pools.items()) if len(p) < per_level}
    if short:
        counts = ", ".join(f"level {lv}: {len(p)}" for lv, p in sorted(pools.items()))
        raise ValueError(
            f"--per-level {per_level}: level(s) {', '.join(map(str, short))} have fewer tasks "
            f"({counts}); the largest balanced subset takes {min(len(p) for p in pools.values())}"
            " per level"
        )
    by_level = {
        lv: random.Random(f"{seed}/{lv}").sample(pools[lv], per_level) for lv in sorted(pools)
    }
    order = [by_level[lv][k] for k in range(per_level) for lv in sorted(by_level)]
    how = (
        f"stratified: {per_level} task(s) from each of levels "
        f"{', '.join(map(str, sorted(by_level)))} ({len(order)} tasks), chosen with seed {seed}"
    )
    return Selection(order=order, how=how, per_level=per_level, seed=seed, by_level=by_level)


def select(
    n_tasks: int,
    *,
    levels: Sequence[int] | None = None,
    per_level: int | None = None,
    seed: int | None = None,
    limit: int | None = None,
) -> Selection:
    """The run order of a file of `n_tasks` tasks.

    Without `per_level`: file order, or shuffled by `seed`, then the first `limit`. With it:
    `stratified(levels, per_level, seed or 0)`; `limit` cannot be combined with it (a cut
    would unbalance the levels).

    Raises:
        ValueError: `per_level` with `limit`, or without `levels`; see `stratified`.
    """
    if per_level is not None:
        if limit:
            raise ValueError("--per-level and --limit do not combine: the cut would unbalance "
                             "the levels; give a smaller --per-level")  # fmt: skip
        if levels is None or len(levels) != n_tasks:
            raise ValueError("a stratified subset needs the level of every task")
        return stratified(levels, per_level, 0 if seed is None else seed)
    idx = list(range(n_tasks))
    if seed is not None:
        random.Random(seed).shuffle(idx)
    if limit:
        idx = idx[:limit]
    which = f"the first {len(idx)} tasks" if limit else "every task"
    order = f"shuffled with seed {seed}" if seed is not None else "in file order"
    return Selection(order=idx, how=f"{which}, {order}", seed=seed)
