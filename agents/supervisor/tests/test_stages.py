"""The supervisor's routing against stand-in roles on a FakeBus (no Zenoh, no model): which
requests each method sends, perception mode, stages that do not answer, and the model time
and tokens the role results report.

Every stand-in answers at once (FakeBus delivers synchronously) unless it is told to keep
quiet, so a quiet stage is the only one that waits, for its own (short) timeout.
"""

from __future__ import annotations

from typing import Any

import pytest
from triplebus.agents.supervisor import METHODS, StageTimeouts, Supervisor, SupervisorConfig
from triplebus.runtime import FakeBus, FakeNetwork, NodeConfig
from triplebus.schemas import (
    ApiDef,
    CameraFrame,
    CameraInfo,
    CritiqueRequest,
    CritiqueResult,
    Demonstration,
    EpisodeResult,
    ExecuteRequest,
    ExecuteResult,
    LibraryAppend,
    LibraryUpdate,
    LLMExchange,
    LLMUsage,
    Message,
    ObjectObservation,
    ObjectPose,
    PerceiveRequest,
    RenderRequest,
    ResetRequest,
    RetrieveRequest,
    RetrieveResult,
    SceneObservation,
    SimplifyRequest,
    SimplifyResult,
    SkillProposal,
    SkillVerdict,
    SolveRequest,
    SolveResult,
    SummarizeRequest,
    TaskSubmission,
    WorldState,
    topics,
)

GOOD = "pri.gripper_ctrl('close')\n"
BUGGY = "pri.grab('purple_block')\n"
INSTRUCTION = "Close it."
MOVED = WorldState(
    gripper_pos=(0.45, 0.0, 0.24),
    gripper_state="close",
    objects={"red_block": ObjectPose(position=(0.5, 0.2, 0.44))},
)
RED = ObjectObservation(name="red_block", color="red", shape="square", position=(0.5, 0.2, 0.44))
SKILL = ApiDef(
    name="close_it",
    signature="close_it()",
    doc="Close the gripper.",
    source="def close_it():\n    pri.gripper_ctrl('close')\n",
    builtin=False,
)
LEARNED = ApiDef(
    name="open_it",
    signature="open_it()",
    doc="Open the gripper.",
    source="def open_it():\n    pri.gripper_ctrl('open')\n",
    builtin=False,
)
DEMO = Demonstration(id="d1", task="close the gripper", code="pri.gripper_ctrl('close')")

# What each role's model calls cost per answer (made-up figures the sums are checked against).
USAGE = {
    "simplifier": LLMUsage(calls=1, latency_s=0.25, prompt_tokens=100, completion_tokens=10),
    "solver": LLMUsage(calls=2, latency_s=1.5, prompt_tokens=400, completion_tokens=40),
    "summarizer": LLMUsage(calls=1, latency_s=0.5, prompt_tokens=200, completion_tokens=20),
    "critic": LLMUsage(calls=1, latency_s=0.125, prompt_tokens=50, completion_tokens=5),
}


