"""LLMClient: exchange records for every call, and hot swap with calls in flight."""

from __future__ import annotations

import subprocess
import sys
import threading
from typing import Any

import msgspec
import pytest
from triplebus.agents.summarizer.prompt import CRITIC_PROMPT, parse_critic_answer
from triplebus.llm import (
    ExchangeRecord,
    LLMCall,
    LLMClient,
    LLMConfigError,
    LLMMalformedResponse,
    LLMReply,
    LLMTimeout,
    LLMTruncated,
    OpenAIBackend,
    ReplayBackend,
)
from triplebus.llm._errors import LOOPING
from triplebus.llm.prompting import estimate_tokens
from triplebus.schemas import (
    ChatMessage,
    CritiqueRequest,
    Header,
    LLMExchange,
    ModelConfig,
    SkillProposal,
)

H = Header(msg_id="sup/1", sender="sup", sent_ns=1, seq=1)


class FakeBackend:
    """Answers `<model>:<last user message>`; can block until released, or fail."""

    name = "fake"

    def __init__(self, cfg: ModelConfig, *, slow: bool = False, fail: Exception | None = None):
        self.model = cfg.model
        self.slow = slow
        self.fail = fail
        self.started = threading.Event()
        self.release = threading.Event()
        self.closed = False
        self.calls: list[LLMCall] = []

    def complete(self, call: LLMCall) -> LLMReply:
        assert not self.closed, "a call reached a closed backend"
        self.calls.append(call)
        self.started.set()
        if self.slow:
            assert self.release.wait(10), "test never released the slow backend"
        if self.fail is not None:
            raise self.fail
        return LLMReply(
            text=f"{self.model}:{call.messages[-1].content}",
            model=self.model,
            backend=self.name,
            prompt_tokens=4,
            completion_tokens=2,
        )

    def close(self) -> None:
        self.closed = True


class Factory:
    """Builds FakeBackends; models named 'slow*' block, 'broken' cannot be built."""

    def __init__(self) -> None:
        self.built: dict[str, FakeBackend] = {}

    def __call__(self, cfg: ModelConfig) -> FakeBackend:
        if cfg.model == "broken":
            raise LLMConfigError("cannot build", expected="a model", got="broken", hint="fix")
        b = FakeBackend(cfg, slow=cfg.model.startswith("slow"))
        self.built[cfg.model] = b
        return b


def model(name: str) -> ModelConfig:
    return ModelConfig(backend="openai", model=name, base_url="http://127.0.0.1:1/v1")


def call(text: str = "hi", **kw: Any) -> LLMCall:
    return LLMCall(role="solver", messages=[ChatMessage(role="user", content=text)], **kw)


def test_success_is_reported_as_an_exchange_record() -> None:
    records: list[ExchangeRecord] = []
    client = LLMClient(
        model("m1"),
        role="solver",
        on_exchange=records.append,
        factory=Factory(),
        prompt_version="solver.v1+abc",
    )
    reply = client.complete(call("go", params={"seed": 3}, request=None))
    assert reply.text == "m1:go"
    (rec,) = records
    assert rec.role == "solver" and rec.backend == "fake" and rec.model == "m1"
    assert rec.messages == [ChatMessage(role="user", content="go")]
    assert rec.response == "m1:go" and rec.error == ""
    assert rec.params == {"temperature": 0.0, "max_tokens": 1024, "seed": 3}
    assert (rec.prompt_tokens, rec.completion_tokens) == (4, 2)
    assert rec.prompt_version == "solver.v1+abc"
    assert rec.latency_s >= 0.0
    msg = rec.to_message(H)
    assert isinstance(msg, LLMExchange)
    again = msgspec.json.decode(msgspec.json.encode(msg), type=LLMExchange)
    assert again == msg and again.response == "m1:go"


def test_failure_is_reported_then_raised() -> None:
    records: list[ExchangeRecord] = []
    err = LLMTimeout(url="http://x/v1", model="m", timeout_s=1.0, attempts=3)

    def factory(cfg: ModelConfig) -> FakeBackend:
        return FakeBackend(cfg, fail=err)

    client = LLMClient(model("m"), on_exchange=records.append, factory=factory)
    with pytest.raises(LLMTimeout):
        client.complete(call())
    (rec,) = records
    assert rec.error.startswith("LLMTimeout: ") and rec.response == ""
    assert client.in_flight == 0


