"""The model service process: check the model, start the engine, announce it on the bus."""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable, Sequence

import msgspec
from triplebus.runtime import Node
from triplebus.runtime.service import run_service
from triplebus.schemas import Event, Header, Message, ModelInfo, ModelInfoRequest, topics
from triplebus.services.llm._config import LLMServiceConfig
from triplebus.services.llm._engine import Engine, check_engine
from triplebus.services.llm._errors import ModelServiceError
from triplebus.services.llm._gguf import GGUFInfo, read_gguf, resolve_model_file

__all__ = ["ModelInfoHandler", "ServedModel", "main", "serve_model"]

log = logging.getLogger("triplebus.llm")


class ServedModel(msgspec.Struct, frozen=True, kw_only=True):
    """A started engine and what it serves (see `serve_model`)."""

    engine: Engine
    gguf: GGUFInfo
    name: str
    version: str
    start_s: float

    def info(self, header: Header, instance: str, n_ctx: int) -> ModelInfo:
        return ModelInfo(
            header=header,
            instance=instance,
            model=self.name,
            base_url=self.engine.base_url,
            model_file=self.gguf.path,
            size_bytes=self.gguf.size_bytes,
            architecture=self.gguf.architecture,
            n_ctx=n_ctx,
            engine=f"llama-cpp-python {self.version}",
        )


def serve_model(cfg: LLMServiceConfig) -> ServedModel:
    """Check the model file and the engine, start the engine, wait until it answers.

    The checks run cheapest first, and the engine is stopped again when it fails to come up.

    Raises:
        ModelFileMissing: `model_file` is empty or names nothing that exists.
        ModelFileInvalid: the file is not a complete GGUF file.
        EngineNotInstalled: the engine's interpreter lacks llama-cpp-python[server].
        EngineExited: the engine ended while loading the model.
        EngineNotReady: it did not answer `GET /v1/models` within `ready_timeout_s`.
    """
    path = resolve_model_file(cfg.model_file)
    gguf = read_gguf(path)
    python = cfg.python or sys.executable
    version = check_engine(python)
    name = cfg.model_name or path.name.removesuffix(".gguf")
    engine = Engine(
        python=python,
        model=path,
        alias=name,
        host=cfg.host,
        port=cfg.port,
        n_ctx=cfg.n_ctx,
        n_threads=cfg.n_threads,
        prompt_cache_mb=cfg.prompt_cache_mb,
        extra_args=cfg.engine_args,
    )
    try:
        start_s = engine.wait_ready(cfg.ready_timeout_s)
    except BaseException:
        engine.stop()
        raise
    log.info(
        "serving %s (%s, %.1f MB) at %s, ready in %.1f s (llama-cpp-python %s)",
        name, gguf.architecture, gguf.size_bytes / 1e6, engine.base_url, start_s, version,
    )  # fmt: skip
    return ServedModel(engine=engine, gguf=gguf, name=name, version=version, start_s=start_s)


class ModelInfoHandler:
    """The service's request handler: `ModelInfoRequest` -> `ModelInfo`."""

    def __init__(self, info: Callable[[Header], ModelInfo], header: Callable[..., Header]):
        self._info = info
        self._header = header

    def __call__(self, req: Message) -> Message:
        match req:
            case ModelInfoRequest():
                return self._info(self._header(parent=req))
        raise TypeError(f"expected a ModelInfoRequest, got {type(req).__name__}")


def _watch(served: ServedModel, node: Node, died: threading.Event) -> None:
    """Leave the bus when the engine dies, so no role is sent to a dead endpoint."""
    served.engine.wait_exit()
    if node.closed:
        return
    died.set()
    log.error("the engine exited (status %s); leaving the bus", served.engine.proc.returncode)
    node.publish(
        topics.event(node.ns, node.role, node.instance),
        Event(
            header=node.header(),
            level="error",
            kind="engine_exited",
            message=f"the engine serving {served.name} exited with status "
            f"{served.engine.proc.returncode}; last output: {served.engine.tail[-500:]}",
        ),
    )
    node.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """Console script `triplebus-llm --config FILE.toml [--set path=value ...]`.

    Exit status: 0 on SIGINT/SIGTERM, 1 when the model or engine cannot be used (a typed
    error on stderr) or the engine died, 2 for an invalid config.
    """
    served: list[ServedModel] = []
    died = threading.Event()

    def build(cfg: LLMServiceConfig, node: Node) -> ModelInfoHandler:
        t0 = time.monotonic()
        s = serve_model(cfg)
        served.append(s)
        threading.Thread(
            target=_watch, args=(s, node, died), name="engine-watch", daemon=True
        ).start()
        log.info("model service ready %.1f s after start", time.monotonic() - t0)
        return ModelInfoHandler(
            lambda header: s.info(header, node.instance, cfg.n_ctx), node.header
        )

    try:
        status = run_service("triplebus-llm", "llm", LLMServiceConfig, build, argv)
    except ModelServiceError as exc:
        print(f"triplebus-llm: {exc}", file=sys.stderr)
        return 1
    finally:
        for s in served:
            s.engine.stop()
    return 1 if died.is_set() else status
