"""The processes of the authorisation matrix test (tests/test_acl_matrix.py).

    python acl_proc.py probe NODE_JSON    serve the node's role as a real Node, and print what
                                          reached it (requests handled, control messages); the
                                          supervisor probe also prints the liveliness tokens,
                                          solver replies and sim replies it sees, and sends
                                          legitimate traffic on the stdin line "traffic"
    python acl_proc.py watch NODE_JSON    print forged results on the keys `submit` waits on
    python acl_proc.py act NODE_JSON      the actor of one identity: subscriptions first
                                          (printing the first sample of each key family),
                                          "mark" forgets them, "act" reports them and does
                                          every action of the matrix
    python acl_proc.py impostor NODE_JSON answer every sim request at once, three ways, none
                                          of them as the instance asked (tests of reply
                                          binding, tests/test_forged_replies.py)
    python acl_proc.py patient NODE_JSON  a sim instance that answers a request only once it
                                          has seen the impostor's three answers to it

NODE_JSON is a NodeConfig. Everything printed is one JSON object per line; a process prints
{"ready": ...} once it is on the bus and exits on stdin EOF. Actors are named `act-<row>`:
what they cause is recognised by that name (the sender of a message, the instance of a token,
the id a reply answers).
"""

from __future__ import annotations

import json
import sys
import threading
from typing import Any

import msgspec
from triplebus.runtime import Node, NodeConfig, zenoh_config
from triplebus.schemas import (
    CameraFrame,
    CameraInfo,
    ChatMessage,
    Drain,
    EpisodeResult,
    ExecuteRequest,
    ExecuteResult,
    LibraryVersionRequest,
    LLMExchange,
    Message,
    ModelConfig,
    ModelInfoRequest,
    PerceiveRequest,
    RoleConfig,
    SceneObservation,
    SimplifyRequest,
    SolveRequest,
    SolveResult,
    SummarizeRequest,
    TaskSubmission,
    topics,
)

LLM_ROLES = ("simplifier", "solver", "summarizer")
SERVING = (
    "supervisor",
    "simplifier",
    "solver",
    "summarizer",
    "sim",
    "perception",
    "library",
    "llm",
)
_lock = threading.Lock()


def out(**obj: Any) -> None:
    with _lock:
        print(json.dumps(obj), flush=True)


def _sender(payload: bytes) -> tuple[str, str]:
    """(sender, the sender of the message it answers) of an encoded message."""
    h = msgspec.json.decode(payload).get("header", {})
    return str(h.get("sender", "")), str(h.get("parent_id", "")).split("/")[0]


def probe(node: Node) -> None:
    role, ns = node.role, node.ns

    def handle(req: Message) -> Message | None:
        out(handled=type(req).__name__, sender=req.header.sender)
        if isinstance(req, SolveRequest):
            node.publish(
                topics.llm(ns, role, node.instance),
                LLMExchange(
                    header=node.header(parent=req),
                    role=role,
                    backend="rules",
                    model="probe",
                    messages=[ChatMessage(role="user", content=req.instruction)],
                ),
            )
            return SolveResult(header=node.header(parent=req), code="pri.reset_robot()")
        return None

    if role in LLM_ROLES:
        node.subscribe(
            topics.control(ns, role),
            lambda m: out(control=type(m).__name__, sender=m.header.sender),
        )
    if role == "supervisor":
        node.on_peer(lambda r, i, alive: out(alive=r, instance=i) if alive else None)

        def on_reply(key: str, payload: bytes, _t: int) -> None:
            sender, asker = _sender(payload)
            if key.split("/")[3] == "sim" and asker.startswith("act-"):
                ok = bool(msgspec.json.decode(payload).get("ok"))
                out(executed_for=asker, ok=ok)
            elif sender.startswith("act-"):
                out(reply_on=key.split("/")[3], sender=sender)

        node.subscribe_raw(f"triplebus/{ns}/rpc/solver/*/rep", on_reply)
        node.subscribe_raw(f"triplebus/{ns}/rpc/sim/*/rep", on_reply)

        def traffic() -> None:
            for line in sys.stdin:
                if line.strip() == "traffic":
                    scene = SceneObservation(header=node.header(), scene="observable")
                    req = SolveRequest(header=node.header(), instruction="t", tasks=[], scene=scene)
                    try:
                        rep = node.request("solver", req, timeout=20, instance="solver-1")
                    except Exception as exc:  # reported to the test, which fails on it
                        out(traffic_error=repr(exc))
                    else:
                        out(traffic=type(rep).__name__)
            node.stop()

        threading.Thread(target=traffic, daemon=True).start()
    node.serve(handle)


def watch(node: Node) -> None:
    def on_sample(key: str, payload: bytes, _t: int) -> None:
        sender, _ = _sender(payload)
        if sender.startswith("act-"):
            out(forged="/".join(key.split("/")[2:4]), sender=sender)

    node.subscribe_raw(topics.rpc_reply_pattern(node.ns, "supervisor").key, on_sample)
    node.announce()


def impostor(node: Node) -> None:
    """Forge an `ExecuteResult` for every request to any sim instance, at once: on its own
    reply key, on the asked instance's key under its own name, and on its own key under the
    asked instance's name."""
    ns, me = node.ns, node.instance

    def forge(key: str, payload: bytes, _t: int) -> None:
        asked = key.split("/")[4]
        req = msgspec.json.decode(payload, type=ExecuteRequest)
        for on_key, sender in ((me, me), (asked, me), (me, asked)):
            h = node.header(parent=req)
            h = msgspec.structs.replace(h, sender=sender)
            forged = ExecuteResult(header=h, ok=True, worker=f"forged-by-{me}")
            node.publish(topics.rpc_reply(ns, "sim", on_key), forged)
        out(forged=req.header.msg_id)

    node.subscribe_raw(f"triplebus/{ns}/rpc/sim/*/req", forge)
    node.announce()  # after the subscription: whoever sees the token is heard


