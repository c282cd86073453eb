"""The engine: `python -m llama_cpp.server` as a child process, and its health check."""

from __future__ import annotations

import collections
import contextlib
import ctypes
import json
import logging
import os
import signal
import socket
import subprocess
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

from triplebus.services.llm._errors import EngineExited, EngineNotInstalled, EngineNotReady

__all__ = ["CACHE_ACCOUNTING", "ENGINE_MODULES", "LAUNCH", "Engine", "check_engine"]

log = logging.getLogger("triplebus.llm.engine")

ENGINE_MODULES = (
    "llama_cpp",
    "llama_cpp.server",
    "uvicorn",
    "fastapi",
    "sse_starlette",
    "starlette_context",
    "pydantic_settings",
)
"""What `python -m llama_cpp.server` imports: the `[server]` extra of llama-cpp-python."""

# Run in the engine's interpreter: which modules are missing, and the engine's version.
_CHECK = """
import importlib.util, json, sys
missing = []
for name in sys.argv[1:]:
    try:
        found = importlib.util.find_spec(name) is not None
    except Exception as exc:  # a parent package that fails to import (native library)
        found = False
        name = f"{name} ({type(exc).__name__}: {exc})"
    if not found:
        missing.append(name)
version = ""
if not missing:
    from importlib.metadata import version as v
    version = v("llama-cpp-python")
print(json.dumps({"missing": missing, "version": version}))
"""


def check_engine(python: str) -> str:
    """The installed `llama-cpp-python` version in `python`'s environment.

    Raises:
        EngineNotInstalled: the interpreter does not exist, or lacks a module the server
            imports (the message names the extra to install).
    """
    if not Path(python).is_file():
        raise EngineNotInstalled(python, [f"the interpreter itself ({python} does not exist)"])
    try:
        r = subprocess.run(
            [python, "-c", _CHECK, *ENGINE_MODULES],
            capture_output=True,
            text=True,
            timeout=120,
            stdin=subprocess.DEVNULL,
        )
        found = json.loads(r.stdout.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, OSError, ValueError, IndexError) as exc:
        raise EngineNotInstalled(python, [f"a working interpreter ({exc})"]) from exc
    if found["missing"]:
        raise EngineNotInstalled(python, list(found["missing"]))
    return str(found["version"])


# llama.cpp's CPU threads are OpenMP threads, which spin while they wait by default. On cores
# shared with the other processes of a deployment that spinning starves everyone, the engine
# included: on a loaded 2-core machine, SmolLM2's prompt evaluation ran at 100 tokens/s with
# spinning threads and 190-194 with passive ones (a call reusing a cached prefix: 5.9 s vs 1.4 s).
# An explicit OMP_WAIT_POLICY in the environment wins.
_ENGINE_ENV = {"OMP_WAIT_POLICY": "PASSIVE"}


def _free_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:
    # The engine gets SIGTERM when the service dies, however it dies (even SIGKILL).
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


CACHE_ACCOUNTING = """\
import llama_cpp.llama_cache as _cache
_cache.LlamaRAMCache.cache_size = property(
    lambda self: sum(
        s.llama_state_size + s.scores.nbytes + s.input_ids.nbytes
        for s in self.cache_state.values()
    )
)
"""
"""The engine's RAM prompt cache counts only each entry's KV state, but every entry also keeps
a copy of the logits buffer: n_batch x n_vocab float32, 311 MB with Qwen2.5's 151,936-token
vocabulary (against a 72 MB state for a 2,500-token prompt), and n_ctx x n_vocab, 5 GB, with
the server's default `logits_all` (which the engine is therefore started without). Counted
the engine's way, a 2 GiB cache grew to 18.9 GB and the kernel killed the engine. This patch,
applied in the engine before it starts, counts what an entry holds, so `prompt_cache_mb`
bounds the memory the cache really takes."""

LAUNCH = (
    CACHE_ACCOUNTING
    + """\
import runpy
runpy.run_module("llama_cpp.server", run_name="__main__", alter_sys=True)
"""
)
"""`python -c LAUNCH <server args>`: `python -m llama_cpp.server` with the cache patched."""


