"""Persistence, versioning and the embedding cache of the SQLite store."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

import pytest
from triplebus.schemas import ApiDef, Demonstration
from triplebus.services.library import HashEmbedder, Library, StoreError, load_seed

STACK_API = ApiDef(
    name="stack_object_on_object",
    signature="stack_object_on_object(top: str, base: str) -> None",
    doc="Pick up `top` and release it above `base`.",
    source=(
        "def stack_object_on_object(top, base):\n"
        "    pri.grab(top)\n"
        "    pos, quat = pri.get_obj_pose(base)\n"
        "    lift = 0.15 if base.endswith('_mug') else 0.1\n"
        "    pri.move(pos + np.array([0.0, 0.0, lift]), quat)\n"
        "    pri.gripper_ctrl('open')\n"
    ),
    builtin=False,
)


def test_new_store_is_seeded_as_version_one(hash_lib: Library) -> None:
    seed = load_seed()
    assert hash_lib.version == 1
    assert [d.id for d in hash_lib.demos()] == [d.id for d in seed.demos]
    assert [a.name for a in hash_lib.apis()] == [a.name for a in seed.apis]
    assert all(a.builtin for a in hash_lib.apis())


def test_content_survives_reopen(db_path: Path) -> None:
    emb = HashEmbedder()
    with Library.open(db_path, emb) as lib:
        lib.append(api=STACK_API)
        demo = Demonstration(
            id="", task="stack red_block on blue_block",
            code="stack_object_on_object('red_block', 'blue_block')\npri.reset_robot()",
        )  # fmt: skip
        change = lib.append(demo=demo, delete_similar=False)
        before = (lib.version, lib.demos(), lib.apis())
    assert change.added == ["demo:learned-3"]
    with Library.open(db_path, emb) as again:
        assert (again.version, again.demos(), again.apis()) == before
        assert again.apis()[-1] == STACK_API
        hit = again.retrieve(["stack red_block on blue_block"], k=1)[0]
        assert hit.demo.id == "learned-3" and hit.score == pytest.approx(1.0, abs=1e-5)


def test_reopen_uses_cached_embeddings(db_path: Path, counting: Any) -> None:
    first = counting(HashEmbedder())
    Library.open(db_path, first).close()
    assert first.encoded == len(load_seed().demos)
    second = counting(HashEmbedder())
    with Library.open(db_path, second) as lib:
        lib.retrieve(["open the gripper"])
    assert second.encoded == 1  # the query only


def test_other_embedder_reencodes_once_and_caches(db_path: Path, counting: Any) -> None:
    Library.open(db_path, HashEmbedder(256)).close()
    other = counting(HashEmbedder(64))
    Library.open(db_path, other).close()
    n = len(load_seed().demos)
    assert other.encoded == n
    third = counting(HashEmbedder(64))
    Library.open(db_path, third).close()
    assert third.encoded == 0


def test_every_change_is_a_version_with_its_log(hash_lib: Library) -> None:
    v0 = hash_lib.version
    c1 = hash_lib.append(api=STACK_API)
    c2 = hash_lib.delete("seed-gripper-open")
    c3 = hash_lib.reset()
    assert [c1.version, c2.version, c3.version] == [v0 + 1, v0 + 2, v0 + 3]
    assert c1.added == ["api:stack_object_on_object"] and c1.deleted == []
    assert c2.deleted == ["demo:seed-gripper-open"]
    # Deleted items keep their full content in the change log.
    ((op, kind, key, payload),) = hash_lib.store.changes(c2.version)
    assert (op, kind, key) == ("delete", "demo", "seed-gripper-open")
    assert json.loads(payload)["code"] == "pri.gripper_ctrl('open')"
    assert "api:stack_object_on_object" in c3.deleted
    assert [h.version for h in hash_lib.history()] == [4, 3, 2, 1]
    assert len(hash_lib.demos()) == len(load_seed().demos)
    assert "stack_object_on_object" not in [a.name for a in hash_lib.apis()]


def test_identical_reappend_is_a_noop(hash_lib: Library) -> None:
    first = hash_lib.append(api=STACK_API)
    again = hash_lib.append(api=STACK_API)
    assert again.version == first.version and again.added == [] and again.deleted == []
    assert hash_lib.version == first.version


def test_unseeded_library_has_builtins_but_no_demos(db_path: Path) -> None:
    with Library.open(db_path, HashEmbedder(), seed=False) as lib:
        assert lib.demos() == []
        assert len(lib.apis()) == len(load_seed().apis)
        assert lib.retrieve(["open the gripper"]) == []


def test_foreign_schema_is_refused(db_path: Path) -> None:
    Library.open(db_path, HashEmbedder()).close()
    with sqlite3.connect(db_path) as db:
        db.execute("UPDATE meta SET value='99' WHERE key='schema'")
    with pytest.raises(StoreError, match="schema 99"):
        Library.open(db_path, HashEmbedder())
