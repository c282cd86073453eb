"""The model service with the real engine and the real SmolLM2-135M model (no mock).

The first run syncs the locked `llm-engine` group, which builds llama.cpp (see
tests/llm_engine.py); the timeouts below cover the test body, not that one-time build.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from busproc import free_port
from llm_engine import MODEL_NAME, engine
from triplebus.agents.simplifier.prompt import PROMPT as SIMPLIFIER_PROMPT
from triplebus.agents.simplifier.prompt import task_pattern
from triplebus.agents.summarizer.prompt import CRITIC_PROMPT
from triplebus.llm import LLMCall, LLMTruncated, OpenAIBackend
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import (
    ChatMessage,
    Header,
    ModelConfig,
    ModelInfo,
    ModelInfoRequest,
    ObjectObservation,
    SceneObservation,
    SimplifyRequest,
)
from triplebus.services.llm import (
    LLMServiceConfig,
    ModelFileInvalid,
    ServedModel,
    read_gguf,
    serve_model,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240, func_only=True)]

ROLE_CONFIG = Path(__file__).resolve().parents[3] / "deploy" / "configs" / "roles" / "llm.toml"


@pytest.fixture(scope="module")
def smollm2() -> tuple[str, str]:
    e = engine()
    return e.python, e.model_file


@contextlib.contextmanager
def _served(
    smollm2: tuple[str, str], service: dict[str, Any], **client: Any
) -> Iterator[tuple[ServedModel, OpenAIBackend]]:
    """SmolLM2 on the real engine with these service settings (stopped on leaving), and an
    OpenAI-compatible client of it with these model settings."""
    python, model = smollm2
    served = serve_model(
        LLMServiceConfig(
            node=NodeConfig(role="llm"), model_file=model, python=python, model_name=MODEL_NAME,
            **service,
        )
    )  # fmt: skip
    try:
        base_url = served.engine.base_url
        cfg = ModelConfig(backend="openai", model=MODEL_NAME, base_url=base_url, **client)
        with OpenAIBackend(cfg) as backend:
            yield served, backend
    finally:
        served.engine.stop()


@pytest.fixture
def hub() -> Iterator[tuple[Node, str]]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    node = Node(
        NodeConfig(role="cli", ns="llmt", bus=BusConfig(listen=[ep], connect=[]), heartbeat_s=0)
    )
    yield node, ep
    node.close()


def test_the_service_serves_smollm2_and_announces_it(
    smollm2: tuple[str, str], hub: tuple[Node, str]
) -> None:
    python, model = smollm2
    node, ep = hub
    args = [sys.executable, "-m", "triplebus.services.llm", "--config", str(ROLE_CONFIG)]
    for s in (
        f"model_file={model}", f"model_name={MODEL_NAME}", f"python={python}", "node.ns=llmt",
        f"node.bus.connect={json.dumps([ep])}", "node.instance=llm-0", "n_ctx=2048",
    ):  # fmt: skip
        args += ["--set", s]
    t0 = time.monotonic()
    proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert node.wait_for_peers("llm", 1, timeout=120) == ["llm-0"]
        ready_s = time.monotonic() - t0
        info = node.request("llm", ModelInfoRequest(header=node.header()), timeout=10)
        assert isinstance(info, ModelInfo), info
        assert info.model == MODEL_NAME and info.instance == "llm-0"
        assert info.base_url.startswith("http://127.0.0.1:") and info.architecture == "llama"
        assert info.engine.startswith("llama-cpp-python 0.3.")
        # Readiness was announced only once the engine answered.
        with urllib.request.urlopen(f"{info.base_url}/models", timeout=5) as r:
            assert [m["id"] for m in json.loads(r.read())["data"]] == [MODEL_NAME]
        peers = subprocess.run(
            [sys.executable, "-m", "triplebus.cli", "peers", "--ns", "llmt", "--connect", ep],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert f"llm-0 (model {MODEL_NAME} at {info.base_url})" in peers.stdout, peers
        print(f"service ready (liveliness seen) {ready_s:.1f} s after start")
    finally:
        proc.terminate()
        proc.wait(30)
        assert proc.stderr is not None
        err = proc.stderr.read()
        proc.stderr.close()
    assert proc.returncode == 0, err[-2000:]
    port = int(info.base_url.rsplit(":", 1)[1].split("/")[0])
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), 1):
        pass  # the engine stopped with the service


def test_constrained_json_chat_completion(smollm2: tuple[str, str]) -> None:
    """`json_format = "json_object"`: llama.cpp's grammar-constrained JSON, schema-valid."""
    schema = CRITIC_PROMPT.response_schema()
    assert schema is not None
    with _served(
        smollm2, {"n_ctx": 2048},
        json_schema=True, json_format="json_object", max_tokens=128, timeout_s=60,
    ) as (served, backend):  # fmt: skip
        print(f"engine ready in {served.start_s:.1f} s")
        call = LLMCall(
            role="critic",
            messages=[
                ChatMessage(role="system", content="You review robot skills. Answer in JSON."),
                ChatMessage(role="user", content="Skill: move_gripper_by(dx, dy, dz). Accept?"),
            ],
            response_schema=schema,
        )
        reply = backend.complete(call)
    answer = json.loads(reply.text)
    jsonschema.validate(answer, schema)
    tps = reply.completion_tokens / reply.latency_s if reply.latency_s else 0.0
    print(
        f"answer {reply.text!r}: {reply.prompt_tokens} prompt + {reply.completion_tokens} "
        f"completion tokens in {reply.latency_s:.2f} s ({tps:.0f} completion tokens/s)"
    )
    assert not served.engine.running()


