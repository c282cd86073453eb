"""triplebus model service: one GGUF model served through llama.cpp, announced on the bus.

- `LLMServiceConfig` / `main`: the `triplebus-llm` process. It checks the model file (a GGUF
  path or `pkg:<module>/<file>`) and the engine, starts `python -m llama_cpp.server` as a
  child, waits until `GET /v1/models` answers, then announces itself under the `llm` role and
  answers `ModelInfoRequest` with its `ModelInfo` (model name and OpenAI-compatible
  `base_url`). The engine stops with the service.
- `serve_model`, `ServedModel`, `Engine`, `check_engine`: the same without the bus.
- `read_gguf`, `GGUFInfo`, `resolve_model_file`: the model file checks.
- Errors: `ModelServiceError` and its subclasses (see `_errors`).
"""

from triplebus.services.llm._config import LLMServiceConfig
from triplebus.services.llm._engine import ENGINE_MODULES, Engine, check_engine
from triplebus.services.llm._errors import (
    INSTALL_HINT,
    EngineExited,
    EngineNotInstalled,
    EngineNotReady,
    ModelFileInvalid,
    ModelFileMissing,
    ModelServiceError,
)
from triplebus.services.llm._gguf import GGUFInfo, read_gguf, resolve_model_file
from triplebus.services.llm._service import ModelInfoHandler, ServedModel, main, serve_model

__all__ = [
    "ENGINE_MODULES",
    "INSTALL_HINT",
    "Engine",
    "EngineExited",
    "EngineNotInstalled",
    "EngineNotReady",
    "GGUFInfo",
    "LLMServiceConfig",
    "ModelFileInvalid",
    "ModelFileMissing",
    "ModelInfoHandler",
    "ModelServiceError",
    "ServedModel",
    "check_engine",
    "main",
    "read_gguf",
    "resolve_model_file",
    "serve_model",
]
