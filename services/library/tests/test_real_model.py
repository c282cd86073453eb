"""Retrieval quality and embedder behaviour with the real all-MiniLM-L6-v2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from triplebus.schemas import ApiDef, Demonstration
from triplebus.services.library import Library, MiniLMEmbedder, bench_retrieval, load_seed
from triplebus.services.library._embed import _ONE_BY_ONE_MAX

FAMILY = load_seed().families


def _top_families(lib: Library, query: str, k: int = 3) -> list[str]:
    return [FAMILY[h.demo.id] for h in lib.retrieve([query], k=k)]


def _reference(minilm: MiniLMEmbedder, texts: list[str]) -> np.ndarray:
    """sentence-transformers' own pipeline (tokenise, pad, BERT, Pooling, Normalize)."""
    out = minilm._model.encode(texts, convert_to_numpy=True, normalize_embeddings=True)
    return np.asarray(out, dtype=np.float32)


def test_embeddings_are_unit_length_and_fast_path_matches_encode(minilm: MiniLMEmbedder) -> None:
    texts = ["stack red_block on blue_block", "open the gripper", "pick up the lightest block"]
    long = "place the block 0.2 m left of the mug and then " * 40  # truncated to 256 tokens
    texts.append(long)
    batch = minilm.encode(texts)
    assert batch.shape == (4, 384) and batch.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(batch, axis=1), 1.0, atol=1e-5)
    # Single texts and small batches take the ONNX Runtime path; it must agree with
    # sentence-transformers' padded batch pipeline.
    assert minilm.query_path == "onnx"
    want = _reference(minilm, texts)
    np.testing.assert_allclose(batch, want, atol=1e-5)
    for i, t in enumerate(texts):
        np.testing.assert_allclose(minilm.encode([t])[0], want[i], atol=1e-5)
    # Beyond the one-by-one limit a batch goes through sentence-transformers itself.
    many = [f"pick up block number {i}" for i in range(_ONE_BY_ONE_MAX + 1)]
    np.testing.assert_allclose(minilm.encode(many), _reference(minilm, many), atol=1e-6)
    np.testing.assert_allclose(minilm.encode(many[:1])[0], _reference(minilm, many)[0], atol=1e-5)


def test_stacking_query_retrieves_stacking_demos_first(real_lib: Library) -> None:
    fams = _top_families(real_lib, "stack blue_block on red_block")
    assert fams[0] in {"stack_block", "stack_mug"}
    assert fams[:2] == ["stack_block", "stack_block"]
    assert _top_families(real_lib, "stack red_block on black_mug")[0] == "stack_mug"


@pytest.mark.parametrize(
    ("query", "family"),
    [
        ("open the gripper", "gripper"),
        ("move the gripper 0.3 m forward", "gripper_relative"),
        (
            "move the gripper 0.1 m to the right of the user who is facing the robot",
            "gripper_relative",
        ),
        ("move the gripper 0.2 m above red_block", "object_relative"),
        ("pick up the block closest to red_block", "pick_up"),
        ("place yellow_block 0.12 m left of blue_block", "place_next_to"),
        ("place green_block in the middle of red_block and blue_block", "place_middle"),
        ("put red_block in black_mug", "mug"),
        ("pick up the heaviest movable block", "mass"),
        ("pick up orange_block", "cannot"),
    ],
)
def test_each_family_retrieves_its_own_demos(real_lib: Library, query: str, family: str) -> None:
    assert family in _top_families(real_lib, query, k=2), real_lib.retrieve([query], k=3)


def test_multi_query_request_covers_every_minimal_task(real_lib: Library) -> None:
    tasks = ["stack blue_block on green_block", "put red_block in white_mug", "open the gripper"]
    hits = real_lib.retrieve(tasks, k=2)
    found = {FAMILY[h.demo.id] for h in hits}
    assert {"stack_block", "mug", "gripper"} <= found
    assert len(hits) == len({h.demo.id for h in hits}) <= 6
    assert [h.score for h in hits] == sorted((h.score for h in hits), reverse=True)


def test_learned_stack_demo_replaces_similar_seed_demos(
    tmp_path: Path, minilm: MiniLMEmbedder
) -> None:
    api = ApiDef(
        name="stack_object_on_object",
        signature="stack_object_on_object(top: str, base: str) -> None",
        doc="Pick up `top` and drop it onto `base`.",
        source=(
            "def stack_object_on_object(top, base):\n"
            "    pri.grab(top)\n"
            "    pos, quat = pri.get_obj_pose(base)\n"
            "    pri.move(pos + np.array([0.0, 0.0, 0.15 if 'mug' in base else 0.1]), quat)\n"
            "    pri.gripper_ctrl('open')\n"
        ),
        builtin=False,
    )
    demo = Demonstration(
        id="", task="stack red_block on blue_block",
        code="pri.stack_object_on_object('red_block', 'blue_block')\npri.reset_robot()",
    )  # fmt: skip
    with Library.open(tmp_path / "l.sqlite", minilm, threshold=0.9) as lib:
        expected = {f"demo:{h.demo.id}" for h in lib.similar(demo.task)}
        change = lib.append(api=api, demo=demo)
        assert set(change.deleted) == expected and "demo:seed-stack-on-block" in expected
        assert not any(FAMILY[d.id] == "mug" for d in lib.demos() if f"demo:{d.id}" in expected)
        # MiniLM weighs object names heavily: a stack with other objects is < 0.9 and stays.
        assert "demo:seed-stack-on-mug" not in change.deleted
        top = lib.retrieve(["stack red_block on blue_block"], k=1)[0].demo
        assert top.apis == ["stack_object_on_object", "reset_robot"]


def test_bench_retrieval_reports_latency(minilm: MiniLMEmbedder) -> None:
    r = bench_retrieval(n_demos=60, n_queries=15, embedder=minilm)
    assert r["n_demos"] == 60 and r["n_queries"] == 15 and r["embedder"] == "all-MiniLM-L6-v2"
    assert 0 < r["p50_ms"] <= r["p95_ms"] <= r["p99_ms"] <= r["max_ms"]
    # The search alone is part of each timed retrieval (embedding the query is the rest).
    assert r["search_p50_ms"] > 0
    assert r["query_path"] == minilm.query_path == "onnx"


def test_without_onnxruntime_single_queries_run_eager_and_agree(
    minilm: MiniLMEmbedder, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    # A broken or missing ONNX Runtime must cost speed, not correctness: the loader logs why
    # and the embedder encodes single queries with the eager encoder.
    import sys

    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import now raises ImportError
    with caplog.at_level("WARNING", logger="triplebus.library"):
        assert minilm._onnx_direct_path() is None
    assert "ONNX Runtime" in caplog.text
    monkeypatch.setattr(minilm, "_onnx", None)
    assert minilm.query_path == "eager"
    texts = ["stack red_block on blue_block", "open the gripper"]
    want = _reference(minilm, texts)
    np.testing.assert_allclose(minilm.encode(texts), want, atol=1e-6)  # a batch: torch's
    for i, t in enumerate(texts):
        np.testing.assert_allclose(minilm.encode([t])[0], want[i], atol=1e-5)