class Engine:
    """One running `llama_cpp.server` child; `stop()` (or leaving the `with`) ends it.

    Args:
        python: interpreter with llama-cpp-python[server].
        model: the GGUF file.
        alias: the model name the server answers to.
        host, port: where it listens (`port = 0`: a free port, chosen here).
        n_ctx, n_threads: the engine's context window and CPU threads.
        prompt_cache_mb: RAM for evaluated prompt states (0: none).
        extra_args: further engine arguments, verbatim.
    """

    def __init__(
        self,
        *,
        python: str,
        model: Path,
        alias: str,
        host: str = "127.0.0.1",
        port: int = 0,
        n_ctx: int = 8192,
        n_threads: int = 2,
        prompt_cache_mb: int = 0,
        extra_args: list[str] | None = None,
    ) -> None:
        self.host = host
        self.port = port or _free_port(host)
        self.alias = alias
        netloc = f"[{host}]" if ":" in host else host
        self.base_url = f"http://{netloc}:{self.port}/v1"
        self._tail: collections.deque[str] = collections.deque(maxlen=40)
        self._exited = threading.Event()
        args = [
            python, "-c", LAUNCH, "--model", str(model), "--model_alias", alias,
            "--host", host, "--port", str(self.port), "--n_ctx", str(n_ctx),
            "--n_threads", str(n_threads),
            # The server's default keeps the logits of every prompt token: no role asks for
            # logprobs, and with Qwen2.5's 151,936-token vocabulary that made each cached
            # prompt state ~5 GB, larger than the whole prompt cache, so nothing was reused.
            "--logits_all", "false",
        ]  # fmt: skip
        if prompt_cache_mb:
            args += ["--cache", "true", "--cache_type", "ram",
                     "--cache_size", str(prompt_cache_mb << 20)]  # fmt: skip
        args += extra_args or []
        log.info("starting the engine: %s", " ".join(args))
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env={**_ENGINE_ENV, **os.environ, "PYTHONUNBUFFERED": "1"},
            preexec_fn=_die_with_parent,
        )
        self._pump = threading.Thread(target=self._forward, name="engine-log", daemon=True)
        self._pump.start()

    def _forward(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.decode("utf-8", errors="replace").rstrip()
            self._tail.append(line)
            log.debug("engine: %s", line)
        self.proc.wait()
        self._exited.set()

    @property
    def tail(self) -> str:
        """The engine's last lines of output."""
        return "\n".join(self._tail)

    def running(self) -> bool:
        return self.proc.poll() is None

    def wait_exit(self, timeout: float | None = None) -> bool:
        """Wait (bounded) until the engine has exited; True if it has."""
        return self._exited.wait(timeout)

    def models(self, timeout: float = 2.0) -> list[str]:
        """The model ids `GET /v1/models` lists (one request)."""
        with urllib.request.urlopen(f"{self.base_url}/models", timeout=timeout) as r:
            body = json.loads(r.read())
        return [str(m.get("id", "")) for m in body.get("data", [])]

    def wait_ready(self, timeout_s: float) -> float:
        """Poll `GET /v1/models` until it lists this engine's model; returns seconds taken.

        Raises:
            EngineExited: the engine ended while loading (its last output is in the error).
            EngineNotReady: it did not answer within `timeout_s`.
        """
        deadline = self.started + timeout_s
        last = "no answer yet"
        while True:
            if not self.running():
                self._exited.wait(5)  # let the last output arrive
                raise EngineExited(self.proc.returncode, self.tail)
            try:
                if self.alias in self.models(timeout=min(2.0, timeout_s)):
                    return time.monotonic() - self.started
                last = f"/v1/models does not list {self.alias!r}"
            except (urllib.error.URLError, OSError, ValueError) as exc:
                last = f"{type(exc).__name__}: {exc}"
            if time.monotonic() > deadline:
                raise EngineNotReady(f"{self.base_url}/models", timeout_s, last)
            self._exited.wait(0.1)  # poll interval, cut short if the engine exits

    def stop(self, grace: float = 10.0) -> int | None:
        """SIGTERM, wait up to `grace`, then SIGKILL; returns the exit status (idempotent)."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._pump.join(5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
