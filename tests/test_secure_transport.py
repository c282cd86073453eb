"""The secure router's transport (made by `triplebus certs`) admits only a client with a
certificate of the deployment's CA *and* its password: plain TCP, TLS without a client
certificate, a certificate without a password, a wrong password and a certificate from
another CA are all refused when the session opens (issue 16). Who may do what once admitted
is tests/test_acl_matrix.py."""

from __future__ import annotations

import sys
from pathlib import Path

import msgspec
import pytest
from busproc import Proc, free_port
from triplebus.runtime import BusConfig, BusError, Node, NodeConfig, load_config
from triplebus.runtime.access import default_identities
from triplebus.runtime.pki import make_pki

pytestmark = pytest.mark.slow


def test_only_a_certificate_with_its_password_opens_a_session(tmp_path: Path) -> None:
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    pki = make_pki(tmp_path / "pki", default_identities(), listen=[ep], connect=[ep])
    other = make_pki(tmp_path / "other", {"solver": "solver"})  # another CA, same names
    good = load_config(NodeConfig, pki.node_file("solver")).bus
    assert good.tls is not None
    no_cert = msgspec.structs.replace(
        good, tls=msgspec.structs.replace(good.tls, certificate="", private_key="", mtls=False)
    )
    foreign = load_config(NodeConfig, other.node_file("solver")).bus
    assert foreign.tls is not None
    refused = {
        "plain tcp": BusConfig(mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"]),
        "tls without a client certificate": no_cert,
        "a certificate without a password": msgspec.structs.replace(good, user="", password=""),
        "a wrong password": msgspec.structs.replace(good, password="guess"),
        "a certificate of another CA": msgspec.structs.replace(
            foreign,
            connect=[ep],
            password=good.password,
            tls=msgspec.structs.replace(
                foreign.tls, root_ca_certificate=good.tls.root_ca_certificate
            ),
        ),
    }
    router = Proc([sys.executable, "-m", "triplebus.cli", "router",
                   "--config", str(pki.directory / "router.json5")])  # fmt: skip
    try:
        router.expect("listening on", 30)
        with Node(NodeConfig(role="solver", ns="t", bus=good, heartbeat_s=0)) as node:
            assert node.session.info.zid()
        for what, bus in refused.items():
            with pytest.raises(BusError, match="could not open a Zenoh session"):
                Node(NodeConfig(role="solver", ns="t", bus=bus, heartbeat_s=0))
                pytest.fail(f"{what}: admitted")
    finally:
        router.stop()
