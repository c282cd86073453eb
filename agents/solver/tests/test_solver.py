from __future__ import annotations

import pytest
from triplebus.agents.solver import Solver
from triplebus.llm import (
    ExchangeRecord,
    LLMCall,
    LLMClient,
    LLMMalformedResponse,
    LLMReply,
    LLMTruncated,
    ReplayBackend,
)
from triplebus.runtime import FakeBus
from triplebus.schemas import ModelConfig, SceneObservation, SolveRequest, SolveResult


def _reset_request(bus: FakeBus) -> SolveRequest:
    return SolveRequest(
        header=bus.header(),
        instruction="reset",
        tasks=["reset the robot"],
        scene=SceneObservation(header=bus.header(), scene="observable"),
    )


class TwoTries:
    name, model = "scripted", "two-tries"

    def __init__(self) -> None:
        self.requests: list[SolveRequest] = []

    def complete(self, call: LLMCall) -> LLMReply:
        assert isinstance(call.request, SolveRequest)
        self.requests.append(call.request)
        code = "import os\nos.system('x')" if not call.request.feedback else "pri.reset_robot()"
        return LLMReply(text=f"```python\n{code}\n```", model=self.model, backend=self.name)


def test_code_refused_by_static_check_is_regenerated_with_the_reason() -> None:
    bus, backend = FakeBus("solver"), TwoTries()
    client = LLMClient(ModelConfig(), role="solver", factory=lambda cfg: backend)  # type: ignore[arg-type,return-value]
    solver = Solver(bus, client, check_attempts=2)
    req = _reset_request(bus)
    res = solver.handle(req)
    assert isinstance(res, SolveResult) and res.code.strip() == "pri.reset_robot()"
    assert "static check refused" in backend.requests[1].feedback
    assert "import" in backend.requests[1].feedback and backend.requests[
        1
    ].previous_code.startswith("import os")
    assert res.header.parent_id == req.header.msg_id and res.model == "scripted:two-tries"


class ProseFirst(TwoTries):
    """Answers in prose first, as SmolLM2 did; writes the program once told what was wrong."""

    def complete(self, call: LLMCall) -> LLMReply:
        assert isinstance(call.request, SolveRequest)
        self.requests.append(call.request)
        if not call.request.feedback:
            text = "The task is to reset the robot. This task requires a few minimal tasks."
        else:
            text = "```python\npri.reset_robot()\n```"
        return LLMReply(text=text, model=self.model, backend=self.name)


def test_an_answer_the_parser_refuses_goes_back_to_the_model_with_the_reason() -> None:
    bus, backend = FakeBus("solver"), ProseFirst()
    client = LLMClient(ModelConfig(), role="solver", factory=lambda cfg: backend)  # type: ignore[arg-type,return-value]
    req = _reset_request(bus)
    res = Solver(bus, client, check_attempts=2).handle(req)
    assert res.code.strip() == "pri.reset_robot()"
    assert "could not be used (malformed solver answer" in backend.requests[1].feedback
    assert "one ```python block" in backend.requests[1].feedback
    # with one attempt only, the refusal is the role's typed error
    with pytest.raises(LLMMalformedResponse):
        Solver(
            bus, LLMClient(ModelConfig(), factory=lambda c: ProseFirst()), check_attempts=1
        ).handle(req)  # type: ignore[arg-type,return-value]


class CutOffFirst(TwoTries):
    """Cut off twice (the answer and its retry) until told; then a short program."""

    cut_off = "```python\npri.gr"  # what the model wrote before its budget ran out

    def complete(self, call: LLMCall) -> LLMReply:
        assert isinstance(call.request, SolveRequest)
        self.requests.append(call.request)
        if not call.request.feedback:
            raise LLMTruncated(model=self.model, max_tokens=10, got=self.cut_off)
        return LLMReply(text="```python\npri.reset_robot()\n```", model=self.model, backend="x")


def test_a_run_that_recovered_from_cut_off_answers_replays_from_its_log() -> None:
    bus = FakeBus("solver")
    records: list[ExchangeRecord] = []
    live = LLMClient(ModelConfig(), on_exchange=records.append, factory=lambda c: CutOffFirst())  # type: ignore[arg-type,return-value]
    req = _reset_request(bus)
    first = Solver(bus, live, check_attempts=2).handle(req)
    assert [r.error.split(":")[0] for r in records] == ["LLMTruncated", "LLMTruncated", ""]
    log = [r.to_message(bus.header()) for r in records]
    replay = LLMClient(ModelConfig(), factory=lambda c: ReplayBackend(log))
    again = Solver(bus, replay, check_attempts=2).handle(req)
    assert again.code == first.code == "pri.reset_robot()\n"


def test_the_calls_of_cut_off_answers_are_counted_in_the_result() -> None:
    """Two cut-offs (the answer and its retry) then a program: three calls, all counted."""
    bus = FakeBus("solver")
    client = LLMClient(ModelConfig(), factory=lambda c: CutOffFirst())  # type: ignore[arg-type,return-value]
    req = _reset_request(bus)
    result = Solver(bus, client, check_attempts=2).handle(req)
    assert result.code == "pri.reset_robot()\n" and result.llm_usage.calls == 3


class LoopsFirst(CutOffFirst):
    """Loops until cut off, twice, until told; then a short program."""

    cut_off = "pri.grab('a')\n" * 9 + "pri"


def test_a_looping_answer_is_told_so() -> None:
    """Cut off looping twice (the answer and its retry): the model hears it was looping."""
    bus = FakeBus("solver")
    backend = LoopsFirst()
    client = LLMClient(ModelConfig(), factory=lambda c: backend)  # type: ignore[arg-type,return-value]
    req = _reset_request(bus)
    result = Solver(bus, client, check_attempts=2).handle(req)
    assert result.code == "pri.reset_robot()\n" and result.llm_usage.calls == 3
    assert len(backend.requests) == 3  # the loop, its retry, then the answer to the feedback
    assert "repeated the same steps over and over" in backend.requests[2].feedback
