"""Retrieval, merge policy and delete-by-similarity (with the deterministic embedder)."""

from __future__ import annotations

from pathlib import Path

import pytest
from triplebus.schemas import Demonstration
from triplebus.services.library import (
    BadRequest,
    DuplicateDemo,
    HashEmbedder,
    Library,
    UnknownDemo,
)


def _demo(task: str, did: str = "", code: str = "pri.reset_robot()") -> Demonstration:
    return Demonstration(id=did, task=task, code=code, source="learned")


@pytest.fixture
def empty(db_path: Path) -> Library:
    lib = Library.open(db_path, HashEmbedder(), seed=False, threshold=0.9)
    lib.add_many(
        [
            _demo("stack red_block on blue_block", "s1"),
            _demo("stack green_block on white_mug", "s2"),
            _demo("open the gripper", "g1"),
            _demo("close the gripper", "g2"),
            _demo("move the gripper 0.1 m left", "m1"),
        ]
    )
    return lib


def test_retrieve_orders_by_cosine(empty: Library) -> None:
    hits = empty.retrieve(["stack red_block on blue_block"], k=2)
    assert [h.demo.id for h in hits] == ["s1", "s2"]
    assert hits[0].score == pytest.approx(1.0, abs=1e-5) and hits[0].score > hits[1].score
    assert all(h.query == "stack red_block on blue_block" for h in hits)


def test_per_query_merge_dedupes_keeping_the_best_score(empty: Library) -> None:
    hits = empty.retrieve(["open the gripper now", "open the gripper"], k=1)
    assert [h.demo.id for h in hits] == ["g1"]
    assert hits[0].query == "open the gripper"
    assert hits[0].score == pytest.approx(1.0, abs=1e-5)


def test_per_query_returns_k_for_each_query_overall_caps_at_k(empty: Library) -> None:
    queries = ["stack red_block on blue_block", "move the gripper 0.1 m left"]
    per_query = empty.retrieve(queries, k=1)
    assert sorted(h.demo.id for h in per_query) == ["m1", "s1"]
    overall = empty.retrieve(queries, k=1, merge="overall")
    assert len(overall) == 1


def test_k_larger_than_library(empty: Library) -> None:
    assert len(empty.retrieve(["open the gripper"], k=50)) == 5


@pytest.mark.parametrize(
    ("queries", "k"), [([], 3), ([""], 3), (["  "], 3), (["open"], 0), (["open"], 101)]
)
def test_bad_retrieve_requests(empty: Library, queries: list[str], k: int) -> None:
    with pytest.raises(BadRequest):
        empty.retrieve(queries, k)


def test_append_deletes_only_demos_above_threshold(empty: Library) -> None:
    empty.threshold = 0.8
    new = _demo("stack the red_block on blue_block")
    sims = {h.demo.id: h.score for h in empty.retrieve([new.task], k=5)}
    assert sims["s1"] > 0.8 > sims["s2"]
    change = empty.append(demo=new)
    assert change.deleted == ["demo:s1"]
    assert [d.id for d in empty.demos()] == ["s2", "g1", "g2", "m1", change.added[0][5:]]
    # The in-memory index follows: the deleted demo is never retrieved again.
    assert "s1" not in [h.demo.id for h in empty.retrieve([new.task], k=5)]


def test_threshold_is_strict_and_configurable(db_path: Path) -> None:
    with Library.open(db_path, HashEmbedder(), seed=False, threshold=0.999) as lib:
        lib.add_many([_demo("open the gripper", "g1")])
        # Identical task: similarity 1.0 > 0.999, so the old one goes.
        assert lib.append(demo=_demo("open the gripper", "g1b")).deleted == ["demo:g1"]
        lib.threshold = 1.0
        assert lib.append(demo=_demo("open the gripper", "g1c")).deleted == []


def test_delete_similar_false_keeps_everything(empty: Library) -> None:
    again = _demo("stack red_block on blue_block", code="pri.grab('red_block')")
    change = empty.append(demo=again, delete_similar=False)
    assert change.deleted == [] and len(empty.demos()) == 6


def test_seed_demos_deleted_unless_protected(db_path: Path, tmp_path: Path) -> None:
    task = "stack blue_block on green_block"  # a seed task, verbatim
    with Library.open(db_path, HashEmbedder()) as lib:
        assert "demo:seed-stack-on-block" in lib.append(demo=_demo(task)).deleted
    with Library.open(tmp_path / "p.sqlite", HashEmbedder(), protect_seed=True) as lib:
        assert lib.append(demo=_demo(task)).deleted == []


def test_ids_assigned_and_duplicates_refused(empty: Library) -> None:
    change = empty.append(demo=_demo("put blue_block in white_mug"), delete_similar=False)
    assert change.added == [f"demo:learned-{change.version}"]
    with pytest.raises(DuplicateDemo):
        empty.append(demo=_demo("something else entirely", "s2"))
    # The identical demonstration again is a retry, not a duplicate.
    assert empty.append(demo=_demo("stack green_block on white_mug", "s2")).added == []


def test_nothing_to_append_and_empty_fields(empty: Library) -> None:
    with pytest.raises(BadRequest, match="neither"):
        empty.append()
    with pytest.raises(BadRequest, match="non-empty"):
        empty.append(demo=_demo("   "))


def test_delete_and_unknown_ids(empty: Library) -> None:
    change = empty.delete("g1")
    assert change.deleted == ["demo:g1"] and "g1" not in [d.id for d in empty.demos()]
    with pytest.raises(UnknownDemo, match="g1"):
        empty.delete("g1")
    assert [h.demo.id for h in empty.retrieve(["close the gripper"], k=1)] == ["g2"]


def test_similar(empty: Library) -> None:
    assert [h.demo.id for h in empty.similar("open the gripper", 0.99)] == ["g1"]
