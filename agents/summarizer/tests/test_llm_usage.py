"""The summarizer's proposal and the critic's verdict report the model call behind each."""

from __future__ import annotations

import json

from triplebus.agents.summarizer import Summarizer
from triplebus.llm import ExchangeRecord, LLMCall, LLMClient, LLMReply
from triplebus.runtime import FakeBus
from triplebus.schemas import (
    CritiqueRequest,
    CritiqueResult,
    LLMUsage,
    ModelConfig,
    SkillProposal,
    SummarizeRequest,
)

PROPOSAL = {
    "api": {
        "name": "close_it",
        "signature": "close_it()",
        "doc": "Close.",
        "source": "def close_it():\n    pri.gripper_ctrl('close')\n",
    },
    "demo": {"task": "close the gripper", "thought": "", "code": "pri.close_it()"},
    "reason": "",
}


class Answers:
    name, model = "scripted", "s1"

    def complete(self, call: LLMCall) -> LLMReply:
        if call.role == "critic":
            text, tokens = json.dumps({"accept": True, "reason": "general"}), 80
        else:
            text, tokens = json.dumps(PROPOSAL), 250
        return LLMReply(
            text=text,
            model=self.model,
            backend=self.name,
            prompt_tokens=tokens,
            completion_tokens=tokens // 10,
        )


def test_proposal_and_verdict_carry_their_calls_time_and_tokens() -> None:
    bus = FakeBus("summarizer")
    records: list[ExchangeRecord] = []
    client = LLMClient(
        ModelConfig(),
        role="summarizer",
        on_exchange=records.append,
        factory=lambda cfg: Answers(),  # type: ignore[arg-type,return-value]
    )
    summarizer = Summarizer(bus, client)
    req = SummarizeRequest(
        header=bus.header(),
        instruction="Close it.",
        tasks=["close"],
        code="pri.gripper_ctrl('close')",
    )
    prop = summarizer.handle(req)
    assert isinstance(prop, SkillProposal) and prop.api is not None
    verdict = summarizer.handle(
        CritiqueRequest(header=bus.header(), proposal=prop, original_code=req.code)
    )
    assert isinstance(verdict, CritiqueResult) and verdict.accept
    summary, critique = records
    assert prop.llm_usage == LLMUsage(
        calls=1, latency_s=summary.latency_s, prompt_tokens=250, completion_tokens=25
    )
    assert verdict.llm_usage == LLMUsage(
        calls=1, latency_s=critique.latency_s, prompt_tokens=80, completion_tokens=8
    )