class Roles:
    """Stand-ins for every role and service the supervisor asks.

    Args:
        net: the FakeNetwork they join.
        quiet: `(role, request type)` pairs the stand-in never answers.
        buggy_first: the solver's first attempt fails in the sim (later ones, given feedback,
            succeed).
        no_perception: leave the perception stand-in out.
    """

    def __init__(
        self,
        net: FakeNetwork,
        *,
        quiet: frozenset[tuple[str, type[Message]]] = frozenset(),
        buggy_first: bool = False,
        no_perception: bool = False,
    ) -> None:
        self.net, self.quiet, self.buggy_first = net, quiet, buggy_first
        self.handlers = {
            "sim": self._sim,
            "perception": self._perception,
            "simplifier": self._simplifier,
            "library": self._library,
            "solver": self._solver,
            "summarizer": self._summarizer,
        }
        self.nodes: dict[str, FakeBus] = {}
        for role, handler in self.handlers.items():
            if role == "perception" and no_perception:
                continue
            node = net.node(role, f"{role}-1")
            self.nodes[role] = node
            node.serve(self._serving(role, handler))

    def _serving(self, role: str, handler: Any) -> Any:
        def serve(req: Message) -> Message | None:
            if (role, type(req)) in self.quiet:
                return None  # never answers: the requester's timeout decides
            reply: Message = handler(self.nodes[role], req)
            return reply

        return serve

    # --- the stand-ins ------------------------------------------------------------------

    def _sim(self, bus: FakeBus, req: Message) -> Message:
        match req:
            case ResetRequest():
                return SceneObservation(
                    header=bus.header(parent=req), scene=req.scene, objects=[RED]
                )
            case RenderRequest():
                cam = CameraInfo(
                    width=2, height=1, fx=1, fy=1, cx=1, cy=0.5, world_from_camera=[0.0] * 16
                )
                return CameraFrame(
                    header=bus.header(parent=req),
                    frame_id="sim-1/1",
                    stamp_ns=1,
                    camera=cam,
                    rgb=bytes(6),
                    depth=bytes(8),
                )
            case ExecuteRequest() if "purple" in req.code:
                return ExecuteResult(
                    header=bus.header(parent=req),
                    ok=False,
                    error_kind="UnknownObjectError",
                    error_message="no object 'purple_block'; valid: red_block",
                    error_line=1,
                )
            case ExecuteRequest():
                calls = ["gripper_ctrl('close')"]
                return ExecuteResult(
                    header=bus.header(parent=req), ok=True, final_state=MOVED, api_calls=calls
                )
        raise TypeError(f"sim stand-in: {type(req).__name__}")

    def _perception(self, bus: FakeBus, req: Message) -> Message:
        # As the perception service: a request without a frame is rendered by a sim worker.
        assert isinstance(req, PerceiveRequest)
        frame = req.frame
        if frame is None:
            ask = RenderRequest(
                header=bus.header(parent=req), scene=req.scene, layout_seed=req.layout_seed
            )
            got = bus.request("sim", ask, timeout=req.render_timeout_s)
            assert isinstance(got, CameraFrame)
            frame = got
        return SceneObservation(
            header=bus.header(parent=req),
            scene=req.scene,
            source="perception",
            objects=[RED],
            frame_id=frame.frame_id,
        )

    def _simplifier(self, bus: FakeBus, req: Message) -> Message:
        return SimplifyResult(
            header=bus.header(parent=req),
            tasks=["close the gripper"],
            model="standin:simplifier",
            llm_usage=USAGE["simplifier"],
        )

    def _library(self, bus: FakeBus, req: Message) -> Message:
        if isinstance(req, RetrieveRequest):
            return RetrieveResult(
                header=bus.header(parent=req), demos=[DEMO], apis=[LEARNED], library_version=3
            )
        assert isinstance(req, LibraryAppend)
        return LibraryUpdate(header=bus.header(parent=req), version=4, added=["api:close_it"])

    def _solver(self, bus: FakeBus, req: Message) -> Message:
        assert isinstance(req, SolveRequest)
        code = BUGGY if self.buggy_first and req.attempt == 1 else GOOD
        return SolveResult(
            header=bus.header(parent=req),
            code=code,
            model="standin:solver",
            llm_usage=USAGE["solver"],
        )

    def _summarizer(self, bus: FakeBus, req: Message) -> Message:
        if isinstance(req, CritiqueRequest):
            return CritiqueResult(
                header=bus.header(parent=req), accept=True, llm_usage=USAGE["critic"]
            )
        assert isinstance(req, SummarizeRequest)
        demo = Demonstration(id="learned", task="close the gripper", code="pri.close_it()")
        return SkillProposal(
            header=bus.header(parent=req),
            api=SKILL,
            demo=demo,
            model="standin:summarizer",
            llm_usage=USAGE["summarizer"],
        )


def _config(**kw: Any) -> SupervisorConfig:
    return SupervisorConfig(node=NodeConfig(role="supervisor"), **kw)


def _run(net: FakeNetwork, cfg: SupervisorConfig, **kw: Any) -> EpisodeResult:
    sup = net.node("supervisor", "sup-1")
    sup.serve(Supervisor(sup, cfg).handle)
    cli = net.node("cli", "c1")
    sub = TaskSubmission(
        header=cli.header(episode_id="ep-1"), task_id="t1", instruction=INSTRUCTION, **kw
    )
    res = cli.request("supervisor", sub, timeout=30)
    assert isinstance(res, EpisodeResult)
    return res


def _sent(net: FakeNetwork, tp: type[Message]) -> list[Any]:
    """The messages of one type that went over the bus, in order."""
    return net.messages(tp)


