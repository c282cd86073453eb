"""Across machines: a router with TLS and user/password authentication, clients that present
the CA and credentials, and a client with a wrong password refused with a typed error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import msgspec
import pytest
from busproc import PEER, Proc, free_port, jline
from triplebus.runtime import BusConfig, BusError, Node, NodeConfig, TlsConfig

pytestmark = pytest.mark.slow


def _openssl(*args: str, cwd: Path) -> None:
    r = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


@pytest.fixture
def pki(tmp_path: Path) -> Path:
    """A throw-away CA and a server certificate for localhost / 127.0.0.1."""
    d = tmp_path / "pki"
    d.mkdir()
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
             "-subj", "/CN=tb-test-ca", "-keyout", "ca-key.pem", "-out", "ca.pem",
             cwd=d)  # fmt: skip
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=localhost",
             "-keyout", "router-key.pem", "-out", "router.csr", cwd=d)  # fmt: skip
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    _openssl("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
             "-CAcreateserial", "-days", "2", "-extfile", "ext.cnf",
             "-out", "router.pem", cwd=d)  # fmt: skip
    (d / "users.txt").write_text("sim:sim-secret\ncli:cli-secret\n")
    return d


def test_tls_router_with_user_password(pki: Path) -> None:
    port = free_port()
    conf = pki / "router.json5"
    conf.write_text(
        f"{{ mode: 'router', listen: {{ endpoints: ['tls/127.0.0.1:{port}'] }},"
        " scouting: { multicast: { enabled: false } },"
        f" transport: {{ link: {{ tls: {{ listen_certificate: '{pki / 'router.pem'}',"
        f" listen_private_key: '{pki / 'router-key.pem'}',"
        f" root_ca_certificate: '{pki / 'ca.pem'}' }} }},"
        f" auth: {{ usrpwd: {{ dictionary_file: '{pki / 'users.txt'}' }} }} }} }}"
    )
    tls = TlsConfig(root_ca_certificate=str(pki / "ca.pem"))
    endpoint = [f"tls/localhost:{port}"]

    def client(user: str, password: str) -> BusConfig:
        return BusConfig(mode="client", listen=[], connect=endpoint, tls=tls, user=user,
                         password=password)  # fmt: skip

    router = Proc([sys.executable, "-m", "triplebus.cli", "router", "--config", str(conf)])
    procs = [router]
    try:
        router.expect("listening on", 30)
        sim = Proc([sys.executable, str(PEER), "serve", "sim", "w1",
                    msgspec.json.encode(client("sim", "sim-secret")).decode()])  # fmt: skip
        procs.append(sim)
        sim.expect("READY", 30)
        asker = Proc([sys.executable, str(PEER), "ask", "cli", "c1",
                      msgspec.json.encode(client("cli", "cli-secret")).decode()])  # fmt: skip
        procs.append(asker)
        assert jline(asker.expect("reply_from", 30)) == {"reply_from": "w1", "ok": True}
        with pytest.raises(BusError, match="could not open a Zenoh session as client"):
            Node(NodeConfig(role="cli", ns="t", bus=client("cli", "wrong"), heartbeat_s=0))
    finally:
        for p in procs:
            p.stop()
