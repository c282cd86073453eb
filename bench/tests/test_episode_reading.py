"""How the bench reads episode results: the real supervisor on a FakeBus with stand-in roles
(no processes, no model) ends episodes in every way it can, and the bench tells the stage each
failed in (`failure_stage`), what its Summary stage did (`LearningLog`) and what its model
calls cost (`llm_usage_of`). The program errors are the sim's own: each program below runs in
a real sandbox first, and the supervisor gets that outcome."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest
from triplebus.agents.supervisor import StageTimeouts, Supervisor, SupervisorConfig
from triplebus.bench.failures import failure_stage
from triplebus.bench.learning import LearningLog
from triplebus.bench.metrics import Row
from triplebus.bench.runner import score_row
from triplebus.bench.suite import BenchTask, Suite
from triplebus.runtime import FakeBus, FakeNetwork, NodeConfig
from triplebus.schemas import (
    ApiDef,
    Demonstration,
    EpisodeResult,
    ExecuteRequest,
    ExecuteResult,
    Goal,
    LibraryAppend,
    LibraryUpdate,
    Message,
    ObjectPose,
    ResetRequest,
    RetrieveRequest,
    RetrieveResult,
    SceneObservation,
    SimplifyRequest,
    SimplifyResult,
    SkillProposal,
    SolveRequest,
    SolveResult,
    SummarizeRequest,
    TaskSubmission,
    WorldState,
)

REACHED = WorldState(
    gripper_pos=(0.45, 0.0, 0.24),
    gripper_state="close",
    objects={"red_block": ObjectPose(position=(0.5, 0.2, 0.44))},
)
GOAL = Goal(gripper_pos=(0.45, 0.0, 0.24), gripper_state="close", objects={})
FAR = Goal(gripper_pos=(0.1, 0.3, 0.5), gripper_state="open", objects={})
SKILL = ApiDef(
    name="close_it",
    signature="close_it()",
    doc="Close the gripper.",
    source="def close_it():\n    pri.gripper_ctrl('close')\n",
    builtin=False,
)
TASK = BenchTask(
    index=4,
    instruction="Close the gripper.",
    code="pri.gripper_ctrl('close')\n",
    family="open_close_reset",
    level=1,
    implicit=0,
    api_calls=1,
    published=None,
    goal=GOAL,
)
SUITE = Suite(
    path="", digest="0" * 64, scene="observable", tasks=[TASK], initial=None, fidelity={},
    layout_seeds=[],
)  # fmt: skip

# program -> (stage with one attempt, error kind)
PROGRAMS: dict[str, tuple[str, str]] = {
    "pri.grab('red_block'\n": ("code", "syntax"),
    "import os\n": ("code", "rejected"),
    "pri.grab('purple_block')\n": ("code", "unknown_object"),
    "pri.grab('red_block', 1, 2)\n": ("code", "api_usage"),
    "pri.gripper_ctrl('half')\n": ("code", "api_usage"),
    "name = 'purple' + '_block'\npri.grab(name)\n": ("execution", "unknown_object"),
    "s = 'half'\npri.gripper_ctrl(s)\n": ("execution", "api_usage"),
    "x = 1 / 0\n": ("execution", "runtime_error"),
    "foo()\n": ("execution", "name_error"),
}


class LLMMalformedResponse(Exception):
    """As the solver raises it when its model's answer has no usable program (same name)."""


