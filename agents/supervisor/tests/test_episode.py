"""The supervisor's episode logic against scripted roles on a FakeBus (no Zenoh, no model)."""

from __future__ import annotations

import json
from typing import Any

import msgspec
import pytest
from triplebus.agents.simplifier import Simplifier
from triplebus.agents.solver import Solver
from triplebus.agents.summarizer import Summarizer
from triplebus.agents.supervisor import Supervisor, SupervisorConfig
from triplebus.llm import LLMCall, LLMClient, LLMReply, LLMTruncated
from triplebus.runtime import FakeNetwork, NodeConfig
from triplebus.schemas import (
    EpisodeResult,
    ExecuteRequest,
    ExecuteResult,
    Goal,
    LibraryAppend,
    LibraryUpdate,
    Message,
    ModelConfig,
    ObjectObservation,
    ObjectPose,
    ResetRequest,
    RetrieveRequest,
    RetrieveResult,
    SceneObservation,
    SkillVerdict,
    SolveRequest,
    TaskSubmission,
    WorldState,
)

GOOD = "pri.gripper_ctrl('close')"
MOVED = WorldState(
    gripper_pos=(0.45, 0.0, 0.24),
    gripper_state="close",
    objects={"red_block": ObjectPose(position=(0.5, 0.2, 0.44))},
)


class Scripted:
    """A stand-in backend: answers by role; the solver's first attempt has a bug."""

    name = "scripted"
    model = "scripted-1"

    def __init__(self) -> None:
        self.calls: list[LLMCall] = []

    def complete(self, call: LLMCall) -> LLMReply:
        self.calls.append(call)
        if call.role == "simplifier":
            text = json.dumps({"tasks": ["close the gripper"], "unresolved": [], "cannot": ""})
        elif call.role == "solver":
            req = call.request
            assert isinstance(req, SolveRequest)
            code = GOOD if req.feedback else "pri.grab('purple_block')"
            text = f"Thought.\n```python\n{code}\n```"
        elif call.role == "summarizer":
            text = json.dumps(
                {
                    "api": {
                        "name": "close_it",
                        "signature": "close_it()",
                        "doc": "Close.",
                        "source": "def close_it():\n    pri.gripper_ctrl('close')\n",
                    },
                    "demo": {"task": "close the gripper", "thought": "", "code": "pri.close_it()"},
                }
            )
        else:
            text = json.dumps({"accept": True, "reason": ""})
        return LLMReply(text=text, model=self.model, backend=self.name)


def _client(backend: Scripted, role: str) -> LLMClient:
    return LLMClient(ModelConfig(), role=role, factory=lambda cfg: backend)  # type: ignore[arg-type,return-value]


def _pipeline(
    net: FakeNetwork, backend: Scripted, *, sim_error: bool = False, odd_library: bool = False
) -> dict[str, Any]:
    seen: dict[str, Any] = {"exec": [], "append": []}
    sim = net.node("sim", "w1")

    def sim_handle(req: Message) -> Message:
        if isinstance(req, ResetRequest):
            return SceneObservation(
                header=sim.header(parent=req),
                scene=req.scene,
                objects=[
                    ObjectObservation(
                        name="red_block", color="red", shape="square", position=(0.5, 0.2, 0.44)
                    )
                ],
            )
        assert isinstance(req, ExecuteRequest)
        seen["exec"].append(req)
        if "purple" in req.code or sim_error:
            return ExecuteResult(
                header=sim.header(parent=req),
                ok=False,
                error_kind="UnknownObjectError",
                error_message="no object 'purple_block'; valid: red_block",
                error_line=1,
            )
        return ExecuteResult(
            header=sim.header(parent=req),
            ok=True,
            final_state=MOVED,
            api_calls=["gripper_ctrl('close')"],
        )

    sim.serve(sim_handle)
    lib = net.node("library", "l1")

    def lib_handle(req: Message) -> Message:
        if isinstance(req, RetrieveRequest):
            assert req.queries, "the real library refuses a retrieval without queries"
            seen.setdefault("retrieve", []).append(req)
        if isinstance(req, RetrieveRequest) and odd_library:  # another version's answer
            return LibraryUpdate(header=lib.header(parent=req), version=9)
        if isinstance(req, RetrieveRequest):
            return RetrieveResult(header=lib.header(parent=req), demos=[], library_version=3)
        assert isinstance(req, LibraryAppend)
        seen["append"].append(req)
        return LibraryUpdate(
            header=lib.header(parent=req), version=4, added=[req.api.name if req.api else ""]
        )

    lib.serve(lib_handle)
    for role, cls in (("simplifier", Simplifier), ("solver", Solver), ("summarizer", Summarizer)):
        bus = net.node(role, f"{role}-1")
        bus.serve(cls(bus, _client(backend, role)).handle)  # type: ignore[arg-type]
    return seen