# --- the methods ---------------------------------------------------------------------------

# method: (simplify, retrieve, summarize, solver prompt, attempts with a buggy first attempt)
ROUTES: dict[str, tuple[bool, bool, bool, str, int]] = {
    "triple-s": (True, True, True, "", 2),
    "no-simplifier": (False, True, True, "", 2),
    "no-summarizer": (True, True, False, "", 2),
    "no-feedback": (True, True, True, "", 1),
    "cfr": (False, False, False, "cfr", 1),
    "fltrnn": (True, False, False, "fltrnn", 1),
    "voyager": (False, True, True, "voyager", 2),
}


def test_every_method_has_a_route_below() -> None:
    assert set(ROUTES) == set(METHODS)


@pytest.mark.parametrize("name", sorted(ROUTES))
def test_a_method_sends_the_requests_of_its_stages(name: str) -> None:
    simplify, retrieve, summarize, prompt, _ = ROUTES[name]
    net = FakeNetwork()
    Roles(net)
    res = _run(net, _config(), method=name)
    assert res.outcome == "executed", res.error
    assert len(_sent(net, SimplifyRequest)) == int(simplify)
    assert len(_sent(net, RetrieveRequest)) == int(retrieve)
    (solve,) = _sent(net, SolveRequest)
    assert solve.prompt_version == prompt
    # Without the simplifier the instruction is the one task; without retrieval the solver
    # sees no demonstrations and no learned APIs, and the program runs without them.
    assert solve.tasks == (["close the gripper"] if simplify else [INSTRUCTION]) == res.tasks
    assert (solve.demos, solve.apis) == (([DEMO], [LEARNED]) if retrieve else ([], []))
    execs = _sent(net, ExecuteRequest)
    assert execs[0].code == GOOD and execs[0].apis == solve.apis
    assert res.library_version == (4 if summarize else 3 if retrieve else 0)
    # The Summary stage: a proposal, its re-execution with the new API, then the library.
    assert len(_sent(net, SummarizeRequest)) == int(summarize)
    assert len(execs) == (2 if summarize else 1)
    assert len(_sent(net, LibraryAppend)) == int(summarize)
    assert res.learned == (["close_it"] if summarize else [])
    assert _sent(net, CritiqueRequest) == []  # only with `critic = true`
    assert res.models["solver"] == "standin:solver"
    assert ("simplifier" in res.models) == simplify and ("summarizer" in res.models) == summarize


@pytest.mark.parametrize("name", sorted(ROUTES))
def test_a_method_with_feedback_retries_and_one_without_stops_at_the_error(name: str) -> None:
    attempts = ROUTES[name][4]
    net = FakeNetwork()
    Roles(net, buggy_first=True)
    res = _run(net, _config(), method=name)
    solves = _sent(net, SolveRequest)
    assert [s.attempt for s in solves] == list(range(1, attempts + 1))
    assert res.attempts == attempts
    if attempts == 1:
        assert res.outcome == "error" and "UnknownObjectError (line 1)" in res.error
        assert res.code == BUGGY and _sent(net, SummarizeRequest) == []
    else:
        assert res.outcome == "executed" and res.code == GOOD
        assert solves[1].previous_code == BUGGY
        assert solves[1].feedback.startswith("UnknownObjectError at line 1: no object")


def test_max_attempts_bounds_the_feedback_loop() -> None:
    class AlwaysBuggy(Roles):
        def _solver(self, bus: FakeBus, req: Message) -> Message:
            assert isinstance(req, SolveRequest)
            return SolveResult(header=bus.header(parent=req), code=BUGGY)

    net = FakeNetwork()
    AlwaysBuggy(net)
    res = _run(net, _config(max_attempts=4))
    assert res.outcome == "error" and res.attempts == 4
    assert len(_sent(net, SolveRequest)) == len(_sent(net, ExecuteRequest)) == 4


# --- perception mode ------------------------------------------------------------------------


