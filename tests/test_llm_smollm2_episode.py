"""Every LLM role on a real model: SmolLM2-135M served by `triplebus-llm`, no mock.

One deployment, recorded to MCAP: episodes start on the offline `rules` backend; while they
run, the three LLM roles are hot-swapped to the model service (named by its instance, not
by a URL), and later episodes run with every role on SmolLM2. Whatever the model writes is
executed or refused with a typed error; nothing crashes or hangs; every result arrives
exactly once. Then a second deployment, with the `replay` backend on that log and no model,
reproduces every episode's messages offline.

The first run syncs the locked `llm-engine` group, which builds llama.cpp (tests/llm_engine.py);
the timeout covers the test body, not that one-time build.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import pytest
from llm_engine import MODEL_NAME, engine
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub, submit
from triplebus.schemas import (
    EpisodeResult,
    LLMExchange,
    ModelConfig,
    RoleConfig,
    RoleConfigAck,
    RpcError,
    topics,
)
from triplebus.services.recorder import DEFAULT_IGNORE, compare_payloads, read_messages

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300, func_only=True)]

LLM_ROLES = ("simplifier", "solver", "summarizer")
ROLES = ("recorder", "sim", "library", "llm", *LLM_ROLES, "supervisor")
INSTRUCTIONS = [
    "Put the sky colored block on top of the grass colored block.",
    "Stack the banana-colored block on the night-colored mug.",
    "Move the gripper 0.05m over the blue block.",
]
# Small budgets keep an episode on a 2-core machine within seconds: at most 2 attempts of
# 1 generation each, 192 tokens per answer.
SMOLLM2 = ModelConfig(
    backend="openai",
    model=MODEL_NAME,
    service="llm-0",
    max_tokens=192,
    timeout_s=90.0,
    retries=0,
    json_schema=True,
    json_format="json_object",
)
NS = "smol"


def _deployment(run_dir: Path, sets: dict[str, list[str]], roles: tuple[str, ...]) -> Deployment:
    cfg = DeploymentConfig(
        ns=NS, hub=free_hub(), run_dir=str(run_dir), processes=[ProcSpec(role=r) for r in roles]
    )
    common = {"supervisor": ["max_attempts=2"], "solver": ["check_attempts=1"]}
    return Deployment(cfg, {r: [*common.get(r, []), *sets.get(r, [])] for r in roles})


def _episode_traffic(mcap: Path) -> dict[str, list[object]]:
    out: dict[str, list[object]] = defaultdict(list)
    seen: set[tuple[str, str]] = set()
    for key, _, msg in read_messages(mcap):
        if key.startswith("_recorder/") or not msg.header.episode_id:  # type: ignore[attr-defined]
            continue
        ident = (key, msg.header.msg_id)  # type: ignore[attr-defined]
        if ident not in seen:
            seen.add(ident)
            out[key].append(msg)
    return out


def test_every_role_on_smollm2_hot_swapped_recorded_and_replayed(tmp_path: Path) -> None:
    smol = engine()
    llm_sets = [f"model_file={smol.model_file}", f"model_name={MODEL_NAME}",
                f"python={smol.python}", "n_ctx=4096"]  # fmt: skip
    dep = _deployment(tmp_path / "live", {"llm": llm_sets}, ROLES)
    results: list[tuple[EpisodeResult, bool]] = []
    failures: list[Exception] = []
    counts: Counter[str] = Counter()
    acks: dict[str, RoleConfigAck] = {}
    swapped = threading.Event()
    t_swap: list[float] = []
    with dep.controller() as node:
        dep.start()
        try:
            t0 = time.monotonic()
            dep.wait_ready(node)
            print(f"deployment with the model service ready in {time.monotonic() - t0:.1f} s")

            def on_result(r: EpisodeResult | RpcError) -> None:
                # Each result is the supervisor's reply to its submission, published once.
                if isinstance(r, EpisodeResult):
                    counts[r.task_id] += 1

            def on_ack(a: RoleConfigAck) -> None:
                acks[a.role] = a
                if len(acks) == len(LLM_ROLES):
                    swapped.set()

            node.subscribe(topics.rpc_reply_pattern(NS, "supervisor"), on_result)
            for role in LLM_ROLES:
                node.subscribe(topics.control_ack(NS, role, f"{role}-0"), on_ack)

            def run_episodes() -> None:
                # Back to back, until one episode submitted after every role acknowledged
                # the swap has finished; the swap lands while an episode is in flight.
                i = 0
                while not any(after for _, after in results):
                    after = swapped.is_set()
                    start = time.monotonic()
                    try:
                        res = submit(node, INSTRUCTIONS[i % 3], task_id=f"task-{i}", timeout=240)
                    except Exception as exc:  # reported by the test, not lost in the thread
                        failures.append(exc)
                        return
                    results.append((res, after))
                    print(f"task-{i} {res.outcome} in {time.monotonic() - start:.1f} s "
                          f"({res.models}); error: {res.error[:200]!r}")  # fmt: skip
                    i += 1

            worker = threading.Thread(target=run_episodes)
            worker.start()
            while len(results) < 2 and worker.is_alive():  # two episodes on rules first
                worker.join(0.05)
            t_swap.append(time.monotonic())
            for role in LLM_ROLES:
                node.publish(
                    topics.control(NS, role),
                    RoleConfig(header=node.header(), role=role, model=SMOLLM2),
                )
            assert swapped.wait(60), f"acknowledged: {sorted(acks)}"
            worker.join(240)
            assert not worker.is_alive(), "episodes on SmolLM2 did not finish"
        finally:
            dep.stop()
    for role, ack in acks.items():
        assert ack.previous.backend == "rules", ack
        assert ack.current.backend == "openai" and ack.current.model == MODEL_NAME, ack
        assert ack.current.base_url.startswith("http://127.0.0.1:"), ack
        print(f"{role}: {ack.in_flight_on_previous} call(s) finished on rules after the swap")
    assert not failures, failures
    # Exactly once; episodes done before the swap ran on rules, those after it on SmolLM2
    # (an episode in flight during the swap may mix: each call finishes where it started).
    assert set(counts.values()) == {1} and len(counts) == len(results), counts
    before = [r for r, _ in results[:2]]
    after = [r for r, a in results if a]
    assert all(m == "rules:rules-v1" for r in before for m in r.models.values()), before
    assert after and all(m == f"openai:{MODEL_NAME}" for r in after for m in r.models.values())
    for res in after:
        assert res.models, res  # at least the simplifier answered on the model
        assert res.outcome in ("success", "failure", "executed", "cannot", "error"), res
        if res.outcome in ("cannot", "error"):
            assert res.error, res  # refused: the typed reason travels with the result
        print(f"SmolLM2 wrote:\n{res.code or '(no code)'}\n-> {res.outcome}: {res.error[:300]}")

    (mcap,) = sorted((tmp_path / "live").glob("*.mcap"))
    live = _episode_traffic(mcap)
    exchanges = [m for k, ms in live.items() if "/llm/" in k for m in ms]
    assert all(isinstance(m, LLMExchange) for m in exchanges)
    smol_x = [m for m in exchanges if m.model == MODEL_NAME]  # type: ignore[attr-defined]
    assert {m.role for m in smol_x} >= {"simplifier", "solver"}, {m.role for m in smol_x}  # type: ignore[attr-defined]
    toks = sum(m.completion_tokens for m in smol_x)  # type: ignore[attr-defined]
    secs = sum(m.latency_s for m in smol_x)  # type: ignore[attr-defined]
    print(f"{len(smol_x)} SmolLM2 calls: {toks} completion tokens in {secs:.1f} s of calls")

    # Offline: the same episodes from the log, no model, no engine, no rules planner.
    replay = ["model.backend=replay", f"model.replay_file={mcap}", "model.model=replay"]
    dep2 = _deployment(
        tmp_path / "replayed",
        {r: replay for r in LLM_ROLES},
        tuple(r for r in ROLES if r != "llm"),
    )
    with dep2.controller() as node:
        dep2.start()
        try:
            dep2.wait_ready(node)
            for i, (res, _) in enumerate(results):
                again = submit(node, res.instruction, task_id=res.task_id, timeout=240)
                assert again.outcome == res.outcome, (i, res, again)
                assert again.code == res.code
        finally:
            dep2.stop()
    (mcap2,) = sorted((tmp_path / "replayed").glob("*.mcap"))
    replayed = _episode_traffic(mcap2)
    # `params` is the replaying role's own config; a recorded cut-off is replayed as a cut-off
    # (LLMTruncated), any other recorded failure as a ReplayedError that quotes it, so error
    # texts and kinds are compared apart.
    errors = {"error", "error_kind", "message"}
    ignore = DEFAULT_IGNORE | {"model", "models", "backend", "params"} | errors
    assert set(replayed) == set(live)
    for key in sorted(live):
        assert len(live[key]) == len(replayed[key]), key
        for i, (a, b) in enumerate(zip(live[key], replayed[key], strict=True)):
            failed = bool(getattr(a, "error", "")) and "/llm/" in key
            # A failed call's partial answer (cut off at max_tokens) is not replayed.
            cmp = compare_payloads([a], [b], ignore=ignore | ({"response"} if failed else set()))
            assert cmp.equal, (key, i, cmp.differences[:5])
            if failed:
                kind = "LLMTruncated" if a.error.startswith("LLMTruncated") else "ReplayedError"  # type: ignore[attr-defined]
                assert b.error.startswith(kind), (a, b)  # type: ignore[attr-defined]
