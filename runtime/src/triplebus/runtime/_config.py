"""Typed configuration: the bus section every process shares, and TOML loading with overrides.

Config types forbid unknown fields, so a typo fails at start with its `$.path`.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import msgspec
from triplebus.runtime.errors import ConfigError

__all__ = [
    "DEFAULT_HUB",
    "BusConfig",
    "NodeConfig",
    "TlsConfig",
    "default_instance",
    "load_config",
    "zenoh_config",
]

DEFAULT_HUB = "tcp/127.0.0.1:7447"
"""Where peers meet on a single machine: one process listens here, the others connect."""

T = TypeVar("T")


class TlsConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """TLS material (paths to PEM files). `mtls` also presents a client certificate."""

    root_ca_certificate: str
    certificate: str = ""
    private_key: str = ""
    mtls: bool = False
    verify_name_on_connect: bool = True


class BusConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How a process joins Zenoh.

    The default is a peer on loopback that connects to `DEFAULT_HUB` and listens on an
    ephemeral loopback port; gossip then meshes the peers. Multicast scouting stays off
    unless turned on here.
    """

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = msgspec.field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: list[str] = msgspec.field(default_factory=lambda: [DEFAULT_HUB])
    multicast_scouting: bool = False
    gossip: bool = True
    # Zenoh's own default: a shorter lease declares busy peers dead on a loaded 2-core host
    # (a crashed process is still seen at once: its TCP connection closes).
    lease_ms: int = 10000
    shared_memory: bool = True
    tls: TlsConfig | None = None
    user: str = ""
    password: str = ""
    # Router side: a `user:password` per line file for user/password authentication.
    auth_dictionary_file: str = ""
    # Optional base JSON5 file (e.g. a stock zenohd config); the fields above override it.
    zenoh_config_file: str = ""
    # Raw overrides, key path -> JSON value, applied last (e.g. {"access_control": {...}}).
    extra: dict[str, Any] = {}


class NodeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Identity of one process on the bus, and how many requests it lets wait.

    `max_queued` bounds the requests waiting for a handler thread in all, and
    `max_queued_per_sender` those of one sender (`header.sender`); a request beyond either
    is refused at once with a retryable `Busy` error, instead of waiting behind the others.
    """

    role: str
    ns: str = "default"
    instance: str = ""
    bus: BusConfig = msgspec.field(default_factory=BusConfig)
    # A TOML file whose [bus] table is this node's bus (an identity's `<name>.node.toml` from
    # `triplebus certs`): its password and key paths stay in that file, mode 0600, instead of
    # on a command line. Keys set in `bus` itself win over the file's.
    bus_file: str = ""
    heartbeat_s: float = 1.0
    max_queued: Annotated[int, msgspec.Meta(ge=1)] = 64
    max_queued_per_sender: Annotated[int, msgspec.Meta(ge=1)] = 16


def default_instance(role: str) -> str:
    """A readable, unique-per-host instance name: `<role>-<host>-<pid>`."""
    host = socket.gethostname().split(".")[0].replace("/", "_") or "host"
    return f"{role}-{host}-{os.getpid()}"


def _set(conf: Any, key: str, value: Any) -> None:
    conf.insert_json5(key, json.dumps(value))


def zenoh_config(bus: BusConfig) -> Any:
    """Build a `zenoh.Config` from a `BusConfig`.

    Raises:
        ConfigError: the base file or an override is rejected by Zenoh.
    """
    import zenoh

    try:
        conf = (
            zenoh.Config.from_file(bus.zenoh_config_file)
            if bus.zenoh_config_file
            else zenoh.Config()
        )
        _set(conf, "mode", bus.mode)
        _set(conf, "scouting/multicast/enabled", bus.multicast_scouting)
        _set(conf, "scouting/gossip/enabled", bus.gossip)
        _set(conf, "listen/endpoints", bus.listen)
        _set(conf, "connect/endpoints", bus.connect)
        _set(conf, "transport/link/tx/lease", bus.lease_ms)
        _set(conf, "transport/shared_memory/enabled", bus.shared_memory)
        if bus.tls is not None:
            tls = bus.tls
            _set(conf, "transport/link/tls/root_ca_certificate", tls.root_ca_certificate)
            _set(conf, "transport/link/tls/verify_name_on_connect", tls.verify_name_on_connect)
            if tls.certificate:
                _set(conf, "transport/link/tls/listen_certificate", tls.certificate)
                _set(conf, "transport/link/tls/listen_private_key", tls.private_key)
            if tls.mtls:
                _set(conf, "transport/link/tls/enable_mtls", True)
                _set(conf, "transport/link/tls/connect_certificate", tls.certificate)
                _set(conf, "transport/link/tls/connect_private_key", tls.private_key)
        if bus.user:
            _set(conf, "transport/auth/usrpwd/user", bus.user)
            _set(conf, "transport/auth/usrpwd/password", bus.password)
        if bus.auth_dictionary_file:
            _set(conf, "transport/auth/usrpwd/dictionary_file", bus.auth_dictionary_file)
        for key, value in bus.extra.items():
            _set(conf, key, value)
    except (zenoh.ZError, ValueError, OSError) as exc:
        raise ConfigError(f"invalid Zenoh configuration: {exc}") from exc
    return conf


def _apply_override(tree: dict[str, Any], override: str) -> None:
    path, sep, raw = override.partition("=")
    if not sep or not path:
        raise ConfigError(f"override {override!r} is not of the form a.b.c=value")
    try:
        value: Any = json.loads(raw)
    except json.JSONDecodeError:
        value = raw  # a bare word is a string: `node.ns=lab`
    node = tree
    *parents, leaf = path.split(".")
    for part in parents:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"override {override!r}: $.{path} crosses a non-table value")
        node = child
    node[leaf] = value


def _read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file as a table; `what` names it in the typed error (`bus_file`, ...).

    Raises:
        ConfigError: the file cannot be read or is not TOML.
    """
    p = Path(path).expanduser()
    try:
        tree: dict[str, Any] = msgspec.toml.decode(p.read_bytes())
    except OSError as exc:
        raise ConfigError(f"{what} {p}: {exc.strerror or exc}") from exc
    except msgspec.DecodeError as exc:
        raise ConfigError(f"{what} {p} is not valid TOML: {exc}") from exc
    return tree


def _merge_bus_files(tree: dict[str, Any]) -> None:
    """Under every table with a `bus_file` (a NodeConfig: the top level or a `node` table),
    the file's [bus] table is the base of `bus`."""
    for table in (tree, tree.get("node")):
        if not isinstance(table, dict) or not table.get("bus_file"):
            continue
        f = Path(str(table["bus_file"])).expanduser()
        base = _read_toml(f, "bus_file").get("bus")
        if not isinstance(base, dict):
            raise ConfigError(f"bus_file {f} has no [bus] table")
        own = table.get("bus") or {}
        if not isinstance(own, dict):
            raise ConfigError("$.bus: expected a table")
        table["bus"] = {**base, **own}


def load_config(tp: type[T], path: str | Path | None = None, overrides: list[str] = ()) -> T:  # type: ignore[assignment]
    """Load a config Struct from TOML, apply `a.b=value` overrides, validate.

    Args:
        tp: the config Struct type (forbids unknown fields).
        path: a TOML file, or None for all defaults.
        overrides: `dotted.path=value` strings; values parse as JSON, else as strings.

    Raises:
        ConfigError: the file is missing or invalid; the message names the `$.path`.
    """
    tree: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            tree = msgspec.toml.decode(p.read_bytes())
        except FileNotFoundError as exc:
            raise ConfigError(f"config file {p} does not exist") from exc
        except msgspec.DecodeError as exc:
            raise ConfigError(f"{p} is not valid TOML: {exc}") from exc
    for override in overrides:
        _apply_override(tree, override)
    _merge_bus_files(tree)
    try:
        return msgspec.convert(tree, tp)
    except msgspec.ValidationError as exc:
        where = f" in {path}" if path is not None else ""
        raise ConfigError(f"invalid {tp.__name__}{where}: {exc}") from exc
