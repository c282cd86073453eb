"""`LibraryHandler` round trips, alone and behind a `FakeBus`."""

from __future__ import annotations

from typing import Any

import msgspec
import pytest
from triplebus.runtime import FakeNetwork, RemoteError
from triplebus.schemas import (
    ApiDef,
    Demonstration,
    LibraryAppend,
    LibraryUpdate,
    LibraryVersion,
    LibraryVersionRequest,
    RetrieveRequest,
    RetrieveResult,
    SceneObservation,
    SimplifyRequest,
    topics,
)
from triplebus.services.library import BadRequest, Library, LibraryHandler

API = ApiDef(
    name="put_in_mug",
    signature="put_in_mug(obj: str, mug: str) -> None",
    doc="Drop `obj` into `mug`.",
    source=(
        "def put_in_mug(obj, mug):\n"
        "    pri.grab(obj)\n"
        "    pos, quat = pri.get_obj_pose(mug)\n"
        "    pri.move(pos + np.array([0.0, 0.0, 0.15]), quat)\n"
        "    pri.gripper_ctrl('open')\n"
    ),
    builtin=False,
)
DEMO = Demonstration(
    id="", task="put blue_block in white_mug",
    code="pri.put_in_mug('blue_block', 'white_mug')\npri.reset_robot()",
)  # fmt: skip


def _roundtrip(msg: Any, tp: Any) -> Any:
    return msgspec.json.decode(msgspec.json.encode(msg), type=tp)


def test_retrieve(hash_lib: Library) -> None:
    h = LibraryHandler(hash_lib)
    req = RetrieveRequest(header=h.header(), queries=["put blue_block in white_mug"], k=2)
    rep = h.handle(req)
    assert isinstance(rep, RetrieveResult)
    assert rep.header.parent_id == req.header.msg_id
    assert rep.demos[0].id == "seed-put-in-mug" and len(rep.demos) == len(rep.scores) == 2
    # only what was learned travels (a fresh library has learned nothing yet)
    assert rep.apis == [a for a in hash_lib.apis() if not a.builtin] == []
    assert rep.library_version == hash_lib.version
    assert _roundtrip(rep, topics.rpc_reply("default", "library", "x").type) == rep


def test_k_zero_uses_the_default(hash_lib: Library) -> None:
    h = LibraryHandler(hash_lib, default_k=1)
    rep = h.handle(RetrieveRequest(header=h.header(), queries=["open the gripper"], k=0))
    assert len(rep.demos) == 1


def test_append_then_retrieve_lists_the_learned_api(hash_lib: Library) -> None:
    published: list[LibraryUpdate] = []
    h = LibraryHandler(hash_lib, on_update=published.append)
    rep = h.handle(LibraryAppend(header=h.header(), api=API, demo=DEMO))
    assert isinstance(rep, LibraryUpdate) and published == [rep]
    assert rep.version == 2 and rep.added == ["api:put_in_mug", "demo:learned-2"]
    assert "demo:seed-put-in-mug" in rep.deleted  # same task, similarity 1.0
    res = h.handle(RetrieveRequest(header=h.header(), queries=["put blue_block in white_mug"]))
    assert res.demos[0].id == "learned-2" and res.library_version == 2
    assert res.apis[-1] == API
    # A retried append changes nothing and publishes nothing.
    again = h.handle(LibraryAppend(header=h.header(), api=API, demo=DEMO))
    assert again.version == 2 and again.added == [] and len(published) == 1


def test_version(hash_lib: Library) -> None:
    h = LibraryHandler(hash_lib)
    rep = h.handle(LibraryVersionRequest(header=h.header()))
    assert isinstance(rep, LibraryVersion)
    assert (rep.version, rep.n_demos, rep.n_apis) == (1, len(hash_lib.demos()), 8)
    assert "get_obj_mass" in rep.apis and "move_gripper_orientation" not in rep.apis


def test_wrong_request_type(hash_lib: Library) -> None:
    h = LibraryHandler(hash_lib)
    req = SimplifyRequest(
        header=h.header(), instruction="x", scene=SceneObservation(header=h.header(), scene="o")
    )
    with pytest.raises(BadRequest, match="SimplifyRequest"):
        h.handle(req)


def test_over_a_fake_bus(hash_lib: Library) -> None:
    net = FakeNetwork()
    server, client = net.node("library", "lib-1"), net.node("supervisor", "sup-1")
    updates: list[Any] = []
    client.subscribe(topics.library_update("default"), updates.append)
    h = LibraryHandler(
        hash_lib,
        header=server.header,
        on_update=lambda u: server.publish(topics.library_update(server.ns), u),
    )
    server.serve(h.handle)
    rep = client.request(
        "library", RetrieveRequest(header=client.header(), queries=["close the gripper"], k=1),
        timeout=5.0,
    )  # fmt: skip
    assert isinstance(rep, RetrieveResult) and rep.demos[0].id == "seed-gripper-close"
    upd = client.request("library", LibraryAppend(header=client.header(), api=API), timeout=5.0)
    assert isinstance(upd, LibraryUpdate) and updates == [upd]
    bad = LibraryAppend(header=client.header(), api=msgspec.structs.replace(API, name="grab"))
    with pytest.raises(RemoteError, match="ApiRejected"):
        client.request("library", bad, timeout=5.0)
