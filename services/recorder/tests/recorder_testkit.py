"""Helpers shared by the recorder tests (imported by name; see conftest.py)."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
from triplebus.runtime import BusConfig, Node
from triplebus.schemas import (
    CameraFrame,
    CameraInfo,
    ChatMessage,
    Demonstration,
    EpisodeResult,
    Event,
    ExecuteRequest,
    ExecuteResult,
    Header,
    LibraryUpdate,
    LLMExchange,
    Message,
    RetrieveRequest,
    RetrieveResult,
    SceneObservation,
    SimplifyRequest,
    SimplifyResult,
    SolveRequest,
    SolveResult,
    TaskSubmission,
    topics,
)
from triplebus.services.recorder import McapLog

NS = "rectest"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def client_bus(port: int) -> BusConfig:
    return BusConfig(listen=[], connect=[f"tcp/127.0.0.1:{port}"])


def recorder_toml(path: Path, port: int, out: Path, **extra: object) -> Path:
    lines = [f"path = {str(out)!r}"]
    lines += [f"{k} = {msgspec.json.encode(v).decode()}" for k, v in extra.items()]
    lines += [
        "[node]",
        'role = "recorder"',
        f"ns = {NS!r}",
        "heartbeat_s = 0",
        "[node.bus]",
        "listen = []",
        f'connect = ["tcp/127.0.0.1:{port}"]',
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


class Recorders:
    """Starts recorder subprocesses and always kills them at teardown."""

    def __init__(self, tmp: Path, port: int, hub: Node) -> None:
        self.tmp, self.port, self.hub = tmp, port, hub
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, out: Path, **extra: object) -> subprocess.Popen[bytes]:
        n = len(self.procs)
        conf = recorder_toml(self.tmp / f"rec{n}.toml", self.port, out, **extra)
        before = set(self.hub.peers("recorder"))
        proc = subprocess.Popen(
            [sys.executable, "-m", "triplebus.services.recorder", "--config", str(conf)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        self.procs.append(proc)
        wait_until(
            lambda: bool(set(self.hub.peers("recorder")) - before) or proc.poll() is not None,
            20,
            "the recorder's liveliness token",
        )
        assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
        return proc

    def stop(self, proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM) -> str:
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
        return out.decode()

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.communicate(timeout=10)


def publish_events(
    node: Node, n: int, instance: str = "pub", skip: frozenset[int] | set[int] = frozenset()
) -> list[bytes]:
    """Publish `n` Events (skipping header seqs in `skip`); returns the payloads sent."""
    topic = topics.event(NS, "cli", instance)
    sent = []
    for _ in range(n):
        h = node.header()
        if h.seq in skip:
            continue
        payload = msgspec.json.encode(Event(header=h, kind="test", message=f"m{h.seq}"))
        node.publish_raw(topic.key, payload)
        sent.append(payload)
    return sent


class Sender:
    """Builds headers like a node does (msg_id `<name>/<seq>`), with a controllable clock."""

    def __init__(self, name: str, clock: list[int]) -> None:
        self.name, self.seq, self.clock = name, 0, clock

    def header(self, parent: object | None = None, episode_id: str = "") -> Header:
        self.seq += 1
        self.clock[0] += 10_000_000  # 10 ms per message
        ph = getattr(parent, "header", None)
        return Header(
            msg_id=f"{self.name}/{self.seq}",
            episode_id=ph.episode_id if ph is not None else episode_id,
            parent_id=ph.msg_id if ph is not None else "",
            sender=self.name,
            sent_ns=self.clock[0],
            seq=self.seq,
        )


def episode_messages(ns: str = NS) -> list[tuple[str, Message]]:
    """One Triple-S episode as (key, message): a failed first attempt, a retry, success."""
    clock = [1_700_000_000_000_000_000]
    cli, sup, simp, lib, sol, sim = (
        Sender(n, clock) for n in ("cli-1", "sup-1", "simp-1", "lib-1", "sol-1", "sim-1")
    )
    scene = SceneObservation(header=sim.header(), scene="observable")
    out: list[tuple[str, Message]] = []

    def rpc(role: str, req: Message, rep: Message) -> None:
        out.append((topics.rpc_request(ns, role, f"{role}-1").key, req))
        out.append((topics.rpc_reply(ns, role, f"{role}-1").key, rep))

    sub = TaskSubmission(
        header=cli.header(episode_id="ep-1"),
        task_id="t1",
        instruction="put the red block on the blue one",
    )
    out.append((topics.rpc_request(ns, "supervisor", "sup-1").key, sub))
    sreq = SimplifyRequest(header=sup.header(sub), instruction=sub.instruction, scene=scene)
    rpc(
        "simplifier",
        sreq,
        SimplifyResult(header=simp.header(sreq), tasks=["pick red_block", "place on blue_block"]),
    )
    ex = LLMExchange(
        header=simp.header(sreq),
        role="simplifier",
        backend="rules",
        model="rules-v1",
        messages=[ChatMessage(role="user", content="hi")],
        response="pick red_block",
        latency_s=0.01,
    )
    out.append((topics.llm(ns, "simplifier", "simplifier-1").key, ex))
    rreq = RetrieveRequest(header=sup.header(sub), queries=["pick red_block"])
    demo = Demonstration(id="d1", task="pick a block", code="pick('x')")
    rpc("library", rreq, RetrieveResult(header=lib.header(rreq), demos=[demo], scores=[0.9]))
    for attempt, code, ok in ((1, "pick('red')\nboom()", False), (2, "pick('red_block')", True)):
        q = SolveRequest(
            header=sup.header(sub),
            instruction=sub.instruction,
            tasks=["pick red_block"],
            scene=scene,
            attempt=attempt,
            feedback="" if attempt == 1 else "NameError: boom",
        )
        rpc("solver", q, SolveResult(header=sol.header(q), code=code))
        e = ExecuteRequest(header=sup.header(sub), code=code, layout_seed=3)
        res = ExecuteResult(
            header=sim.header(e),
            ok=ok,
            error_kind="" if ok else "NameError",
            error_message="" if ok else "name 'boom' is not defined",
            error_line=None if ok else 2,
        )
        rpc("sim", e, res)
    frame = CameraFrame(
        header=Sender("sim-2", clock).header(sub),
        frame_id="f1",
        stamp_ns=clock[0],
        camera=CameraInfo(width=4, height=2, fx=1, fy=1, cx=2, cy=1, world_from_camera=[0.0] * 16),
        rgb=bytes(range(24)),
    )
    # The render perception asked of another worker: a reply, the only way a frame travels.
    out.append((topics.rpc_reply(ns, "sim", "sim-2").key, frame))
    out.append(
        (
            topics.rpc_reply(ns, "supervisor", "sup-1").key,
            EpisodeResult(
                header=sup.header(sub),
                task_id="t1",
                instruction=sub.instruction,
                outcome="success",
                attempts=2,
            ),
        )
    )
    out.append(
        (
            topics.library_update(ns).key,
            LibraryUpdate(header=lib.header(sub), version=2, added=["d2"]),
        )
    )
    return out


def write_episode_log(path: Path, ns: str = NS) -> list[tuple[str, Message]]:
    """An MCAP file holding `episode_messages()` (log time = send time + 1 ms)."""
    msgs = episode_messages(ns)
    with McapLog(path) as lg:
        for key, m in msgs:
            lg.write(key, msgspec.json.encode(m), m.header.sent_ns + 1_000_000)
    return msgs