@pytest.mark.parametrize("asked_by", ["config", "submission"])
def test_perception_mode_asks_perception_which_fetches_the_frame_itself(asked_by: str) -> None:
    net = FakeNetwork()
    Roles(net)
    cfg = _config(perception=asked_by == "config")
    res = _run(net, cfg, perception=asked_by == "submission", layout_seed=7, scene="partial")
    assert res.outcome == "executed", res.error
    (ask,) = _sent(net, PerceiveRequest)
    assert ask.header.sender == "sup-1" and ask.frame is None
    assert (ask.scene, ask.layout_seed) == ("partial", 7)
    assert ask.render_timeout_s == cfg.timeouts.observe
    # The supervisor renders and resets nothing itself: perception asks the sim for the frame.
    assert _sent(net, ResetRequest) == []
    (render,) = _sent(net, RenderRequest)
    assert render.header.sender == "perception-1" and render.header.parent_id == ask.header.msg_id
    assert (render.scene, render.layout_seed) == ("partial", 7)
    assert render.header.episode_id == "ep-1"
    # The frame crossed the bus once: the sim's reply to perception.
    frames = [(k, p) for k, p in net.log if b'"type":"CameraFrame"' in p]
    assert [k for k, _ in frames] == [topics.rpc_reply("default", "sim", "sim-1").key]
    (simplify,) = _sent(net, SimplifyRequest)
    assert simplify.scene.source == "perception" and simplify.scene.frame_id == "sim-1/1"
    assert "perceive" in res.stage_latency_s and "observe" not in res.stage_latency_s


def test_without_perception_the_sim_reports_ground_truth() -> None:
    net = FakeNetwork()
    Roles(net)
    res = _run(net, _config(), layout_seed=5)
    assert res.outcome == "executed"
    (reset,) = _sent(net, ResetRequest)
    assert reset.layout_seed == 5
    assert _sent(net, PerceiveRequest) == [] and _sent(net, RenderRequest) == []
    assert _sent(net, SimplifyRequest)[0].scene.source == "ground_truth"
    assert "observe" in res.stage_latency_s and "perceive" not in res.stage_latency_s


def test_perception_mode_without_a_perception_service_is_a_typed_error() -> None:
    net = FakeNetwork()
    Roles(net, no_perception=True)
    res = _run(net, _config(perception=True))
    assert res.outcome == "error" and "no live instance of role 'perception'" in res.error
    assert _sent(net, SimplifyRequest) == []


# --- stages that do not answer --------------------------------------------------------------

QUICK = StageTimeouts(
    observe=0.2,
    perceive=0.2,
    simplify=0.2,
    retrieve=0.2,
    solve=0.2,
    execute=0.2,
    summarize=0.2,
    critic=0.2,
    learn=0.2,
)

# stage: (quiet role, its request type, perception mode, the next stage's request)
QUIET: dict[str, tuple[str, type[Message], bool, type[Message]]] = {
    "observe": ("sim", ResetRequest, False, SimplifyRequest),
    "perceive": ("perception", PerceiveRequest, True, SimplifyRequest),
    "simplify": ("simplifier", SimplifyRequest, False, RetrieveRequest),
    "retrieve": ("library", RetrieveRequest, False, SolveRequest),
    "solve": ("solver", SolveRequest, False, ExecuteRequest),
    "execute": ("sim", ExecuteRequest, False, SummarizeRequest),
}


@pytest.mark.parametrize("stage", sorted(QUIET))
def test_a_stage_that_does_not_answer_ends_the_episode_with_a_timeout_result(stage: str) -> None:
    role, request, perception, after = QUIET[stage]
    net = FakeNetwork()
    Roles(net, quiet=frozenset({(role, request)}))
    # The episode's deadline bounds `execute`, whose wait is its timeout + 10 s of grace.
    res = _run(net, _config(timeouts=QUICK, perception=perception), timeout_s=2.0)
    assert res.outcome == "timeout"
    assert res.error.startswith(f"{stage}: no reply from {role}/{role}-1 to {request.__name__}")
    assert stage in res.stage_latency_s and "total" in res.stage_latency_s
    assert _sent(net, after) == []  # nothing after the stage that did not answer
    # Answered like any other result: the reply to the submission, the one copy on the bus.
    published = net.messages(EpisodeResult)
    assert [(r.header.episode_id, r.outcome) for r in published] == [("ep-1", "timeout")]


def test_a_render_that_does_not_come_is_the_episode_timing_out_in_perceive() -> None:
    net = FakeNetwork()
    Roles(net, quiet=frozenset({("sim", RenderRequest)}))
    res = _run(net, _config(timeouts=QUICK, perception=True))
    assert res.outcome == "timeout"
    assert res.error.startswith("perceive: perception/perception-1 answered RequestTimeout")
    assert "no reply from sim/sim-1 to RenderRequest" in res.error


