"""The command-line options for joining the bus, shared by every command that joins it.

`triplebus submit`, `peers`, `swap`, `drain`, `replay` and `replay --rerun` take the same
options, so one bus config works for all of them: a secure deployment's operator passes the
`<name>.node.toml` that `triplebus certs` wrote (TLS paths, user, password, the router's
endpoint) once, with `--bus-config FILE` or the `TRIPLEBUS_BUS_CONFIG` environment variable.
`--connect` and `--mode` override what the file says; without a file a command joins as a
peer of the loopback hub.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping
from typing import Any

import msgspec
from triplebus.runtime._config import DEFAULT_HUB, NodeConfig, _merge_bus_files, _read_toml
from triplebus.runtime.errors import ConfigError

__all__ = ["BUS_CONFIG_ENV", "add_bus_options", "bus_node_config"]

BUS_CONFIG_ENV = "TRIPLEBUS_BUS_CONFIG"
"""The environment variable naming the bus config when `--bus-config` is not given."""


def add_bus_options(p: argparse.ArgumentParser, *, ns: bool = True, listen: bool = False) -> None:
    """Add the bus options to a command's parser.

    Args:
        ns: add `--ns` too (a command whose `--ns` means something else adds its own).
        listen: add `--listen` (a command others connect to).
    """
    g = p.add_argument_group("bus")
    if ns:
        g.add_argument(
            "--ns",
            default=None,
            help="deployment namespace (default: the bus config's, else 'default')",
        )
    g.add_argument(
        "--bus-config",
        metavar="NODE.toml",
        default=None,
        help="how to join the bus: a NodeConfig TOML (its [bus] table: mode, endpoints, TLS, "
        "user, password), e.g. the <name>.node.toml of `triplebus certs`, or a process "
        f"config with a [node] table (default: ${BUS_CONFIG_ENV}, else a loopback peer)",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"a Zenoh endpoint to connect to, repeatable (default: the bus config's, else "
        f"{DEFAULT_HUB})",
    )
    g.add_argument(
        "--mode",
        choices=["peer", "client"],
        default=None,
        help="join as a peer or as a client of a router (default: the bus config's, else peer)",
    )
    if listen:
        g.add_argument(
            "--listen",
            action="append",
            default=[],
            metavar="ENDPOINT",
            help="a Zenoh endpoint to listen on, repeatable (default: an ephemeral loopback "
            "port for a peer, none for a client)",
        )


def _from_file(path: str) -> dict[str, Any]:
    tree = _read_toml(path, "bus config")
    node = tree.get("node")
    return dict(node) if isinstance(node, dict) else dict(tree)


def bus_node_config(
    args: argparse.Namespace,
    role: str = "cli",
    *,
    ns: str | None = None,
    environ: Mapping[str, str] = os.environ,
) -> NodeConfig:
    """The NodeConfig a command joins the bus with, from the options `add_bus_options` added.

    Args:
        role: the node role the command runs as (`cli`: an operator's commands).
        ns: the namespace, for a command with its own namespace option (default: `--ns`).

    Raises:
        ConfigError: the bus config file is missing or invalid.
    """
    path = getattr(args, "bus_config", None) or environ.get(BUS_CONFIG_ENV, "")
    tree: dict[str, Any] = _from_file(path) if path else {}
    _merge_bus_files(tree)  # a file may name its bus's own file, as a process config may
    tree.pop("bus_file", None)
    bus: dict[str, Any] = dict(tree.get("bus") or {})
    mode = getattr(args, "mode", None)
    if mode:
        bus["mode"] = mode
    if getattr(args, "connect", None):
        bus["connect"] = list(args.connect)
    if getattr(args, "listen", None):
        bus["listen"] = list(args.listen)
    elif not path or "listen" not in bus:
        # A one-shot command needs no well-known port: a peer listens on an ephemeral
        # loopback one (so gossip can link it), a client on none.
        bus["listen"] = [] if bus.get("mode", "peer") == "client" else ["tcp/127.0.0.1:0"]
    tree.update(
        role=role,
        ns=ns or getattr(args, "ns", None) or tree.get("ns") or "default",
        bus=bus,
        heartbeat_s=0,
    )
    tree.pop("instance", None)  # a command gets an instance name of its own
    try:
        cfg = msgspec.convert(tree, NodeConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"invalid bus config {path or '(options)'}: {exc}") from exc
    if not cfg.bus.connect and cfg.bus.mode == "client":
        raise ConfigError(f"bus config {path or '(options)'}: a client needs an endpoint")
    return cfg
