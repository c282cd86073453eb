from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest
from triplebus.runtime import BusConfig, ConfigError, NodeConfig, load_config, zenoh_config


class RoleConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    node: NodeConfig
    attempts: int = 3


def test_load_config_with_overrides(tmp_path: Path) -> None:
    f = tmp_path / "solver.toml"
    f.write_text(
        '[node]\nrole = "solver"\nns = "lab"\n'
        '[node.bus]\nmode = "client"\nconnect = ["tcp/127.0.0.1:7447"]\n'
    )
    cfg = load_config(RoleConfig, f, ["attempts=5", "node.instance=gpu-1"])
    assert cfg.attempts == 5
    assert cfg.node.instance == "gpu-1" and cfg.node.ns == "lab"
    assert cfg.node.bus.mode == "client" and cfg.node.bus.multicast_scouting is False


def test_typo_fails_with_its_path(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text('[node]\nrole = "solver"\n[node.bus]\nmulticast_scoutnig = true\n')
    with pytest.raises(
        ConfigError, match=r"\$\.node\.bus.*multicast_scoutnig|multicast_scoutnig.*\$\.node\.bus"
    ):
        load_config(RoleConfig, f)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(RoleConfig, tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match=r"\$\.attempts"):
        load_config(RoleConfig, None, ["node.role=x", "attempts=many"])


def test_default_bus_is_loopback_without_multicast() -> None:
    conf = zenoh_config(BusConfig())
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_tls_and_user_password_reach_zenoh_config() -> None:
    from triplebus.runtime import TlsConfig

    bus = BusConfig(
        mode="client",
        connect=["tls/127.0.0.1:7447"],
        user="solver",
        password="pw",
        tls=TlsConfig(
            root_ca_certificate="/ca.pem", certificate="/c.pem", private_key="/k.pem", mtls=True
        ),
    )
    conf = zenoh_config(bus)
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "solver"
    assert json.loads(conf.get_json("transport/link/tls/root_ca_certificate")) == "/ca.pem"
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True


def test_a_bus_file_is_the_base_of_the_bus_and_keeps_secrets_off_the_command_line(
    tmp_path: Path,
) -> None:
    from triplebus.runtime import ConfigError, NodeConfig, load_config

    identity = tmp_path / "solver.node.toml"
    identity.write_text(
        'role = "solver"\n[bus]\nmode = "client"\nlisten = []\nconnect = ["tls/a:7447"]\n'
        'user = "solver"\npassword = "s3cret"\n'
    )
    cfg = load_config(
        NodeConfig,
        None,
        ["role=solver", f"bus_file={identity}", 'bus.connect=["tls/b:7447"]'],
    )
    assert (cfg.bus.user, cfg.bus.password, cfg.bus.mode) == ("solver", "s3cret", "client")
    assert cfg.bus.connect == ["tls/b:7447"]  # what the config sets itself wins
    for bad, match in ((tmp_path / "none.toml", "bus_file"), (tmp_path / "x.toml", "no \\[bus\\]")):
        if bad.name == "x.toml":
            bad.write_text('role = "solver"\n')
        with pytest.raises(ConfigError, match=match):
            load_config(NodeConfig, None, ["role=solver", f"bus_file={bad}"])