class Roles:
    """Stand-ins: the sim answers every policy program with `outcome` (a verification's
    re-execution with `reproduce`), the solver writes `code` (or raises `solver_error`), the
    summarizer proposes `proposal` (or raises `summarizer_error`)."""

    def __init__(
        self,
        net: FakeNetwork,
        *,
        outcome: ExecuteResult | None = None,
        code: str = "pri.gripper_ctrl('close')\n",
        solver_error: Exception | None = None,
        proposal: tuple[ApiDef | None, str] = (None, "nothing worth an API"),
        summarizer_error: Exception | None = None,
        reproduce: bool = True,
        quiet: str = "",
    ) -> None:
        self.outcome, self.code, self.solver_error = outcome, code, solver_error
        self.proposal, self.summarizer_error, self.reproduce = proposal, summarizer_error, reproduce
        for role in ("sim", "simplifier", "library", "solver", "summarizer"):
            node = net.node(role, f"{role}-1")
            node.serve(self._serving(node, role, quiet == role))

    def _serving(self, bus: FakeBus, role: str, quiet: bool) -> Any:
        def serve(req: Message) -> Message | None:
            return None if quiet else self._answer(bus, role, req)

        return serve

    def _answer(self, bus: FakeBus, role: str, req: Message) -> Message:
        h = bus.header(parent=req)
        match req:
            case ResetRequest():
                return SceneObservation(header=h, scene=req.scene)
            case SimplifyRequest():
                return SimplifyResult(header=h, tasks=["close the gripper"])
            case RetrieveRequest():
                return RetrieveResult(header=h, demos=[], apis=[], library_version=1)
            case SolveRequest():
                if self.solver_error is not None:
                    raise self.solver_error
                return SolveResult(header=h, code=self.code)
            case ExecuteRequest() if any(a.name == SKILL.name for a in req.apis):
                if self.reproduce:
                    return ExecuteResult(header=h, ok=True, final_state=REACHED)
                return ExecuteResult(header=h, ok=False, error_kind="runtime_error",
                                     error_message="ValueError: no")  # fmt: skip
            case ExecuteRequest():
                if self.outcome is None:
                    return ExecuteResult(header=h, ok=True, final_state=REACHED)
                return msgspec_replace(self.outcome, header=h)
            case SummarizeRequest():
                if self.summarizer_error is not None:
                    raise self.summarizer_error
                api, reason = self.proposal
                demo = Demonstration(id="", task="close the gripper", code="close_it()\n")
                return SkillProposal(header=h, api=api, demo=demo if api else None, reason=reason)
            case LibraryAppend():
                return LibraryUpdate(header=h, version=2, added=["api:close_it"])
        raise TypeError(f"{role} stand-in: {type(req).__name__}")


def msgspec_replace(msg: ExecuteResult, **kw: Any) -> ExecuteResult:
    import msgspec

    return msgspec.structs.replace(msg, **kw)


def _episode(
    net: FakeNetwork, method: str = "triple-s", goal: Goal = GOAL, **cfg: Any
) -> tuple[EpisodeResult, LearningLog]:
    sup = net.node("supervisor", "sup-1")
    sup.serve(Supervisor(sup, SupervisorConfig(node=NodeConfig(role="supervisor"), **cfg)).handle)
    cli = net.node("cli", "c1")
    log = LearningLog(cli)
    sub = TaskSubmission(
        header=cli.header(episode_id="ep-1"),
        task_id="t",
        instruction=TASK.instruction,
        method=method,
        goal=goal,
    )
    res = cli.request("supervisor", sub, timeout=30)
    assert isinstance(res, EpisodeResult)
    return res, log


def _row(res: EpisodeResult, log: LearningLog | None = None, task: BenchTask = TASK) -> Row:
    learning = None
    if log is not None:
        learning = log.take(res.header.episode_id, "summarize" in res.stage_latency_s, 0.0)
    return score_row(task, res, method="m", run=0, epoch=0, suite=SUITE, learning=learning)


@pytest.fixture(scope="module")
def sim_outcomes() -> dict[str, ExecuteResult]:
    """Each program of PROGRAMS as the sim's sandbox reports it."""
    from triplebus.services.sim import SandboxPool

    out = {}
    with SandboxPool(1) as pool:
        for code in PROGRAMS:
            o = pool.execute(code, scene="observable")
            assert not o.ok, code
            out[code] = ExecuteResult(
                header=FakeNetwork().node("sim").header(),
                ok=False,
                error_kind=o.error_kind,
                error_message=o.error_message,
                error_line=o.error_line,
            )
    return out


