"""A recorded episode re-runs offline from its own log and produces the same messages.

Run 1: the full pipeline with the `rules` backend, recorded to MCAP. Run 2: a fresh
deployment whose three LLM roles use the `replay` backend on run 1's log. Every topic's
payload sequence must match, ids and times excluded, and the labels that name which backend
answered (they are meant to differ: `rules:rules-v1` vs `replay:rules-v1`).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import pytest
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub, submit
from triplebus.services.recorder import DEFAULT_IGNORE, compare_payloads, read_messages

pytestmark = pytest.mark.slow

INSTRUCTIONS = [
    "Stack the banana-colored block on the night-colored mug.",
    "Put the sky colored block on top of the grass colored block.",
]
ROLES = ("recorder", "sim", "library", "simplifier", "solver", "summarizer", "supervisor")


def _run(run_dir: Path, sets: dict[str, list[str]]) -> Path:
    cfg = DeploymentConfig(
        ns="rp", hub=free_hub(), run_dir=str(run_dir), processes=[ProcSpec(role=r) for r in ROLES]
    )
    dep = Deployment(cfg, sets)
    with dep.controller() as node:
        dep.start()
        try:
            dep.wait_ready(node)
            for i, text in enumerate(INSTRUCTIONS):
                res = submit(node, text, task_id=f"task-{i}", timeout=120)
                assert res.outcome == "executed", res
        finally:
            dep.stop()
    (mcap,) = sorted(run_dir.glob("*.mcap"))
    return mcap


def _by_topic(mcap: Path) -> dict[str, list[object]]:
    out: dict[str, list[object]] = defaultdict(list)
    seen: set[tuple[str, str]] = set()
    for key, _, msg in read_messages(mcap):
        # Episode traffic only: start-up announcements (a LibraryVersion, heartbeats) race
        # the recorder's own start and are not part of an episode.
        if key.startswith("_recorder/") or not msg.header.episode_id:  # type: ignore[attr-defined]
            continue
        # A message re-delivered with the same id (a request re-sent after a false death
        # alarm on a loaded host, answered from the reply cache) is one message, not two.
        ident = (key, msg.header.msg_id)  # type: ignore[attr-defined]
        if ident in seen:
            continue
        seen.add(ident)
        out[key].append(msg)
    return out


def _brief(msg: object) -> str:
    import msgspec

    d = msgspec.to_builtins(msg)
    d.pop("header", None)
    return str(d)[:300]


def test_recorded_episodes_replay_offline_to_the_same_messages(tmp_path: Path) -> None:
    first = _run(tmp_path / "live", {})
    replay = ["model.backend=replay", f"model.replay_file={first}", "model.model=replay"]
    second = _run(
        tmp_path / "replayed", {r: replay for r in ("simplifier", "solver", "summarizer")}
    )
    a, b = _by_topic(first), _by_topic(second)
    assert set(a) == set(b)
    assert any("/llm/solver/" in k for k in a) and any("/rpc/sim/" in k for k in a)
    backends = {m.backend for k, msgs in b.items() if "/llm/" in k for m in msgs}  # type: ignore[attr-defined]
    assert backends == {"replay"}, backends  # no model and no rules planner answered run 2
    ignore = DEFAULT_IGNORE | {"model", "models", "backend"}
    for key in sorted(a):
        cmp = compare_payloads(a[key], b[key], ignore=ignore)
        assert cmp.equal, (
            key,
            cmp.differences[:5],
            [_brief(m) for m in a[key]],
            [_brief(m) for m in b[key]],
        )
        assert cmp.compared == len(a[key]) > 0