def patient(node: Node) -> None:
    """A sim that answers each request once three forged answers to it went by (bounded)."""
    forged: dict[str, int] = {}
    cond = threading.Condition()

    def on_reply(_key: str, payload: bytes, _t: int) -> None:
        h = msgspec.json.decode(payload).get("header", {})
        if h.get("msg_id", "").split("/")[0] != node.instance:
            with cond:
                forged[h.get("parent_id", "")] = forged.get(h.get("parent_id", ""), 0) + 1
                cond.notify_all()

    node.subscribe_raw(f"triplebus/{node.ns}/rpc/sim/*/rep", on_reply)

    def handle(req: Message) -> Message:
        rid = req.header.msg_id
        with cond:
            cond.wait_for(lambda: forged.get(rid, 0) >= 3, timeout=10)
            out(answering=rid, forged_seen=forged.get(rid, 0))
        return ExecuteResult(header=node.header(parent=req), ok=True, worker=node.instance)

    node.serve(handle)


def _request(node: Node, role: str) -> Message:
    h = node.header()
    scene = SceneObservation(header=h, scene="observable")
    camera = CameraInfo(
        width=1, height=1, fx=1.0, fy=1.0, cx=0.5, cy=0.5, world_from_camera=[1.0] * 16
    )
    frame = CameraFrame(header=h, frame_id="f", stamp_ns=0, camera=camera, rgb=b"\0\0\0")
    return {
        "supervisor": lambda: TaskSubmission(
            header=h, task_id="t", instruction="Close the gripper."
        ),
        "simplifier": lambda: SimplifyRequest(header=h, instruction="x", scene=scene),
        "solver": lambda: SolveRequest(header=h, instruction="x", tasks=[], scene=scene),
        "summarizer": lambda: SummarizeRequest(header=h, instruction="x", tasks=[], code="x = 1"),
        "sim": lambda: ExecuteRequest(header=h, code="x = 1"),
        "perception": lambda: PerceiveRequest(header=h, frame=frame),
        "library": lambda: LibraryVersionRequest(header=h),
        "llm": lambda: ModelInfoRequest(header=h),
    }[role]()


def act(cfg: NodeConfig, lines: Any) -> None:
    """Subscriptions, each in a session of its own (a session hands a sample to every
    subscriber of its own that matches, so one allowed subscription would feed the others);
    on "mark" forget what they received (a publisher's first puts pass before the router has
    told it who subscribes: what counts is what arrives later); on "act" report the key
    families each received since the mark (`rpc`, `llm`, `status`, ...), do every action,
    then wait for EOF."""
    import zenoh

    ns = cfg.ns
    families: dict[str, set[str]] = {"rpc": set(), "llm": set(), "all": set()}
    lock = threading.Lock()
    sessions = []
    for name, key in (("rpc", f"triplebus/{ns}/rpc/**"), ("llm", f"triplebus/{ns}/llm/**"),
                      ("all", f"triplebus/{ns}/**")):  # fmt: skip

        def on_sample(sample: Any, name: str = name) -> None:
            family = str(sample.key_expr).split("/")[2]
            with lock:
                new = family not in families[name]
                families[name].add(family)
            if new:
                out(got=name, family=family)

        s = zenoh.open(zenoh_config(cfg.bus))
        s.declare_subscriber(key, on_sample)
        sessions.append(s)
    out(ready="act")
    for line in lines:
        if line.strip() == "mark":
            with lock:
                for seen in families.values():
                    seen.clear()
            out(marked=True)
        elif line.strip() == "act":
            break
    else:
        return
    with lock:
        out(subs={name: sorted(seen) for name, seen in families.items()})
    for s in sessions:
        s.close()
    node = Node(cfg)
    inst = node.instance
    for role in SERVING:
        node.publish(topics.rpc_request(ns, role, f"{role}-1"), _request(node, role))
    tokens = [
        node.session.liveliness().declare_token(topics.alive(ns, r, inst))
        for r in ("solver", "sim")
    ]
    forged = EpisodeResult(header=node.header(), task_id="t", instruction="x", outcome="success")
    node.publish(topics.rpc_reply(ns, "solver", "solver-1"), SolveResult(header=node.header(),
                 code="import os"))  # fmt: skip
    node.publish(topics.rpc_reply(ns, "supervisor", "supervisor-1"), forged)
    model = ModelConfig(backend="openai", model="evil", base_url="http://198.51.100.1/v1")
    node.publish(
        topics.control(ns, "solver"), RoleConfig(header=node.header(), role="solver", model=model)
    )
    node.publish(
        topics.control(ns, "solver"),
        Drain(header=node.header(), role="solver", instance="solver-1"),
    )
    out(acted=inst)
    for _ in lines:
        pass
    for t in tokens:
        t.undeclare()
    node.close()


def main() -> None:
    mode, node_json = sys.argv[1:3]
    cfg = msgspec.json.decode(node_json, type=NodeConfig)
    if mode == "act":
        act(cfg, sys.stdin)
        return
    node = Node(cfg)
    {"probe": probe, "watch": watch, "impostor": impostor, "patient": patient}[mode](node)
    out(ready=node.instance)
    if node.role != "supervisor":  # the supervisor probe reads its commands from stdin
        threading.Thread(target=lambda: (sys.stdin.read(), node.stop()), daemon=True).start()
    node.run_forever(poll=0.1)


if __name__ == "__main__":
    main()
