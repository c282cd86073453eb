"""LLM access for the Triple-S roles: backends, the hot-swappable client, prompts, parsers.

Backends (all satisfy `LLMBackend`):
    `OpenAIBackend`  any OpenAI-compatible chat endpoint (vLLM, SGLang, llama.cpp, Ollama)
    `ReplayBackend`  answers from recorded `LLMExchange` messages (MCAP log)
    `RulesBackend`   deterministic planner without a model (built by `make_backend`;
                     `triplebus.runtime.llm.RulesBackend` imports it on first access)

A role builds an `LLMClient` from its `ModelConfig`, calls `client.ask(request)` and parses
`reply.text` with the matching `parse_*` function; every call reaches its `on_exchange`
callback as an `ExchangeRecord` to publish as an `LLMExchange`.
"""

from typing import Any

from triplebus.runtime.llm._api_docs import BUILTIN_APIS, ENCAPSULATED_APIS, builtin_apis
from triplebus.runtime.llm._client import (
    BackendFactory,
    ExchangeRecord,
    ExchangeSink,
    LLMClient,
    SwapResult,
)
from triplebus.runtime.llm._errors import (
    LLMConfigError,
    LLMError,
    LLMHTTPError,
    LLMMalformedResponse,
    LLMTimeout,
    LLMUnavailable,
    ReplayedError,
    ReplayMiss,
)
from triplebus.runtime.llm._factory import make_backend
from triplebus.runtime.llm._openai import DEFAULT_BASE_URL, OpenAIBackend, RetryPolicy
from triplebus.runtime.llm._prompts import (
    ROLES,
    CriticAnswer,
    SimplifierAnswer,
    SolverAnswer,
    SummarizerAnswer,
    build_call,
    parse_critic,
    parse_simplifier,
    parse_solver,
    parse_summarizer,
    prompt_version,
    render_apis,
    render_prompt,
    render_scene,
    response_schema,
    role_for_request,
)
from triplebus.runtime.llm._replay import ReplayBackend, prompt_digest, read_exchanges
from triplebus.runtime.llm._secrets import NO_API_KEY, LLMSecrets, load_env_file, resolve_api_key
from triplebus.runtime.llm._types import LLMBackend, LLMCall, LLMReply

__all__ = [
    "BUILTIN_APIS",
    "DEFAULT_BASE_URL",
    "ENCAPSULATED_APIS",
    "NO_API_KEY",
    "ROLES",
    "BackendFactory",
    "CriticAnswer",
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
    "LLMSecrets",
    "LLMTimeout",
    "LLMUnavailable",
    "OpenAIBackend",
    "ReplayBackend",
    "ReplayMiss",
    "ReplayedError",
    "RetryPolicy",
    "SimplifierAnswer",
    "SolverAnswer",
    "SummarizerAnswer",
    "SwapResult",
    "build_call",
    "builtin_apis",
    "load_env_file",
    "make_backend",
    "parse_critic",
    "parse_simplifier",
    "parse_solver",
    "parse_summarizer",
    "prompt_digest",
    "prompt_version",
    "read_exchanges",
    "render_apis",
    "render_prompt",
    "render_scene",
    "resolve_api_key",
    "response_schema",
    "role_for_request",
]


def __getattr__(name: str) -> Any:
    # RulesBackend lives in a module of its own that roles running a model never load.
    if name == "RulesBackend":
        from triplebus.runtime.llm._rules import RulesBackend

        return RulesBackend
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