@pytest.mark.parametrize("code", sorted(PROGRAMS))
def test_a_failed_program_is_code_or_execution_and_feedback_exhausted_after_retries(
    code: str, sim_outcomes: dict[str, ExecuteResult]
) -> None:
    stage, kind = PROGRAMS[code]
    outcome = sim_outcomes[code]
    assert outcome.error_kind == kind
    res, _ = _episode(_net(Roles, outcome=outcome, code=code), method="no-feedback")
    assert (res.outcome, res.attempts) == ("error", 1)
    assert failure_stage(_row(res)) == (stage, kind), res.error
    # With feedback every attempt fails the same way: the stage is the exhausted loop.
    res, _ = _episode(_net(Roles, outcome=outcome, code=code), method="triple-s", max_attempts=3)
    assert res.attempts == 3
    assert failure_stage(_row(res)) == ("feedback exhausted", f"{stage}: {kind}")


def _net(cls: type[Roles], **kw: Any) -> FakeNetwork:
    net = FakeNetwork()
    cls(net, **kw)
    return net


def test_a_solver_refusing_its_models_answer_is_a_code_failure() -> None:
    err = LLMMalformedResponse("expected exactly one ```python block, got 4")
    res, _ = _episode(_net(Roles, solver_error=err))
    row = _row(res)
    assert res.outcome == "error" and res.error.startswith("solve: ")
    assert failure_stage(row) == ("code", "LLMMalformedResponse")
    assert row.code == "" and not row.executed


def test_a_stage_that_does_not_answer_is_a_timeout_of_that_stage() -> None:
    net = _net(Roles, quiet="simplifier")
    res, _ = _episode(net, timeouts=StageTimeouts(simplify=0.2))
    assert res.outcome == "timeout"
    assert failure_stage(_row(res)) == ("timeout", "simplify")


def test_a_program_that_runs_but_misses_the_goal_and_a_success() -> None:
    res, _ = _episode(_net(Roles), goal=FAR, learn=False)
    far = dataclasses.replace(TASK, goal=FAR)
    assert res.outcome == "failure" and failure_stage(_row(res, task=far)) == ("goal missed", "")
    res, _ = _episode(_net(Roles), learn=False)
    row = _row(res)
    assert row.success and failure_stage(row) is None
    assert {"observe", "simplify", "solve", "execute", "total"} <= set(row.stage_s)


def test_no_result_from_the_bus() -> None:
    row = score_row(TASK, None, method="m", run=0, epoch=0, suite=SUITE)
    assert failure_stage(row) == ("no result", "")


def test_the_learning_log_sees_a_verified_skill_and_its_append() -> None:
    res, log = _episode(_net(Roles, proposal=(SKILL, "")))
    row = _row(res, log)
    assert row.success and row.learned == ["close_it"]
    assert row.learning is not None
    assert (row.learning.proposed, row.learning.verified) == ("close_it", True)
    assert row.learning.checks["reproduces"] is True


def test_the_learning_log_sees_a_refused_skill_with_its_reasons() -> None:
    res, log = _episode(_net(Roles, proposal=(SKILL, ""), reproduce=False))
    row = _row(res, log)
    assert row.success and row.learned == []
    assert row.learning is not None and row.learning.proposed == "close_it"
    assert row.learning.verified is False and row.learning.checks["reproduces"] is False
    assert any("re-execution failed" in r for r in row.learning.reasons)


def test_the_learning_log_sees_no_proposal_and_a_failed_summarizer() -> None:
    res, log = _episode(_net(Roles, proposal=(None, "only single built-in calls")))
    row = _row(res, log)
    assert row.learning is not None
    assert (row.learning.proposed, row.learning.verified) == ("", None)
    assert row.learning.reason == "only single built-in calls"
    res, log = _episode(_net(Roles, summarizer_error=LLMMalformedResponse("not JSON")))
    row = _row(res, log)
    assert row.success and row.learning is not None
    assert row.learning.reason == "the summarizer failed: LLMMalformedResponse: not JSON"
    # Without a Summary stage there is nothing to read.
    res, log = _episode(_net(Roles, proposal=(SKILL, "")), method="no-summarizer")
    assert _row(res, log).learning is None
