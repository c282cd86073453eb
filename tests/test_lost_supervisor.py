"""An episode whose supervisor is lost is sent again, once, under the same id (issue 16,
deliverable 5). Real processes: a sim, a solver whose model (a real HTTP chat server) holds
its answer until the test releases it, and two supervisors; the one running the episode is
killed while it waits for the solver."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from chat_server import ChatServer
from triplebus.runtime import PeerLost
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, submit
from triplebus.schemas import EpisodeResult, Event, SolveRequest, TaskSubmission, topics

pytestmark = pytest.mark.slow

NS = "lost"
MODEL = "held-model"


@pytest.fixture
def chat() -> Iterator[ChatServer]:
    server = ChatServer(held={MODEL})
    yield server
    server.close()


def _deployment(tmp_path: Path, chat: ChatServer, supervisors: int) -> Deployment:
    from busproc import free_port

    solver = ["model.backend=openai", f"model.model={MODEL}", f"model.base_url={chat.url}",
              "model.retries=0", "check_attempts=1"]  # fmt: skip
    return Deployment(
        DeploymentConfig(
            ns=NS,
            hub=f"tcp/127.0.0.1:{free_port()}",
            run_dir=str(tmp_path / "run"),
            processes=[
                ProcSpec(role="sim"),
                ProcSpec(role="solver", set=solver),
                ProcSpec(role="supervisor", count=supervisors),
            ],
        )
    )


class _Watch:
    def __init__(self, node: object) -> None:
        self.submissions: list[tuple[str, str]] = []  # (supervisor key, msg_id)
        self.solve_senders: list[str] = []
        self.events: list[Event] = []
        self.cond = threading.Condition()

    def on_submission(self, key: str, payload: bytes, t: int) -> None:
        import msgspec

        msg = msgspec.json.decode(payload, type=TaskSubmission)
        with self.cond:
            self.submissions.append((key.split("/")[-2], msg.header.msg_id))

    def on_solve(self, msg: SolveRequest) -> None:
        with self.cond:
            self.solve_senders.append(msg.header.sender)
            self.cond.notify_all()

    def on_event(self, msg: Event) -> None:
        with self.cond:
            self.events.append(msg)

    def wait_solves(self, n: int) -> list[str]:
        with self.cond:
            assert self.cond.wait_for(lambda: len(self.solve_senders) >= n, 60), self.solve_senders
            return list(self.solve_senders)


def test_a_lost_supervisor_s_episode_runs_again_once_under_its_id(
    tmp_path: Path, chat: ChatServer
) -> None:
    dep = _deployment(tmp_path, chat, supervisors=2)
    with dep.controller() as node, dep:
        dep.wait_ready(node)
        watch = _Watch(node)
        node.subscribe_raw(f"triplebus/{NS}/rpc/supervisor/*/req", watch.on_submission)
        node.subscribe(topics.Topic(f"triplebus/{NS}/rpc/solver/*/req", SolveRequest),
                       watch.on_solve)  # fmt: skip
        node.subscribe(topics.Topic(f"triplebus/{NS}/event/cli/*", Event), watch.on_event)
        results: list[EpisodeResult] = []
        t = threading.Thread(
            target=lambda: results.append(
                submit(node, "Say hello.", method="cfr", timeout=120, task_id="t-1")
            )
        )
        t.start()
        (first,) = watch.wait_solves(1)  # the supervisor running it waits for the model
        dep.kill(f"{first}")
        second = watch.wait_solves(2)[1]  # sent again: the other supervisor asks the solver
        chat.release(MODEL)
        t.join(120)
        assert not t.is_alive()
    (res,) = results
    assert res.outcome == "cannot" and res.executed_ok, res.error  # the model said so: pri.say
    assert second != first and res.header.sender == second
    assert res.task_id == "t-1" and "answered by held-model" in res.code
    # the same submission, same id, once to each supervisor
    (a, id_a), (b, id_b) = watch.submissions
    assert {a, b} == {first, second} and id_a == id_b
    (retried,) = [e for e in watch.events if e.kind == "episode_retried"]
    assert retried.detail["lost"] == first and retried.detail["task_id"] == "t-1"
    assert retried.header.episode_id == res.header.episode_id  # in the episode's timeline


def test_a_second_loss_is_raised_not_retried_again(tmp_path: Path, chat: ChatServer) -> None:
    """Only once: with both supervisors killed in turn the submitter gets `PeerLost`."""
    dep = _deployment(tmp_path, chat, supervisors=2)
    with dep.controller() as node, dep:
        dep.wait_ready(node)
        watch = _Watch(node)
        node.subscribe(topics.Topic(f"triplebus/{NS}/rpc/solver/*/req", SolveRequest),
                       watch.on_solve)  # fmt: skip
        errors: list[BaseException] = []

        def run() -> None:
            try:
                submit(node, "Say hello.", method="cfr", timeout=120)
            except BaseException as exc:
                errors.append(exc)

        t = threading.Thread(target=run)
        t.start()
        (first,) = watch.wait_solves(1)
        dep.kill(first)
        second = watch.wait_solves(2)[1]
        dep.kill(second)
        t.join(120)
        assert not t.is_alive()
        chat.release(MODEL)
    (err,) = errors
    assert isinstance(err, PeerLost) and err.instance == second