def _submit(
    net: FakeNetwork, cfg: SupervisorConfig, **kw: Any
) -> tuple[EpisodeResult, list[SkillVerdict]]:
    sup = net.node("supervisor", "sup-1")
    sup.serve(Supervisor(sup, cfg).handle)
    verdicts: list[SkillVerdict] = []
    from triplebus.schemas import topics

    cli = net.node("cli", "c1")
    cli.subscribe(topics.skill_verdict("default"), verdicts.append)
    sub = TaskSubmission(
        header=cli.header(episode_id="ep-1"), task_id="t1", instruction="Close it.", **kw
    )
    res = cli.request("supervisor", sub, timeout=5)
    assert isinstance(res, EpisodeResult)
    return res, verdicts


CFG = SupervisorConfig(node=NodeConfig(role="supervisor"))


def test_feedback_fixes_broken_code_and_goal_decides_success() -> None:
    net, backend = FakeNetwork(), Scripted()
    seen = _pipeline(net, backend)
    goal = Goal(
        gripper_pos=(0.45, 0.0, 0.24),
        gripper_state="close",
        objects={"red_block": (0.5, 0.2, 0.44)},
    )
    res, verdicts = _submit(net, CFG, goal=goal)
    assert res.outcome == "success" and res.score == pytest.approx(0.0)
    assert res.attempts == 2  # first attempt raised in the sim, the feedback fixed it
    solver_calls = [c for c in backend.calls if c.role == "solver"]
    assert "UnknownObjectError at line 1" in solver_calls[1].request.feedback  # type: ignore[union-attr]
    assert res.tasks == ["close the gripper"] and res.library_version == 4
    # Summary: verified by re-execution (exec #3 runs the demo with the new API) then appended.
    assert (
        seen["exec"][2].code.strip() == "pri.close_it()"
        and seen["exec"][2].apis[0].name == "close_it"
    )
    assert verdicts[0].accepted and verdicts[0].checks["reproduces"]
    assert res.learned == ["close_it"] and seen["append"][0].api.name == "close_it"
    assert set(res.stage_latency_s) >= {
        "observe",
        "simplify",
        "retrieve",
        "solve",
        "execute",
        "total",
    }
    assert res.header.episode_id == "ep-1"


def test_wrong_final_state_is_a_failure_and_nothing_is_learned() -> None:
    net, backend = FakeNetwork(), Scripted()
    seen = _pipeline(net, backend)
    goal = Goal(
        gripper_pos=(0.45, 0.1, 0.24), gripper_state="open", objects={"red_block": (0.5, 0.2, 0.44)}
    )
    res, _ = _submit(net, CFG, goal=goal)
    assert res.outcome == "failure"
    assert res.score == pytest.approx(0.1 + 0.05)
    assert seen["append"] == [] and res.learned == []


def test_persistent_execution_error_ends_with_error_after_bounded_attempts() -> None:
    net, backend = FakeNetwork(), Scripted()
    seen = _pipeline(net, backend, sim_error=True)
    res, _ = _submit(net, CFG)
    assert res.outcome == "error" and res.attempts == CFG.max_attempts
    assert "UnknownObjectError" in res.error
    assert len(seen["exec"]) == CFG.max_attempts


def test_missing_role_is_a_typed_outcome_not_a_crash() -> None:
    net = FakeNetwork()
    res, _ = _submit(net, SupervisorConfig(node=NodeConfig(role="supervisor")))
    assert res.outcome == "error" and "no live instance of role 'sim'" in res.error


def test_unknown_method_is_refused() -> None:
    net, backend = FakeNetwork(), Scripted()
    _pipeline(net, backend)
    res, _ = _submit(net, CFG, method="telepathy")
    assert res.outcome == "error" and "unknown method" in res.error


def test_critic_is_asked_and_can_veto_a_skill() -> None:
    class Vetoing(Scripted):
        def complete(self, call: LLMCall) -> LLMReply:
            if call.role == "critic":
                self.calls.append(call)
                text = json.dumps({"accept": False, "reason": "hard-codes red_block"})
                return LLMReply(text=text, model=self.model, backend=self.name)
            return super().complete(call)

    net, backend = FakeNetwork(), Vetoing()
    seen = _pipeline(net, backend)
    cfg = SupervisorConfig(node=NodeConfig(role="supervisor"), critic=True)
    res, verdicts = _submit(net, cfg)
    assert res.outcome == "executed" and res.learned == []
    assert [c.role for c in backend.calls].count("critic") == 1
    assert verdicts[0].checks["critic"] is False and not verdicts[0].accepted
    assert "critic: hard-codes red_block" in verdicts[0].reasons
    assert seen["append"] == []  # the gate held: nothing reached the library


