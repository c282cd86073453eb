"""The solver's result reports every model call behind it: re-generations count too."""

from __future__ import annotations

from triplebus.agents.solver import Solver
from triplebus.llm import ExchangeRecord, LLMCall, LLMClient, LLMReply
from triplebus.runtime import FakeBus
from triplebus.schemas import LLMUsage, ModelConfig, SceneObservation, SolveRequest


class RefusedFirst:
    """Writes code the static check refuses, then, told why, code it accepts."""

    name, model = "scripted", "refused-first"

    def complete(self, call: LLMCall) -> LLMReply:
        assert isinstance(call.request, SolveRequest)
        code = "pri.reset_robot()" if call.request.feedback else "import os\nos.system('x')"
        tokens = 300 if call.request.feedback else 200
        return LLMReply(
            text=f"```python\n{code}\n```",
            model=self.model,
            backend=self.name,
            prompt_tokens=tokens,
            completion_tokens=tokens // 10,
        )


def test_a_regenerated_answer_reports_both_calls() -> None:
    bus = FakeBus("solver")
    records: list[ExchangeRecord] = []
    client = LLMClient(
        ModelConfig(),
        role="solver",
        on_exchange=records.append,
        factory=lambda cfg: RefusedFirst(),  # type: ignore[arg-type,return-value]
    )
    req = SolveRequest(
        header=bus.header(),
        instruction="reset",
        tasks=["reset the robot"],
        scene=SceneObservation(header=bus.header(), scene="observable"),
    )
    res = Solver(bus, client, check_attempts=2).handle(req)
    assert res.code.strip() == "pri.reset_robot()" and len(records) == 2
    assert res.llm_usage == LLMUsage(
        calls=2,
        latency_s=records[0].latency_s + records[1].latency_s,
        prompt_tokens=500,
        completion_tokens=50,
    )


def test_an_answer_accepted_at_once_reports_one_call() -> None:
    bus = FakeBus("solver")
    client = LLMClient(ModelConfig(), role="solver", factory=lambda cfg: RefusedFirst())  # type: ignore[arg-type,return-value]
    req = SolveRequest(
        header=bus.header(),
        instruction="reset",
        tasks=["reset the robot"],
        scene=SceneObservation(header=bus.header(), scene="observable"),
        feedback="NameError: boom",
    )
    res = Solver(bus, client, check_attempts=2).handle(req)
    assert res.llm_usage is not None
    assert (res.llm_usage.calls, res.llm_usage.prompt_tokens) == (1, 300)
