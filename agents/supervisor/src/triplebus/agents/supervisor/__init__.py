"""Supervisor role: owns episodes — routes each step, enforces timeouts and retries, decides
success when a goal is known, and gates library updates behind skill verification.
"""

from __future__ import annotations

from collections.abc import Sequence

from triplebus.agents.supervisor._episode import (
    METHODS,
    Method,
    StageTimeouts,
    Supervisor,
    SupervisorConfig,
)
from triplebus.runtime import Handler, Node
from triplebus.runtime.service import run_service

__all__ = ["METHODS", "Method", "StageTimeouts", "Supervisor", "SupervisorConfig", "main"]


def _build(cfg: SupervisorConfig, node: Node) -> Handler:
    return Supervisor(node, cfg).handle


def main(argv: Sequence[str] | None = None) -> int:
    """`triplebus-supervisor --config FILE.toml [--set path=value ...]`."""
    return run_service("triplebus-supervisor", "supervisor", SupervisorConfig, _build, argv)