def test_a_reply_of_the_wrong_type_ends_the_episode_with_a_result() -> None:
    # A library of another version answers retrieval with a LibraryUpdate: the supervisor
    # reports the episode as an error naming the stage and both types, and publishes it.
    net, backend = FakeNetwork(), Scripted()
    _pipeline(net, backend, odd_library=True)
    res, _ = _submit(net, CFG)
    assert res.outcome == "error"
    assert "retrieve: library answered LibraryUpdate to RetrieveRequest" in res.error
    assert "expected RetrieveResult" in res.error


def test_unresolved_parts_reach_the_solver_typed_not_as_tasks() -> None:
    class Unsure(Scripted):
        def complete(self, call: LLMCall) -> LLMReply:
            if call.role == "simplifier":
                self.calls.append(call)
                text = json.dumps(
                    {
                        "tasks": ["close the gripper"],
                        "unresolved": ["the purple thing"],
                        "cannot": "no object is purple",
                    }
                )
                return LLMReply(text=text, model=self.model, backend=self.name)
            return super().complete(call)

    net, backend = FakeNetwork(), Unsure()
    _pipeline(net, backend)
    res, _ = _submit(net, CFG)
    solves = [c.request for c in backend.calls if c.role == "solver"]
    assert solves and all(isinstance(r, SolveRequest) for r in solves)
    for req in solves:
        assert isinstance(req, SolveRequest)
        assert req.tasks == ["close the gripper"]
        assert req.unresolved == ["the purple thing"] and req.cannot == "no object is purple"
    assert res.tasks == ["close the gripper"] and res.unresolved == ["the purple thing"]


def test_nothing_doable_still_retrieves_by_the_request_and_the_solver_reports_it() -> None:
    class Impossible(Scripted):
        def complete(self, call: LLMCall) -> LLMReply:
            if call.role == "simplifier":
                self.calls.append(call)
                text = json.dumps({"tasks": [], "unresolved": [], "cannot": "no purple block"})
                return LLMReply(text=text, model=self.model, backend=self.name)
            return super().complete(call)

    net, backend = FakeNetwork(), Impossible()
    seen = _pipeline(net, backend)
    res, _ = _submit(net, CFG)
    assert [r.queries for r in seen["retrieve"]] == [["Close it."]]
    solve = next(c.request for c in backend.calls if c.role == "solver")
    assert (
        isinstance(solve, SolveRequest) and solve.tasks == [] and solve.cannot == "no purple block"
    )
    assert res.outcome != "error", res.error


class CutOffSolver(Scripted):
    """Every solver answer is cut off at its token budget, as Qwen's long programs were."""

    def complete(self, call: LLMCall) -> LLMReply:
        if call.role == "solver":
            self.calls.append(call)
            raise LLMTruncated(model=self.model, max_tokens=8, got="```python\npri.gr")
        return super().complete(call)


def test_a_solver_that_gives_up_still_reports_its_model_calls() -> None:
    # Two attempts, each an answer and its retry with twice the budget, all cut off: the
    # episode is an error, and its solve stage still counts the four calls it waited for.
    net, backend = FakeNetwork(), CutOffSolver()
    _pipeline(net, backend)
    res, _ = _submit(net, CFG)
    assert res.outcome == "error" and "LLMTruncated" in res.error
    assert [c.role for c in backend.calls].count("solver") == 4
    assert res.llm_usage["solve"].calls == 4 and res.llm_usage["solve"].latency_s > 0
    assert res.llm_usage["simplify"].calls == 1


def test_an_answer_the_simplifier_cannot_use_still_counts_its_call() -> None:
    class Rambling(Scripted):
        def complete(self, call: LLMCall) -> LLMReply:
            if call.role == "simplifier":
                return LLMReply(
                    text="Sure! Here are the tasks.",
                    model="m",
                    backend="b",
                    prompt_tokens=120,
                    completion_tokens=7,
                )
            return super().complete(call)

    net, backend = FakeNetwork(), Rambling()
    _pipeline(net, backend)
    res, _ = _submit(net, CFG)
    assert res.outcome == "error" and "LLMMalformedResponse" in res.error
    assert res.llm_usage["simplify"].calls == 1
    assert (
        res.llm_usage["simplify"].prompt_tokens,
        res.llm_usage["simplify"].completion_tokens,
    ) == (
        120,
        7,
    )
    assert "solve" not in res.llm_usage


def test_a_skill_the_model_annotated_is_learned_without_its_annotations() -> None:
    class Annotating(Scripted):
        def complete(self, call: LLMCall) -> LLMReply:
            reply = super().complete(call)
            if call.role != "summarizer":
                return reply
            text = reply.text.replace(
                "def close_it():", "def close_it(width: float = 0.0) -> None:"
            )
            return msgspec.structs.replace(reply, text=text)

    net, backend = FakeNetwork(), Annotating()
    seen = _pipeline(net, backend)
    res, verdicts = _submit(net, CFG)
    assert res.outcome == "executed" and verdicts[0].accepted, verdicts[0].reasons
    assert res.learned == ["close_it"]
    assert seen["append"][0].api.source.startswith("def close_it(width = 0.0):\n")
