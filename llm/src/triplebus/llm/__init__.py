"""LLM access for the Triple-S roles: the hot-swappable client, its backends, the role shell.

Backends (all satisfy `LLMBackend`):
    `OpenAIBackend`  any OpenAI-compatible chat endpoint (vLLM, SGLang, llama.cpp, Ollama,
                     the `triplebus-llm` model service)
    `ReplayBackend`  answers from recorded `LLMExchange` messages (MCAP log)
    `RulesBackend`   the offline planner of `triplebus.planner`, loaded on first use

A role renders its own prompt (each role package holds a `RolePrompt`, see
`triplebus.llm.prompting`), calls `client.ask(PROMPT, request)` and parses `reply.text` with
its own parser; every call reaches the client's `on_exchange` callback as an
`ExchangeRecord`, which `LLMRole` publishes as an `LLMExchange`.
"""

from triplebus.llm._client import (
    BackendFactory,
    ExchangeRecord,
    ExchangeSink,
    LLMClient,
    SwapResult,
)
from triplebus.llm._errors import (
    LLMConfigError,
    LLMError,
    LLMHTTPError,
    LLMMalformedResponse,
    LLMTimeout,
    LLMTruncated,
    LLMUnavailable,
    ReplayedError,
    ReplayMiss,
)
from triplebus.llm._factory import make_backend, openai_endpoint
from triplebus.llm._openai import DEFAULT_BASE_URL, OpenAIBackend, RetryPolicy
from triplebus.llm._replay import ReplayBackend, prompt_digest, read_exchanges
from triplebus.llm._rules import RulesBackend, RulesBackendError
from triplebus.llm._secrets import (
    NO_API_KEY,
    LLMSecrets,
    endpoint_listed,
    load_env_file,
    resolve_api_key,
)
from triplebus.llm._types import LLMBackend, LLMCall, LLMReply
from triplebus.llm.role import LLMRole, LLMRoleConfig

__all__ = [
    "DEFAULT_BASE_URL",
    "NO_API_KEY",
    "BackendFactory",
    "ExchangeRecord",
    "ExchangeSink",
    "LLMBackend",
    "LLMCall",
    "LLMClient",
    "LLMConfigError",
    "LLMError",
    "LLMHTTPError",
    "LLMMalformedResponse",
    "LLMReply",
    "LLMRole",
    "LLMRoleConfig",
    "LLMSecrets",
    "LLMTimeout",
    "LLMTruncated",
    "LLMUnavailable",
    "OpenAIBackend",
    "ReplayBackend",
    "ReplayMiss",
    "ReplayedError",
    "RetryPolicy",
    "RulesBackend",
    "RulesBackendError",
    "SwapResult",
    "endpoint_listed",
    "load_env_file",
    "make_backend",
    "openai_endpoint",
    "prompt_digest",
    "read_exchanges",
    "resolve_api_key",
]
