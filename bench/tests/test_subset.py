"""Which tasks a run takes: the stratified subset (`--per-level N --seed S`) and the plain
order (`--seed`, `--limit`)."""

from __future__ import annotations

import random
from collections import Counter
from pathlib import Path

import pytest
from triplebus.bench.levels import LEVELS
from triplebus.bench.subset import select, stratified, task_levels

# 3 tasks at level 1, 5 at level 2, 2 at level 4, 4 at level 7, shuffled.
LEVELS_OF = [1] * 3 + [2] * 5 + [4] * 2 + [7] * 4
random.Random(1).shuffle(LEVELS_OF)


def test_the_same_number_of_tasks_from_every_level_present() -> None:
    sel = stratified(LEVELS_OF, 2, seed=5)
    assert sorted(sel.by_level) == [1, 2, 4, 7]
    assert Counter(LEVELS_OF[i] for i in sel.order) == {1: 2, 2: 2, 4: 2, 7: 2}
    assert len(set(sel.order)) == len(sel.order) == 8
    for lv, picked in sel.by_level.items():
        assert all(LEVELS_OF[i] == lv for i in picked)
    # The levels are interleaved: a run stopped half-way has as many tasks of each behind it.
    assert [LEVELS_OF[i] for i in sel.order] == [1, 2, 4, 7, 1, 2, 4, 7]
    assert "2 task(s) from each of levels 1, 2, 4, 7 (8 tasks), chosen with seed 5" in sel.how


def test_the_seed_decides_and_nothing_else() -> None:
    a, b = stratified(LEVELS_OF, 2, seed=5), stratified(LEVELS_OF, 2, seed=5)
    assert a == b
    others = {tuple(stratified(LEVELS_OF, 2, seed=s).order) for s in range(10)}
    assert len(others) > 1
    # A level's picks do not depend on the other levels: growing level 2's pool leaves the
    # tasks chosen at levels 1, 4 and 7 as they were.
    grown = [*LEVELS_OF, 2, 2, 2]
    c = stratified(grown, 2, seed=5)
    assert {lv: c.by_level[lv] for lv in (1, 4, 7)} == {lv: a.by_level[lv] for lv in (1, 4, 7)}


def test_a_level_with_too_few_tasks_is_refused_with_the_counts() -> None:
    with pytest.raises(ValueError, match=r"level\(s\) 4 have fewer tasks .*level 4: 2.*takes 2"):
        stratified(LEVELS_OF, 3, seed=0)
    with pytest.raises(ValueError, match="at least 1"):
        stratified(LEVELS_OF, 0, seed=0)


def test_select_without_levels_shuffles_and_cuts_as_before() -> None:
    assert select(5).order == [0, 1, 2, 3, 4]
    idx = list(range(20))
    random.Random(3).shuffle(idx)
    sel = select(20, seed=3, limit=4)
    assert sel.order == idx[:4]
    assert sel.how == "the first 4 tasks, shuffled with seed 3"
    assert select(20, limit=2).how == "the first 2 tasks, in file order"


def test_select_refuses_a_limit_on_a_stratified_subset() -> None:
    with pytest.raises(ValueError, match="do not combine"):
        select(len(LEVELS_OF), levels=LEVELS_OF, per_level=1, seed=0, limit=3)
    sel = select(len(LEVELS_OF), levels=LEVELS_OF, per_level=1)  # seed defaults to 0
    assert sel == stratified(LEVELS_OF, 1, seed=0)


def test_levels_of_the_shipped_file(ldip_file: Path) -> None:
    levels = task_levels(ldip_file)
    assert len(levels) == 20 and set(levels) == set(LEVELS)  # the fixture has every level
    sel = select(20, levels=levels, per_level=2, seed=15)
    assert len(sel.order) == 14 and Counter(levels[i] for i in sel.order) == dict.fromkeys(
        LEVELS, 2
    )
