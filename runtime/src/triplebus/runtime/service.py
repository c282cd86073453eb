"""The shell every triplebus process shares: arguments, config, the node, the run loop.

A role or service module provides a config Struct (with a `node: NodeConfig` field) and a
function that builds its request handler from the config and the node; `run_service` does
the rest. LLM roles build on it with `triplebus.llm.LLMRole`.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol, TypeVar

from triplebus.runtime._bus import Handler
from triplebus.runtime._config import NodeConfig, load_config
from triplebus.runtime._node import Node
from triplebus.runtime.errors import TriplebusError

__all__ = [
    "HasNode",
    "parse_service_args",
    "run_service",
]

log = logging.getLogger("triplebus.service")

C = TypeVar("C", bound="HasNode")


class HasNode(Protocol):
    @property
    def node(self) -> NodeConfig: ...


def parse_service_args(prog: str, argv: Sequence[str] | None) -> argparse.Namespace:
    """`--config FILE.toml` and repeatable `--set dotted.path=value` overrides."""
    p = argparse.ArgumentParser(prog=prog, description=f"Run one {prog} process on the bus.")
    p.add_argument("--config", type=Path, default=None, help="TOML config (default: built-in)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="override a config value, e.g. --set node.ns=lab (repeatable)",
    )
    p.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    return p.parse_args(argv)


def run_service(
    prog: str,
    role: str,
    config_type: type[C],
    build: Callable[[C, Node], Handler | None],
    argv: Sequence[str] | None = None,
    concurrency: Callable[[C], int] = lambda cfg: int(getattr(cfg, "concurrency", 1)),
) -> int:
    """Load config, open the node, build the handler, serve until SIGINT/SIGTERM.

    The role name is forced into `node.role`, so a config file cannot make a solver
    announce itself as a sim.
    """
    args = parse_service_args(prog, argv)
    logging.basicConfig(
        level=args.log_level.upper(),
        stream=sys.stderr,
        format=f"%(asctime)s {role} %(levelname)s %(name)s: %(message)s",
    )
    try:
        cfg = load_config(config_type, args.config, [f"node.role={role}", *args.set])
    except TriplebusError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    try:
        node = Node(cfg.node)
    except TriplebusError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    try:
        handler = build(cfg, node)
        if handler is not None:
            node.serve(handler, concurrency=concurrency(cfg))
        else:
            node.announce()
        log.info("%s ready as %s on ns %s", role, node.instance, node.ns)
        node.run_forever()
    finally:
        node.close()
    return 0
