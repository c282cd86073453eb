"""Choose and build the backend a `ModelConfig` names."""

from __future__ import annotations

from triplebus.llm._errors import LLMConfigError
from triplebus.llm._openai import OpenAIBackend
from triplebus.llm._replay import ReplayBackend
from triplebus.llm._rules import RulesBackend
from triplebus.llm._secrets import LLMSecrets
from triplebus.llm._types import LLMBackend
from triplebus.schemas import ModelConfig

__all__ = ["make_backend", "openai_endpoint"]


def openai_endpoint(spec: str) -> tuple[str, str] | None:
    """`openai:MODEL@URL` -> (MODEL, URL); None for any other form (the command line tools
    that take such a spec say so in their own words)."""
    kind, _, rest = spec.partition(":")
    model, _, url = rest.partition("@")
    return (model, url) if kind == "openai" and model and url else None


def make_backend(cfg: ModelConfig, *, secrets: LLMSecrets | None = None) -> LLMBackend:
    """Build the backend `cfg.backend` names.

    Args:
        cfg: the role's model config.
        secrets: where the openai backend takes its API key from (ignored by the others).

    Returns:
        `RulesBackend` (deterministic, no model), `OpenAIBackend`, or `ReplayBackend`
        loaded from `cfg.replay_file`.

    Raises:
        LLMConfigError: unknown backend, replay without a file, unreadable secrets or log.
    """
    match cfg.backend:
        case "rules":
            return RulesBackend(cfg)
        case "openai":
            if cfg.service and not cfg.base_url:
                raise LLMConfigError(
                    "model service not resolved",
                    expected=f"the endpoint of model service {cfg.service!r}, asked over the bus",
                    got="a config with `service` and no `base_url`",
                    hint="Roles resolve `service` through `LLMRole`; elsewhere set `base_url`.",
                )
            return OpenAIBackend.from_config(cfg, secrets)
        case "replay":
            if not cfg.replay_file:
                raise LLMConfigError(
                    "replay backend without a log",
                    expected="`replay_file` naming an MCAP log",
                    got="an empty replay_file",
                    hint="Set replay_file to the MCAP file recorded by `triplebus record`.",
                )
            return ReplayBackend.from_mcap(cfg.replay_file)
    raise LLMConfigError(  # pragma: no cover - ModelConfig's Literal forbids other values
        "unknown LLM backend",
        expected="'rules', 'openai' or 'replay'",
        got=repr(cfg.backend),
        hint="Fix `backend` in the role's model config.",
    )
