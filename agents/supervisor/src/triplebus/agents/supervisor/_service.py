"""The supervisor process: builds the handler from its config and serves it."""

from __future__ import annotations

from collections.abc import Sequence

from triplebus.agents.supervisor._episode import Supervisor, SupervisorConfig
from triplebus.runtime import Handler, Node
from triplebus.runtime.service import run_service

__all__ = ["main"]


def _build(cfg: SupervisorConfig, node: Node) -> Handler:
    return Supervisor(node, cfg).handle


def main(argv: Sequence[str] | None = None) -> int:
    """`triplebus-supervisor --config FILE.toml [--set path=value ...]`."""
    return run_service("triplebus-supervisor", "supervisor", SupervisorConfig, _build, argv)
