"""Re-run one role from a log: send it every request it received, diff its replies."""

from __future__ import annotations

import difflib
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
from triplebus.runtime import Node, RequestError
from triplebus.schemas import (
    ExecuteRequest,
    ExecuteResult,
    ModelConfig,
    RoleConfig,
    RoleConfigAck,
    SolveResult,
    topics,
)
from triplebus.schemas import Message as WireMessage
from triplebus.services.recorder._read import json_diff, read_messages

__all__ = ["RerunItem", "RerunReport", "recorded_exchanges", "rerun", "swap_model"]


class RerunItem(msgspec.Struct, kw_only=True):
    """One recorded request sent again, and how the new reply compares."""

    request_id: str
    request_type: str
    episode_id: str
    recorded_reply: str
    new_reply: str = ""
    same: bool = False
    diff: list[str] = []
    error: str = ""
    exec_recorded: str = ""
    exec_new: str = ""


class RerunReport(msgspec.Struct, kw_only=True):
    role: str
    log: str
    requests: int
    same: int
    different: int
    failed: int
    swapped_to: str = ""
    acked_by: list[str] = []
    items: list[RerunItem] = []


def recorded_exchanges(
    path: str | Path, role: str
) -> tuple[list[WireMessage], dict[str, WireMessage], list[ExecuteRequest]]:
    """(requests to `role` in recorded order, replies by request id, sim ExecuteRequests)."""
    pats = [f"triplebus/*/rpc/{role}/*/req", f"triplebus/*/rpc/{role}/*/rep"]
    if role != "sim":
        pats.append("triplebus/*/rpc/sim/*/req")
    requests: dict[str, WireMessage] = {}
    replies: dict[str, WireMessage] = {}
    executes: list[ExecuteRequest] = []
    for key, _, msg in read_messages(path, topics=pats):
        rest = topics.parse_key(key)[1]
        if rest[1] == role and rest[3] == "req":
            requests.setdefault(msg.header.msg_id, msg)  # a failover re-send has the same id
        elif rest[1] == role:
            replies.setdefault(msg.header.parent_id, msg)
        if isinstance(msg, ExecuteRequest):
            executes.append(msg)
    return list(requests.values()), replies, executes


def _payload(msg: WireMessage) -> Any:
    b = msgspec.to_builtins(msg)
    b.pop("header", None)
    return b


def _outcome(reply: WireMessage | None, err: str = "") -> str:
    if err:
        return f"request failed: {err}"
    if isinstance(reply, ExecuteResult):
        if reply.ok:
            return "ok"
        line = f" (line {reply.error_line})" if reply.error_line is not None else ""
        return f"{reply.error_kind}{line}: {reply.error_message.strip()[:200]}"
    return type(reply).__name__


def swap_model(node: Node, role: str, model: ModelConfig, timeout: float) -> list[str]:
    """Publish a RoleConfig for every instance of `role`; return the instances that acked."""
    live = node.peers(role)
    acked: list[str] = []
    done = threading.Condition()

    def on_ack(msg: RoleConfigAck) -> None:
        with done:
            acked.append(msg.instance)
            done.notify_all()

    subs = [node.subscribe(topics.control_ack(node.ns, role, inst), on_ack) for inst in live]
    try:
        node.publish(
            topics.control(node.ns, role),
            RoleConfig(header=node.header(), role=role, model=model),
        )
        deadline = time.monotonic() + timeout
        with done:
            while len(set(acked)) < len(live) and time.monotonic() < deadline:
                done.wait(deadline - time.monotonic())
    finally:
        for s in subs:
            s.close()
    return sorted(set(acked))


def rerun(
    node: Node,
    path: str | Path,
    role: str,
    *,
    timeout: float = 120.0,
    model: ModelConfig | None = None,
    ack_timeout: float = 10.0,
    execute: bool = False,
    on_item: Callable[[RerunItem], None] | None = None,
) -> RerunReport:
    """Send every request `role` received in the log to a live instance and diff the replies.

    Args:
        node: a node on the live bus.
        path: the log.
        role: the role to re-run (e.g. ``solver``).
        timeout: seconds per request.
        model: if given, first switch the role's model with a RoleConfig (control topic).
        ack_timeout: how long to wait for the role's RoleConfigAck(s).
        execute: when a sim is up and the replies are code, execute both and report both.
            Off by default: on a real robot, executing moves the arm. Re-running the sim's
            own requests executes them, so it needs `execute` too.
        on_item: called after each request (progress output).

    Raises:
        LogReadError: the log is missing or not MCAP.
        ValueError: the role serves no requests, or it is the sim without `execute`.
    """
    if role not in topics.RPC:
        raise ValueError(f"role {role!r} serves no requests; roles that do: {sorted(topics.RPC)}")
    if role == "sim" and not execute:
        raise ValueError(
            "re-running the sim's requests executes their code on the live sim (a real robot "
            "moves): ask for it explicitly (`--execute`)"
        )
    requests, replies, executes = recorded_exchanges(path, role)
    report = RerunReport(
        role=role, log=str(path), requests=len(requests), same=0, different=0, failed=0
    )
    if requests:
        node.wait_for_peers(role, 1, timeout=10.0)
    if model is not None:
        report.swapped_to = f"{model.backend}:{model.model}@{model.base_url or '-'}"
        report.acked_by = swap_model(node, role, model, ack_timeout)
    run_sim = execute and role != "sim" and bool(node.peers("sim"))
    for req in requests:
        rec = replies.get(req.header.msg_id)
        item = RerunItem(
            request_id=req.header.msg_id,
            request_type=type(req).__name__,
            episode_id=req.header.episode_id,
            recorded_reply=type(rec).__name__ if rec is not None else "(none recorded)",
        )
        fresh = msgspec.structs.replace(
            req, header=node.header(episode_id=f"rerun:{req.header.episode_id}")
        )
        try:
            new = node.request(role, fresh, timeout=timeout)
        except RequestError as exc:
            item.error = str(exc)
            report.failed += 1
            report.items.append(item)
            if on_item:
                on_item(item)
            continue
        item.new_reply = type(new).__name__
        if isinstance(rec, SolveResult) and isinstance(new, SolveResult):
            item.diff = list(
                difflib.unified_diff(
                    rec.code.splitlines(), new.code.splitlines(), "recorded", "rerun", lineterm=""
                )
            )
            item.diff += [
                f"thought/cannot/model: {d}"
                for d in json_diff(
                    {"cannot": rec.cannot, "model": rec.model},
                    {"cannot": new.cannot, "model": new.model},
                )
            ]
            if run_sim:
                item.exec_recorded = _execute(node, rec.code, executes, timeout)
                item.exec_new = _execute(node, new.code, executes, timeout)
        elif rec is not None:
            item.diff = json_diff(_payload(rec), _payload(new))
        else:
            item.diff = ["no recorded reply to compare with"]
        item.same = rec is not None and not item.diff
        if item.same:
            report.same += 1
        else:
            report.different += 1
        report.items.append(item)
        if on_item:
            on_item(item)
    return report


def _execute(node: Node, code: str, executes: list[ExecuteRequest], timeout: float) -> str:
    # Run under the same scene, learned APIs and layout as the recorded execution of that code.
    like = next((e for e in executes if e.code == code), executes[0] if executes else None)
    base = like or ExecuteRequest(header=node.header(), code=code)
    req = msgspec.structs.replace(base, header=node.header(), code=code)
    try:
        return _outcome(node.request("sim", req, timeout=timeout))
    except RequestError as exc:
        return _outcome(None, str(exc))
