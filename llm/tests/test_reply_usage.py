"""A reply from `LLMClient` carries the time its exchange records, and becomes an `LLMUsage`."""

from __future__ import annotations

from triplebus.agents.summarizer.prompt import CRITIC_PROMPT
from triplebus.llm import ExchangeRecord, LLMCall, LLMClient, LLMReply, LLMTruncated
from triplebus.schemas import (
    ChatMessage,
    CritiqueRequest,
    Header,
    LLMUsage,
    ModelConfig,
    SkillProposal,
)

H = Header(msg_id="sup/1", sender="sup", sent_ns=1, seq=1)


class Claims:
    """A backend that reports a latency of its own (and tokens)."""

    name, model = "claims", "c1"

    def complete(self, call: LLMCall) -> LLMReply:
        return LLMReply(
            text="ok",
            model=self.model,
            backend=self.name,
            latency_s=99.0,
            prompt_tokens=7,
            completion_tokens=3,
        )


def test_the_reply_carries_the_latency_the_client_measured_and_recorded() -> None:
    records: list[ExchangeRecord] = []
    client = LLMClient(
        ModelConfig(), role="solver", on_exchange=records.append, factory=lambda cfg: Claims()
    )
    reply = client.complete(
        LLMCall(role="solver", messages=[ChatMessage(role="user", content="go")])
    )
    (rec,) = records
    assert reply.latency_s == rec.latency_s != 99.0
    assert reply.usage() == LLMUsage(
        calls=1, latency_s=rec.latency_s, prompt_tokens=7, completion_tokens=3
    )


def test_usages_add_up() -> None:
    a = LLMUsage(calls=1, latency_s=0.5, prompt_tokens=10, completion_tokens=2)
    b = LLMUsage(calls=2, latency_s=0.25, prompt_tokens=5, completion_tokens=1)
    assert a + b == LLMUsage(calls=3, latency_s=0.75, prompt_tokens=15, completion_tokens=3)
    assert LLMUsage() + a == a


class CutOffOnce:
    """Cuts the first answer off at its budget, then answers (reporting tokens)."""

    name, model = "cut", "c1"

    def __init__(self) -> None:
        self.n = 0

    def complete(self, call: LLMCall) -> LLMReply:
        self.n += 1
        if self.n == 1:
            raise LLMTruncated(model=self.model, max_tokens=10, got='{"accept": tr')
        text = '{"accept": true, "reason": ""}'
        return LLMReply(
            text=text, model=self.model, backend=self.name, prompt_tokens=40, completion_tokens=8
        )


def test_a_cut_off_answer_asked_again_counts_both_calls() -> None:
    records: list[ExchangeRecord] = []
    backend = CutOffOnce()
    client = LLMClient(ModelConfig(), on_exchange=records.append, factory=lambda cfg: backend)
    req = CritiqueRequest(header=H, proposal=SkillProposal(header=H), original_code="pri.x()")
    usage = client.ask(CRITIC_PROMPT, req).usage()
    assert len(records) == 2 and usage.calls == 2
    assert usage.latency_s >= records[0].latency_s + records[1].latency_s
    assert (usage.prompt_tokens, usage.completion_tokens) == (40, 8)  # the cut-off reports none