def test_the_episode_deadline_bounds_a_stage_with_a_longer_timeout() -> None:
    net = FakeNetwork()
    Roles(net, quiet=frozenset({("solver", SolveRequest)}))
    res = _run(net, _config(), timeout_s=0.3)  # the solve stage alone would wait 180 s
    assert res.outcome == "timeout" and res.error.startswith("solve: no reply from solver")
    assert _sent(net, ExecuteRequest) == []


def test_an_episode_out_of_time_before_a_stage_does_not_send_it() -> None:
    net = FakeNetwork()
    Roles(net)
    res = _run(net, _config(), timeout_s=0.0)
    assert res.outcome == "timeout" and res.error == "episode exceeded 0.0 s before observe"
    assert _sent(net, ResetRequest) == [] and _sent(net, SimplifyRequest) == []


def test_a_summary_that_does_not_come_leaves_the_outcome_standing() -> None:
    net = FakeNetwork()
    Roles(net, quiet=frozenset({("summarizer", SummarizeRequest)}))
    res = _run(net, _config(timeouts=QUICK))
    assert res.outcome == "executed" and res.error == "" and res.learned == []
    assert _sent(net, LibraryAppend) == [] and _sent(net, SkillVerdict) == []


def test_a_critic_that_does_not_answer_rejects_the_skill() -> None:
    net = FakeNetwork()
    Roles(net, quiet=frozenset({("summarizer", CritiqueRequest)}))
    res = _run(net, _config(timeouts=QUICK, critic=True))
    assert res.outcome == "executed" and res.learned == []
    (verdict,) = _sent(net, SkillVerdict)
    assert not verdict.accepted and verdict.checks["critic"] is False
    assert any(r.startswith("critic: verify: no reply from summarizer") for r in verdict.reasons)
    assert _sent(net, LibraryAppend) == []


# --- model time and tokens from the role results ------------------------------------------


class Logging(Roles):
    """A solver that also publishes its model calls as exchanges, as `LLMRole` does."""

    def _solver(self, bus: FakeBus, req: Message) -> Message:
        exchange = LLMExchange(
            header=bus.header(parent=req),
            role="solver",
            backend="standin",
            model="m",
            messages=[],
            latency_s=1000.0,  # were exchanges counted, this would show
        )
        bus.publish(topics.llm(bus.ns, "solver", bus.instance), exchange)
        return super()._solver(bus, req)


def test_llm_time_and_tokens_are_summed_per_stage_from_the_role_results() -> None:
    net = FakeNetwork()
    Logging(net, buggy_first=True)
    res = _run(net, _config(critic=True))
    exchanges = net.messages(LLMExchange)
    assert len(exchanges) == 2 and {e.header.episode_id for e in exchanges} == {"ep-1"}
    assert res.outcome == "executed" and res.learned == ["close_it"]
    solver = USAGE["solver"]
    assert res.llm_usage == {
        "simplify": USAGE["simplifier"],
        "solve": solver + solver,  # two attempts, each answer from two model calls
        "summarize": USAGE["summarizer"],
        "verify": USAGE["critic"],
    }
    assert res.llm_usage["solve"] == LLMUsage(
        calls=4, latency_s=3.0, prompt_tokens=800, completion_tokens=80
    )
    assert res.llm_latency_s == pytest.approx(0.25 + 3.0 + 0.5 + 0.125)
    assert sum(u.prompt_tokens for u in res.llm_usage.values()) == 100 + 800 + 200 + 50


def test_role_results_without_usage_count_nothing() -> None:
    class Older(Roles):
        """Roles of a version that reported no model usage."""

        def _solver(self, bus: FakeBus, req: Message) -> Message:
            return SolveResult(header=bus.header(parent=req), code=GOOD)

        def _simplifier(self, bus: FakeBus, req: Message) -> Message:
            return SimplifyResult(header=bus.header(parent=req), tasks=["close the gripper"])

    net = FakeNetwork()
    Older(net)
    res = _run(net, _config(), learn=False)
    assert res.outcome == "executed"
    assert res.llm_usage == {} and res.llm_latency_s == 0.0