def test_a_truncated_copy_of_the_real_model_is_refused(
    smollm2: tuple[str, str], tmp_path: Path
) -> None:
    _, model = smollm2
    assert read_gguf(Path(model)).tensors > 0
    cut = tmp_path / "cut.gguf"
    with open(model, "rb") as src, cut.open("wb") as dst:
        shutil.copyfileobj(src, dst)
        dst.truncate(dst.tell() - 4096)
    with pytest.raises(ModelFileInvalid, match="truncated"):
        read_gguf(cut)


def test_the_engine_prompt_cache_counts_what_its_entries_hold(smollm2: tuple[str, str]) -> None:
    """Each cache entry keeps a logits copy the engine's own accounting leaves out (the
    engine grew to 18.9 GB with a 2 GiB cache): with the patch the engine runs under, a cache
    of 1 MB keeps one entry of 600 kB, not all three."""
    from triplebus.services.llm._engine import CACHE_ACCOUNTING

    python, _ = smollm2
    probe = CACHE_ACCOUNTING + (
        "import numpy as np\n"
        "from llama_cpp.llama import LlamaState\n"
        "from llama_cpp.llama_cache import LlamaRAMCache\n"
        "cache = LlamaRAMCache(capacity_bytes=1 << 20)\n"
        "for i in range(3):\n"
        "    scores = np.zeros((150, 1000), dtype=np.single)  # 600 kB\n"
        "    ids = np.array([i, 1, 2], dtype=np.intc)\n"
        "    cache[[i, 1, 2]] = LlamaState(ids, scores, 3, b'x' * 1000, 1000, 0)\n"
        "print(len(cache.cache_state), cache.cache_size)\n"
    )
    out = subprocess.run([python, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", str(1000 + 600_000 + 12)]


_PREFIX_HIT = re.compile(r"(\d+) prefix-match hit, remaining \d+ prompt tokens to eval")
_EVALUATED = re.compile(r"prompt eval time =\s*[0-9.]+ ms /\s*(\d+) tokens")
_ACCESS = '"POST /v1/chat/completions HTTP/1.1"'


def test_a_role_prompt_comes_back_from_the_cache_after_another_role_called(
    smollm2: tuple[str, str], caplog: pytest.LogCaptureFixture
) -> None:
    """Two roles alternate on one engine: the first role's next call starts from its stored
    prompt. With the server's default (`logits_all`) each stored state carried the logits of
    every prompt token (2,048 x 49,152 floats, 403 MB, for SmolLM2 here), more than this
    256 MB cache, so nothing was kept; the engine now runs without them."""
    caplog.set_level(logging.DEBUG, logger="triplebus.llm.engine")  # every engine line

    def engine_lines() -> list[str]:
        return [m.removeprefix("engine: ") for m in caplog.messages if m.startswith("engine: ")]

    rules = " ".join(f"Rule {i}: name every object by its exact scene name." for i in range(40))
    prompts = [
        ("You turn requests into robot tasks. " + rules, "Pick up the red block."),
        ("You write robot code. " + rules, "Open the gripper."),
        ("You turn requests into robot tasks. " + rules, "Stack the blue block on the mug."),
    ]
    service = {"n_ctx": 2048, "prompt_cache_mb": 256}
    with _served(smollm2, service, max_tokens=4, timeout_s=60) as (_, backend):
        for n, (system, user) in enumerate(prompts, start=1):
            with contextlib.suppress(LLMTruncated):  # 4 tokens of answer are plenty
                backend.complete(
                    LLMCall(role="test", messages=[ChatMessage(role="system", content=system),
                                                   ChatMessage(role="user", content=user)])
                )  # fmt: skip
            # The engine's output reaches the log through a pipe, maybe after the reply:
            # wait for this call's access line, which the server writes after the rest.
            deadline = time.monotonic() + 30
            while sum(_ACCESS in line for line in engine_lines()) < n:
                assert time.monotonic() < deadline, "the engine logged no access line"
                time.sleep(0.05)
    calls = "\n".join(engine_lines()).split(_ACCESS)[: len(prompts)]
    # Per call: the prefix it reused (logged once the engine holds a state, so not on call 1)
    # and the prompt tokens it evaluated.
    hits = [
        (int(m.group(1)) if (m := _PREFIX_HIT.search(c)) else 0, int(_EVALUATED.findall(c)[-1]))
        for c in calls
    ]
    print("prefix reused / evaluated per call:", hits)
    (_, first), (second_reused, _), (third_reused, third_left) = hits
    assert first > 400 and second_reused < 10  # a long prompt, then another role's
    assert third_reused > 400 and third_left < 30  # only the new request was evaluated


_STRING = re.compile(r'"((?:[^"\\]|\\.)*)"')
_GRAMMAR_CHECK = """
import json, sys
import llama_cpp
from llama_cpp.llama_grammar import LlamaGrammar
model = llama_cpp.Llama(model_path=sys.argv[1], vocab_only=True, verbose=False)
grammar = LlamaGrammar.from_json_schema(sys.stdin.read(), verbose=False)
vocab = llama_cpp.llama_model_get_vocab(model._model.model)
sampler = llama_cpp.llama_sampler_init_grammar(vocab, grammar._grammar.encode(), b"root")
sys.exit(0 if sampler else 1)
"""


def _engine_accepts(python: str, model: str, schema: dict[str, object]) -> bool:
    """Whether the engine turns `schema` into a grammar its sampler can parse.

    The server converts a schema in Python and llama.cpp parses the result only when the
    request samples: a grammar it cannot parse ends the whole server there.
    """
    done = subprocess.run(
        [python, "-c", _GRAMMAR_CHECK, model], input=json.dumps(schema), capture_output=True,
        text=True, timeout=60,
    )  # fmt: skip
    return done.returncode == 0


def _scene() -> SceneObservation:
    objs = [("red_block", "block", "red"), ("yellow_block", "block", "yellow"),
            ("blue_block", "block", "blue"), ("black_mug", "mug", "black"),
            ("white_mug", "mug", "white")]  # fmt: skip
    return SceneObservation(
        header=Header(msg_id="test/1", sender="test", sent_ns=1, seq=1),
        scene="observable",
        objects=[
            ObjectObservation(name=n, kind=k, color=c, position=(0.5, 0.1 * i - 0.2, 0.44))
            for i, (n, k, c) in enumerate(objs)
        ],
        gripper_pos=(0.45, 0.0, 0.24),
    )


def test_the_simplifier_v3_grammar_keeps_smollm2_to_the_scene_names(
    smollm2: tuple[str, str],
) -> None:
    """Under the v3 schema the real model writes only the scene's names in the task forms.

    The instructions describe objects the way LDIP does ("apple colored"), which small models
    copied into invented names (`apple_block`) under the plain schema.
    """
    python, model = smollm2
    scene = _scene()
    requests = [
        SimplifyRequest(header=scene.header, instruction=text, scene=scene)
        for text in (
            "Put the apple colored block into the night colored mug.",
            "Stack the lemon colored cube on the sky colored cube, then move 10cm to your left.",
        )
    ]
    schema = SIMPLIFIER_PROMPT.response_schema(requests[0], version="v3")
    assert schema is not None and _engine_accepts(python, model, schema)
    v4 = SIMPLIFIER_PROMPT.response_schema(requests[0], version="v4")  # its forms parse too
    assert v4 is not None and v4 != schema and _engine_accepts(python, model, v4)
    for version in ("v5", "v6"):  # and the objects list of v5 and v6
        objects = SIMPLIFIER_PROMPT.response_schema(requests[0], version=version)
        assert objects is not None and "objects" in objects["properties"]
        assert _engine_accepts(python, model, objects), version
    escaped_dot = {"type": "string", "pattern": r"^Open the gripper\.$"}  # what v3 avoids
    assert not _engine_accepts(python, model, escaped_dot)  # the check above can fail

    written: list[str] = []
    with _served(
        smollm2, {"n_ctx": 4096},
        json_schema=True, json_format="json_object", max_tokens=160, timeout_s=120,
    ) as (_, backend):  # fmt: skip
        for req in requests:
            try:
                text = backend.complete(SIMPLIFIER_PROMPT.call(req, version="v3")).text
            except LLMTruncated as cut:
                text = cut.raw  # cut off, but what it wrote was still constrained
            print(f"{req.instruction!r} -> {text!r}")
            # Every complete string of the tasks array (a cut-off one has no closing quote).
            tasks_part = text.split('"tasks"', 1)[1].split("]", 1)[0]
            written += [json.loads(f'"{t}"') for t in _STRING.findall(tasks_part)]
    assert written  # the model wrote tasks
    pattern = task_pattern(scene)
    for task in written:
        assert re.fullmatch(pattern, task), task