def test_malformed_answer_is_recorded_with_its_text() -> None:
    records: list[ExchangeRecord] = []
    bad = LLMMalformedResponse(what="x", expected="y", got="garbage text", hint="z")
    client = LLMClient(
        model("m"), on_exchange=records.append, factory=lambda c: FakeBackend(c, fail=bad)
    )
    with pytest.raises(LLMMalformedResponse):
        client.complete(call())
    assert records[0].response == "garbage text"
    assert records[0].error.startswith("LLMMalformedResponse")


def test_ask_renders_the_prompt_and_records_its_version() -> None:
    records: list[ExchangeRecord] = []
    factory = Factory()
    client = LLMClient(model("critic-model"), on_exchange=records.append, factory=factory)
    req = CritiqueRequest(header=H, proposal=SkillProposal(header=H), original_code="pri.x()")
    client.ask(CRITIC_PROMPT, req, params={"temperature": 0.5})
    (sent,) = factory.built["critic-model"].calls
    assert sent.role == "critic" and sent.request is req
    assert sent.response_schema is not None
    assert sent.messages[0].role == "system"
    rec = records[0]
    assert rec.prompt_version == CRITIC_PROMPT.version_label()
    assert rec.params["json_schema"] is False and rec.params["temperature"] == 0.5


def test_ask_through_replay_round_trip() -> None:
    """What one client records, a replay client answers: the prompts are byte-identical."""
    records: list[ExchangeRecord] = []
    req = CritiqueRequest(header=H, proposal=SkillProposal(header=H), original_code="pri.x()")

    class Critic(FakeBackend):
        def complete(self, call: LLMCall) -> LLMReply:
            return LLMReply(text='{"accept": false, "reason": "trivial"}', model="m", backend="x")

    live = LLMClient(model("m"), on_exchange=records.append, factory=lambda c: Critic(c))
    live.ask(CRITIC_PROMPT, req)
    log = [r.to_message(H) for r in records]
    replay = LLMClient(model("r"), factory=lambda c: ReplayBackend(log))
    assert parse_critic_answer(replay.ask(CRITIC_PROMPT, req).text).accept is False


@pytest.mark.timeout(20)
def test_swap_in_flight_call_finishes_on_old_backend() -> None:
    factory = Factory()
    records: list[ExchangeRecord] = []
    lock = threading.Lock()

    def sink(rec: ExchangeRecord) -> None:
        with lock:
            records.append(rec)

    client = LLMClient(model("slow-old"), on_exchange=sink, factory=factory)
    old = factory.built["slow-old"]
    result: dict[str, LLMReply] = {}
    t = threading.Thread(target=lambda: result.setdefault("old", client.complete(call("a"))))
    t.start()
    assert old.started.wait(10)

    swap = client.swap_detailed(model("new"))
    assert swap.previous.model == "slow-old" and swap.current.model == "new"
    assert swap.in_flight_on_previous == 1
    assert client.config.model == "new"

    # A call made after the swap runs on the new backend while the old call is still blocked.
    assert client.complete(call("b")).text == "new:b"
    assert t.is_alive() and not old.closed

    old.release.set()
    t.join(10)
    assert result["old"].text == "slow-old:a"
    assert old.closed  # closed once its last call returned
    assert not factory.built["new"].closed
    assert sorted(r.model for r in records) == ["new", "slow-old"]


def test_swap_returns_previous_config_and_closes_idle_backend() -> None:
    factory = Factory()
    client = LLMClient(model("a"), factory=factory)
    assert client.swap(model("b")) == model("a")
    assert factory.built["a"].closed
    assert client.complete(call("x")).text == "b:x"
    client.close()
    assert factory.built["b"].closed
    client.close()  # idempotent
    with pytest.raises(LLMConfigError, match="closed"):
        client.complete(call("late"))
    with pytest.raises(LLMConfigError, match="closed"):
        client.swap(model("c"))
    assert factory.built["c"].closed  # the backend built for the refused swap is released


def test_failed_swap_keeps_the_old_backend() -> None:
    factory = Factory()
    client = LLMClient(model("a"), factory=factory)
    with pytest.raises(LLMConfigError):
        client.swap(model("broken"))
    assert client.config.model == "a"
    assert not factory.built["a"].closed
    assert client.complete(call("x")).text == "a:x"


@pytest.mark.timeout(30)
def test_concurrent_calls_and_swaps() -> None:
    factory = Factory()
    client = LLMClient(model("m0"), factory=factory)
    errors: list[BaseException] = []

    def caller() -> None:
        try:
            for i in range(30):
                reply = client.complete(call(str(i)))
                assert reply.text.endswith(f":{i}")
        except BaseException as e:  # collected and re-raised in the main thread
            errors.append(e)

    threads = [threading.Thread(target=caller) for _ in range(4)]
    for t in threads:
        t.start()
    for n in range(1, 11):
        client.swap(model(f"m{n}"))
    for t in threads:
        t.join(20)
    assert not errors
    assert client.in_flight == 0
    assert [m for m, b in factory.built.items() if not b.closed] == ["m10"]


