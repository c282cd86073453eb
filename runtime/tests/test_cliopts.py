"""One set of bus options for every command that joins the bus (`triplebus.runtime.cliopts`)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from triplebus.runtime import DEFAULT_HUB, ConfigError
from triplebus.runtime.cliopts import BUS_CONFIG_ENV, add_bus_options, bus_node_config

OPERATOR = """\
# as `triplebus certs` writes it
role = "cli"

[bus]
mode = "client"
listen = []
connect = ["tls/router.lab:7447"]
user = "operator"
password = "s3cret"

[bus.tls]
root_ca_certificate = "/etc/triplebus/tls/ca.pem"
certificate = "/etc/triplebus/tls/operator.pem"
private_key = "/etc/triplebus/tls/operator-key.pem"
mtls = true
"""


def _args(*argv: str, listen: bool = False) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_bus_options(p, listen=listen)
    p.add_argument("instruction", nargs="?")
    return p.parse_args(argv)


def test_without_options_a_command_is_a_loopback_peer_of_the_hub() -> None:
    cfg = bus_node_config(_args(), environ={})
    assert (cfg.role, cfg.ns, cfg.heartbeat_s) == ("cli", "default", 0)
    assert cfg.bus.mode == "peer" and cfg.bus.connect == [DEFAULT_HUB]
    assert cfg.bus.listen == ["tcp/127.0.0.1:0"] and cfg.bus.tls is None


def test_a_bus_config_file_gives_tls_credentials_and_endpoint(tmp_path: Path) -> None:
    f = tmp_path / "operator.node.toml"
    f.write_text(OPERATOR)
    cfg = bus_node_config(_args("--bus-config", str(f), "--ns", "lab"), environ={})
    assert (cfg.ns, cfg.bus.mode, cfg.bus.listen) == ("lab", "client", [])
    assert cfg.bus.connect == ["tls/router.lab:7447"]
    assert (cfg.bus.user, cfg.bus.password) == ("operator", "s3cret")
    assert cfg.bus.tls is not None and cfg.bus.tls.certificate.endswith("operator.pem")
    # --connect overrides the file's endpoint, nothing else
    other = bus_node_config(
        _args("--bus-config", str(f), "--connect", "tls/10.0.0.2:7447"), environ={}
    )
    assert other.bus.connect == ["tls/10.0.0.2:7447"] and other.bus.user == "operator"


def test_the_environment_names_the_bus_config_for_every_command(tmp_path: Path) -> None:
    f = tmp_path / "operator.node.toml"
    f.write_text(OPERATOR)
    cfg = bus_node_config(_args(), environ={BUS_CONFIG_ENV: str(f)})
    assert cfg.bus.user == "operator" and cfg.bus.mode == "client"


def test_a_process_config_with_a_node_table_works_too(tmp_path: Path) -> None:
    f = tmp_path / "solver.toml"
    f.write_text(
        '[node]\nrole = "solver"\nns = "lab"\ninstance = "solver-1"\n\n'
        '[node.bus]\nconnect = ["tcp/10.0.0.1:7447"]\n\n[model]\nbackend = "rules"\n'
    )
    cfg = bus_node_config(_args("--bus-config", str(f)), environ={})
    assert (cfg.role, cfg.ns, cfg.bus.connect) == ("cli", "lab", ["tcp/10.0.0.1:7447"])
    assert cfg.instance != "solver-1"  # a command never takes a process's instance name


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (None, "does-not-exist.toml"),
        ("role = ", "not valid TOML"),
        ('[bus]\nmode = "satellite"\n', "invalid bus config"),
        ('[bus]\nmode = "client"\nconnect = []\n', "a client needs an endpoint"),
    ],
)
def test_a_bad_bus_config_is_a_typed_error(tmp_path: Path, text: str | None, match: str) -> None:
    f = tmp_path / "does-not-exist.toml"
    if text is not None:
        f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        bus_node_config(_args("--bus-config", str(f)), environ={})


def test_connect_takes_one_endpoint_and_leaves_the_positional_alone() -> None:
    """`submit --connect X "instr"` swallowed the instruction when --connect took several."""
    args = _args("--connect", "tcp/10.0.0.1:7447", "move up", "--connect", "tcp/10.0.0.2:7447")
    assert args.instruction == "move up"
    cfg = bus_node_config(args, environ={})
    assert cfg.bus.connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]


def test_a_client_listens_nowhere_unless_told() -> None:
    assert bus_node_config(_args("--mode", "client"), environ={}).bus.listen == []
    told = bus_node_config(_args("--listen", "tcp/0.0.0.0:7448", listen=True), environ={})
    assert told.bus.listen == ["tcp/0.0.0.0:7448"]
