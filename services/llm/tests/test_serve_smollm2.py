"""The model service with the real engine and the real SmolLM2-135M model (no mock).

The first run syncs the locked `llm-engine` group, which builds llama.cpp (see
tests/llm_engine.py); the timeouts below cover the test body, not that one-time build.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import jsonschema
import pytest
from busproc import free_port
from llm_engine import MODEL_NAME, engine
from triplebus.agents.summarizer.prompt import CRITIC_PROMPT
from triplebus.llm import LLMCall, OpenAIBackend
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import ChatMessage, ModelConfig, ModelInfo, ModelInfoRequest
from triplebus.services.llm import LLMServiceConfig, ModelFileInvalid, read_gguf, serve_model

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240, func_only=True)]

ROLE_CONFIG = Path(__file__).resolve().parents[3] / "deploy" / "configs" / "roles" / "llm.toml"


@pytest.fixture(scope="module")
def smollm2() -> tuple[str, str]:
    e = engine()
    return e.python, e.model_file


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
    python, model = smollm2
    cfg = LLMServiceConfig(
        node=NodeConfig(role="llm"), model_file=model, python=python, n_ctx=2048,
        model_name=MODEL_NAME,
    )  # fmt: skip
    served = serve_model(cfg)
    try:
        print(f"engine ready in {served.start_s:.1f} s")
        schema = CRITIC_PROMPT.response_schema()
        assert schema is not None
        backend = OpenAIBackend(
            ModelConfig(
                backend="openai", model=MODEL_NAME, base_url=served.engine.base_url,
                json_schema=True, json_format="json_object", max_tokens=128, timeout_s=60,
            )
        )  # fmt: skip
        with backend:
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
    finally:
        served.engine.stop()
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