def test_default_factory_builds_the_configured_backend() -> None:
    with LLMClient(model("served")) as client:
        assert isinstance(client.backend, OpenAIBackend)
        assert client.backend.model == "served"


def test_the_planner_is_loaded_only_when_the_rules_backend_answers() -> None:
    """A role running a model never imports the offline planner."""
    probe = (
        "import sys\n"
        "from triplebus.llm import LLMCall, RulesBackend, make_backend\n"
        "from triplebus.schemas import ModelConfig\n"
        "b = make_backend(ModelConfig())\n"
        "print(type(b) is RulesBackend, 'triplebus.planner' in sys.modules)\n"
        "try:\n"
        "    b.complete(LLMCall(role='solver', messages=[]))\n"
        "except Exception as e:\n"
        "    print(type(e).__name__, 'triplebus.planner' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    ).stdout.split("\n")
    assert out[:2] == ["True False", "RulesBackendError True"]


class Terse(FakeBackend):
    """Cuts every answer off below a budget of 100 tokens, as a real server does."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.cfg = cfg

    def complete(self, call: LLMCall) -> LLMReply:
        self.calls.append(call)
        budget = int(call.params.get("max_tokens", self.cfg.max_tokens))
        if budget < 100:
            raise LLMTruncated(model=self.model, max_tokens=budget, got='{"accept": tr')
        return LLMReply(text='{"accept": true, "reason": ""}', model=self.model, backend="t")


def test_an_answer_cut_off_is_asked_again_with_twice_the_budget() -> None:
    records: list[ExchangeRecord] = []
    backend = Terse(msgspec.structs.replace(model("m"), max_tokens=60))
    client = LLMClient(backend.cfg, on_exchange=records.append, factory=lambda c: backend)
    req = CritiqueRequest(header=H, proposal=SkillProposal(header=H), original_code="pri.x()")
    reply = client.ask(CRITIC_PROMPT, req)
    assert parse_critic_answer(reply.text).accept is True
    assert [c.params.get("max_tokens") for c in backend.calls] == [None, 120]
    assert [r.error.split(":")[0] for r in records] == ["LLMTruncated", ""]
    # what was recorded replays: the recorded cut-off, then the recorded retry
    replay = LLMClient(
        model("r"), factory=lambda c: ReplayBackend([r.to_message(H) for r in records])
    )
    assert parse_critic_answer(replay.ask(CRITIC_PROMPT, req).text).accept is True
    # cut off again at twice the budget: the role gets the typed error
    tiny = Terse(msgspec.structs.replace(model("m"), max_tokens=20))
    with pytest.raises(LLMTruncated):
        LLMClient(tiny.cfg, factory=lambda c: tiny).ask(CRITIC_PROMPT, req)
    assert [c.params.get("max_tokens") for c in tiny.calls] == [None, 40]


def test_no_room_for_a_longer_answer_leaves_the_cut_off_as_the_error() -> None:
    # 120 tokens for the retry's answer would not fit a 300-token window with this prompt
    req = CritiqueRequest(header=H, proposal=SkillProposal(header=H), original_code="pri.x()")
    size = estimate_tokens(CRITIC_PROMPT.render(req))
    backend = Terse(msgspec.structs.replace(model("m"), max_tokens=60, context_tokens=size + 100))
    client = LLMClient(backend.cfg, factory=lambda c: backend)
    with pytest.raises(LLMTruncated):
        client.ask(CRITIC_PROMPT, req)
    assert len(backend.calls) == 1  # nothing was sent that could not fit


# A loop as Qwen2.5-Coder-1.5B wrote it until its 2,048-token budget ran out (LDIP1_v1 #116).
_LOOP = (
    "".join(
        f"{n}. Place the red block on the yellow block.\n```python\n"
        "ref_pos, _ = pri.get_obj_pose('yellow_block')\n"
        "pri.move(ref_pos + np.array([0.0, 0.0, 0.18]), ref_quat)\n"
        "pri.gripper_ctrl('open')\n```\n\n"
        f"{n + 1}. Stack the blue block on top.\n```python\npri.grab('blue_block')\n"
        "pri.move(ref_pos + np.array([0.0, 0.0, 0.1]), ref_quat)\npri.gripper_ctrl('open')\n```\n\n"
        for n in range(20, 32, 2)
    )
    + "32. Place the red block on the yel"
)


@pytest.mark.parametrize(
    ("text", "repeating"),
    [
        (_LOOP, True),
        ("pri.grab('a')\n" * 7 + "pri.gr", True),  # one line, again and again
        # a long program cut off: every step names other objects, nothing repeats three times
        ("".join(f"pri.grab('block{i}')\npri.move(p{i}, q)\n" for i in range(30)) + "pri.", False),
        ("```python\npri.grab('a')\npri.grab('a')\npri.mo", False),  # twice is not a loop
        ("", False),
        # other ways of numbering the steps of a loop
        ("".join(f"Step {n}: Open the gripper.\n" for n in range(5)) + "Step 5:", True),
        ("".join(f"**{n}.** Close the gripper.\n" for n in range(5)) + "**5", True),
        # closing brackets are not a loop; three whole copies are, even without a cut line
        ('{"a": {"b": {"c": {"d": 1\n}\n}\n}\n}\n', False),
        ("pri.grab('a')\n" * 3, True),
    ],
)
def test_a_cut_off_answer_that_loops_is_told_apart(text: str, repeating: bool) -> None:
    cut = LLMTruncated(model="m", max_tokens=10, got=text)
    assert cut.repeating is repeating
    assert (LOOPING in str(cut)) is repeating


class Looping(FakeBackend):
    """Loops until the budget runs out, whatever the budget."""

    def complete(self, call: LLMCall) -> LLMReply:
        self.calls.append(call)
        raise LLMTruncated(
            model=self.model, max_tokens=10, got=_LOOP, prompt_tokens=900, completion_tokens=10
        )


def test_a_looping_answer_is_asked_again_and_the_error_says_what_it_cost() -> None:
    """Looping is no reason to skip the retry (the retry completed two of three such answers
    in the Qwen runs); a loop cut off twice reaches the role marked as one, with both calls'
    cost, and its exchanges carry the tokens the server reported."""
    records: list[ExchangeRecord] = []
    backend = Looping(model("m"))
    client = LLMClient(model("m"), on_exchange=records.append, factory=lambda c: backend)
    req = CritiqueRequest(header=H, proposal=SkillProposal(header=H), original_code="pri.x()")
    with pytest.raises(LLMTruncated) as ei:
        client.ask(CRITIC_PROMPT, req)
    assert ei.value.repeating and len(backend.calls) == 2 and len(records) == 2
    assert (ei.value.usage.calls, ei.value.usage.prompt_tokens) == (2, 1800)
    assert ei.value.usage.latency_s >= records[0].latency_s + records[1].latency_s
    assert [(r.prompt_tokens, r.completion_tokens) for r in records] == [(900, 10), (900, 10)]
    # replayed from its log, the recorded decision is taken again, with the recorded tokens
    replay = LLMClient(
        model("r"), factory=lambda c: ReplayBackend([r.to_message(H) for r in records])
    )
    with pytest.raises(LLMTruncated) as again:
        replay.ask(CRITIC_PROMPT, req)
    assert again.value.repeating and again.value.usage.prompt_tokens == 1800


def test_a_replay_takes_the_recorded_loop_decision_not_a_new_one() -> None:
    """A recorded cut-off that was not called looping stays so, whatever its text says now."""
    req = CritiqueRequest(header=H, proposal=SkillProposal(header=H), original_code="pri.x()")
    records: list[ExchangeRecord] = []
    backend = Looping(model("m"))
    with pytest.raises(LLMTruncated):
        LLMClient(model("m"), on_exchange=records.append, factory=lambda c: backend).ask(
            CRITIC_PROMPT, req
        )
    # as a log of an older version would have it: the same text, no looping in the error
    older = [
        msgspec.structs.replace(r.to_message(H), error="LLMTruncated: cut off") for r in records
    ]
    with pytest.raises(LLMTruncated) as ei:
        LLMClient(model("r"), factory=lambda c: ReplayBackend(older)).ask(CRITIC_PROMPT, req)
    assert not ei.value.repeating


def test_a_request_cut_off_twice_reports_both_calls_in_its_error() -> None:
    tiny = Terse(msgspec.structs.replace(model("m"), max_tokens=20))
    req = CritiqueRequest(header=H, proposal=SkillProposal(header=H), original_code="pri.x()")
    with pytest.raises(LLMTruncated) as ei:
        LLMClient(tiny.cfg, factory=lambda c: tiny).ask(CRITIC_PROMPT, req)
    assert ei.value.usage.calls == 2 and not ei.value.repeating
