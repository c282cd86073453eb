"""The simplifier's result reports the model call behind it."""

from __future__ import annotations

import json

from triplebus.agents.simplifier import Simplifier
from triplebus.llm import ExchangeRecord, LLMCall, LLMClient, LLMReply
from triplebus.runtime import FakeBus
from triplebus.schemas import LLMUsage, ModelConfig, SceneObservation, SimplifyRequest


class Answers:
    name, model = "scripted", "s1"

    def complete(self, call: LLMCall) -> LLMReply:
        text = json.dumps({"tasks": ["open the gripper"], "unresolved": [], "cannot": ""})
        return LLMReply(
            text=text, model=self.model, backend=self.name, prompt_tokens=120, completion_tokens=9
        )


def test_the_result_carries_the_calls_time_and_tokens() -> None:
    bus = FakeBus("simplifier")
    records: list[ExchangeRecord] = []
    client = LLMClient(
        ModelConfig(),
        role="simplifier",
        on_exchange=records.append,
        factory=lambda cfg: Answers(),  # type: ignore[arg-type,return-value]
    )
    req = SimplifyRequest(
        header=bus.header(),
        instruction="Open it.",
        scene=SceneObservation(header=bus.header(), scene="observable"),
    )
    res = Simplifier(bus, client).handle(req)
    (rec,) = records
    assert res.tasks == ["open the gripper"]
    assert res.llm_usage == LLMUsage(
        calls=1, latency_s=rec.latency_s, prompt_tokens=120, completion_tokens=9
    )
