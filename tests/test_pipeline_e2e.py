"""The Triple-S episode end to end, with every role and service a real process on Zenoh.

- an instruction succeeds in the sim (goal grounded by running reference code written here);
- broken code is fixed through execution feedback (a scripted model on a real HTTP server);
- a solver killed mid-episode is replaced by another instance;
- a learned API enters the library and a later episode uses it.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, ClassVar

import pytest
from triplebus.policy.scoring import goal_from_state
from triplebus.runtime import Node
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub, submit
from triplebus.schemas import ExecuteRequest, ExecuteResult, Goal, LibraryVersion, topics

pytestmark = pytest.mark.slow

ROLES = ("sim", "library", "simplifier", "solver", "summarizer", "supervisor")


def _deploy(
    tmp: Path,
    ns: str,
    sets: dict[str, list[str]] | None = None,
    procs: list[ProcSpec] | None = None,
) -> Deployment:
    procs = procs or [ProcSpec(role=r) for r in ROLES]
    cfg = DeploymentConfig(
        ns=ns, hub=free_hub(), run_dir=str(tmp / ns), processes=procs, ready_timeout_s=120
    )
    return Deployment(cfg, sets)


def _ground(node: Node, code: str) -> Goal:
    """The goal a piece of reference code reaches in our simulator (blocks scored, not mugs)."""
    rep = node.request("sim", ExecuteRequest(header=node.header(), code=code), timeout=120)
    assert isinstance(rep, ExecuteResult) and rep.ok and rep.final_state is not None, rep
    blocks = [n for n in rep.final_state.objects if n.endswith("_block")]
    return goal_from_state(rep.final_state, blocks)


@pytest.fixture
def pipeline(tmp_path: Path) -> Iterator[tuple[Deployment, Node]]:
    dep = _deploy(tmp_path, "e2e")
    with dep.controller() as node:
        dep.start()
        try:
            dep.wait_ready(node)
            yield dep, node
        finally:
            dep.stop()
    assert dep.alive() == []


def test_instruction_succeeds_and_learned_api_is_reused(pipeline: tuple[Deployment, Node]) -> None:
    _, node = pipeline
    reference = (
        "pri.grab('yellow_block')\n"
        "pos, quat = pri.get_obj_pose('black_mug')\n"
        "pri.move(pos + np.array([0, 0, 0.15]), quat)\n"
        "pri.gripper_ctrl('open')\n"
        "pri.reset_robot()\n"
    )
    goal = _ground(node, reference)
    versions: list[LibraryVersion] = []
    node.subscribe(
        topics.library_update(node.ns),
        lambda m: versions.append(m) if isinstance(m, LibraryVersion) else None,
    )

    first = submit(
        node, "Stack the banana-colored block on the night-colored mug.", goal=goal, timeout=120
    )
    assert first.outcome == "success", first
    assert first.score is not None and first.score < 0.05
    assert first.executed_ok and first.attempts == 1
    assert first.learned, f"no skill learned: {first}"
    learned = first.learned[0]

    second = submit(
        node, "Put the sky colored block on top of the grass colored block.", timeout=120
    )
    assert second.outcome == "executed", second
    assert f"pri.{learned}(" in second.code, second.code
    assert second.library_version >= first.library_version


class _Scripted(BaseHTTPRequestHandler):
    """A chat server whose solver answers wrong first and right after feedback. Model "held"
    gets no answer until `release` is set (the fixture sets it at teardown): a request held
    in flight for as long as the test needs, not for a guessed number of seconds."""

    calls: ClassVar[list[str]] = []
    release: ClassVar[threading.Event] = threading.Event()

    def log_message(self, *args: Any) -> None:
        pass

    def do_POST(self) -> None:
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        prompt = "\n".join(m["content"] for m in body["messages"])
        _Scripted.calls.append(prompt)
        if body["model"] == "held":
            _Scripted.release.wait(300)
        fixed = "unknown object" in prompt  # the sim's error text came back as feedback
        code = "pri.gripper_ctrl('close')" if fixed else "pri.grab('purple_block')"
        out = json.dumps(
            {
                "id": "x",
                "object": "chat.completion",
                "created": 0,
                "model": body["model"],
                "choices": [
                    {
                        "index": 0,
                        "finish_reason": "stop",
                        "message": {"role": "assistant", "content": f"```python\n{code}\n```"},
                    }
                ],
                "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
            }
        ).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(out)))
        self.end_headers()
        self.wfile.write(out)


@pytest.fixture
def scripted_model() -> Iterator[str]:
    _Scripted.calls = []
    _Scripted.release = threading.Event()
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _Scripted)
    httpd.daemon_threads = True
    t = threading.Thread(target=httpd.serve_forever, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/v1"
    _Scripted.release.set()
    httpd.shutdown()
    httpd.server_close()
    t.join(5)


def test_broken_code_is_fixed_through_feedback(tmp_path: Path, scripted_model: str) -> None:
    sets = {
        "solver": [
            "model.backend=openai",
            "model.model=scripted",
            f"model.base_url={scripted_model}",
            "model.retries=0",
        ],
        "supervisor": ["learn=false"],
    }
    dep = _deploy(tmp_path, "fb", sets)
    with dep.controller() as node:
        dep.start()
        try:
            dep.wait_ready(node)
            goal = _ground(node, "pri.gripper_ctrl('close')")
            res = submit(node, "Close the gripper.", goal=goal, timeout=120)
        finally:
            dep.stop()
    assert res.outcome == "success", (res.error, res.attempts, res.code)
    assert res.attempts == 2
    assert (
        "unknown object 'purple_block'" in _Scripted.calls[-1]
    )  # the sim's error reached the model


def test_solver_killed_mid_episode_is_replaced(tmp_path: Path, scripted_model: str) -> None:
    held = [
        "model.backend=openai",
        "model.model=held",  # its request stays in flight until the solver is killed
        f"model.base_url={scripted_model}",
        "model.retries=0",
        "model.timeout_s=300",
    ]
    procs = [ProcSpec(role=r) for r in ROLES if r != "solver"]
    procs.append(ProcSpec(role="solver", set=held))
    dep = _deploy(tmp_path, "kill", {"supervisor": ["learn=false"]}, procs)
    with dep.controller() as node:
        dep.start()
        try:
            dep.wait_ready(node)
            box: list[Any] = []
            t = threading.Thread(
                target=lambda: box.append(submit(node, "Close the gripper.", timeout=120))
            )
            t.start()
            deadline = time.monotonic() + 60
            while not _Scripted.calls and time.monotonic() < deadline:
                time.sleep(0.05)
            assert _Scripted.calls, "the held solver never received the request"
            # A second solver (rules backend) joins; then the busy one dies with SIGKILL.
            spare = Deployment(
                DeploymentConfig(
                    ns=dep.cfg.ns,
                    hub=dep.cfg.hub,
                    run_dir=str(tmp_path / "spare"),
                    processes=[ProcSpec(role="solver", set=["node.instance=solver-spare"])],
                )
            )
            spare.start()
            try:
                node.wait_for_peers("solver", 2, 60)
                dep.kill("solver-0")
                t.join(120)
            finally:
                spare.stop()
        finally:
            dep.stop()
    assert box, "the episode never finished"
    res = box[0]
    assert res.outcome == "executed", res
    assert res.models["solver"] == "rules:rules-v1"


def test_episode_on_the_perceived_scene(tmp_path: Path) -> None:
    procs = [ProcSpec(role=r) for r in (*ROLES, "perception")]
    dep = _deploy(tmp_path, "perc", {"supervisor": ["learn=false"]}, procs)
    seen: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on(key: str, payload: bytes, _t: int) -> None:
        with lock:
            seen.append((key, payload))

    def heard_from(role: str) -> bool:
        with lock:
            return any(f"/status/{role}/" in key for key, _ in seen)

    with dep.controller() as node:
        node.subscribe_raw(topics.everything("perc"), on)
        dep.start()
        try:
            dep.wait_ready(node)
            # Probe: the subscription reaches every process that sends a frame or a request
            # that could hold one once their heartbeats arrive through it.
            deadline = time.monotonic() + 60
            while not all(heard_from(r) for r in ("sim", "perception", "supervisor")):
                assert time.monotonic() < deadline, "no heartbeat through the subscription"
                time.sleep(0.05)
            reference = (
                "pri.grab('red_block')\n"
                "pos, quat = pri.get_obj_pose('blue_block')\n"
                "pri.move(pos + np.array([0, 0, 0.1]), quat)\n"
                "pri.gripper_ctrl('open')\n"
                "pri.reset_robot()\n"
            )
            goal = _ground(node, reference)
            res = submit(
                node,
                "Put the blood colored cube on the sky colored block.",
                goal=goal,
                perception=True,
                timeout=120,
            )
        finally:
            dep.stop()
    assert res.outcome == "success", (res.error, res.tasks, res.code)
    assert "perceive" in res.stage_latency_s  # the scene came from the camera, not ground truth
    assert res.tasks == ["stack red_block on blue_block"]
    # The frame crossed the bus once: a sim worker's reply to perception's RenderRequest,
    # never again inside the supervisor's PerceiveRequest.
    with lock:
        frames = [key for key, payload in seen if b'"type":"CameraFrame"' in payload]
    assert len(frames) == 1 and "/rpc/sim/" in frames[0] and frames[0].endswith("/rep"), frames
