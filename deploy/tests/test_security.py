"""The access table and what is generated from it (issue 16, deliverable 1): the shipped secure
router config and the docs' table are its output, the issue's rules hold in it, each identity
binds its certificate to its user, and `triplebus certs` makes (and completes) a PKI that
openssl itself verifies. The matrix measured against real routers is tests/test_acl_matrix.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from triplebus.runtime import ConfigError, NodeConfig, load_config
from triplebus.runtime.access import (
    KINDS,
    acl,
    default_identities,
    markdown_table,
    permits,
    router_config_text,
)
from triplebus.runtime.pki import make_pki

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "deploy" / "configs"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "triplebus.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_the_shipped_secure_router_config_is_the_generated_one() -> None:
    shipped = (CONFIGS / "router-secure.json5").read_text()
    assert shipped == router_config_text(), "regenerate: triplebus acl > " + str(
        CONFIGS / "router-secure.json5"
    )
    r = _cli("acl")
    assert r.returncode == 0, r.stderr
    assert r.stdout == shipped


def test_the_docs_show_the_generated_table() -> None:
    assert markdown_table() in (ROOT / "docs" / "SECURITY.md").read_text()
    r = _cli("acl", "--markdown")
    assert r.returncode == 0 and r.stdout == markdown_table()


def _who(op: str, rel: str) -> set[str]:
    return {k for k in KINDS if permits(k, op, f"triplebus/lab/{rel}")}  # type: ignore[arg-type]


def test_the_issue_rules_hold_in_the_table() -> None:
    for role in ("sim", "simplifier", "solver", "summarizer", "perception"):
        assert _who("publish", f"rpc/{role}/{role}-1/req") == {"supervisor"}
    # The library's version is what `bench` reports; its appends come from the supervisor.
    assert _who("publish", "rpc/library/lib-1/req") == {"supervisor", "operator"}
    for role in ("simplifier", "solver", "summarizer"):
        assert _who("publish", f"control/{role}") == {"operator"}  # swap and drain
    assert _who("publish", "rpc/supervisor/sup-1/req") == {"operator"}  # submit
    serving = ("supervisor", "simplifier", "solver", "summarizer", "sim", "perception", "library")
    for role in (*serving, "llm"):
        # Only the role itself holds its tokens, answers its requests and hears them (and
        # the recorder, which hears everything).
        assert _who("token", f"alive/{role}/x") == {role}
        assert _who("publish", f"rpc/{role}/x/rep") == {role}
        assert _who("subscribe", f"rpc/{role}/x/req") == {role, "recorder"}
    assert (
        _who("publish", "rpc/supervisor/x/rep")
        == _who("publish", "skill/verdict")
        == {"supervisor"}
    )  # an episode's result is the supervisor's reply
    assert _who("publish", "library/update") == {"library"}
    # The recorder reads everything and writes nothing but its own status and events.
    assert _who("subscribe", "**") == _who("subscribe", "rpc/**") == {"recorder"}
    assert permits("recorder", "publish", "triplebus/lab/status/recorder/r1")
    assert not any(
        permits("recorder", "publish", f"triplebus/lab/{k}")
        for k in ("status/sim/s1", "rpc/sim/s1/rep", "rpc/sim/s1/req", "skill/verdict")
    )
    # Prompts and programs (the LLM exchanges): only the recorder.
    assert _who("subscribe", "llm/**") == _who("subscribe", "llm/solver/s1") == {"recorder"}
    assert not permits(None, "subscribe", "triplebus/lab/status/sim/s1")


def test_the_table_names_only_keys_of_triplebus_topics_and_every_role() -> None:
    from triplebus.runtime.access import TABLE, grants
    from triplebus.schemas import topics

    assert set(topics.RPC) <= set(KINDS)  # every serving role has its identity kind
    assert set(topics.ROLES) - {"cli"} <= set(KINDS)
    for kind in KINDS:
        g = grants(kind)
        for rel in (*g.publish, *g.subscribe, *g.token):
            if rel == "**":
                continue
            concrete = "/".join("x/y" if c == "**" else "x" if c == "*" else c
                                for c in rel.split("/"))  # fmt: skip
            if concrete.startswith("alive/"):
                continue  # liveliness tokens carry no message type
            topics.type_for_key(f"triplebus/lab/{concrete}")  # raises for a key of no topic
    assert TABLE["recorder"].subscribe == ("**",)


def test_each_identity_is_one_subject_binding_its_certificate_to_its_user() -> None:
    ids = default_identities(["alice", "bob"])
    conf = acl(ids)
    assert conf["default_permission"] == "deny"
    # One subject per identity: Zenoh matches a subject on all its properties together, so
    # alice's certificate with bob's password matches no subject.
    for subject in conf["subjects"]:
        assert subject["cert_common_names"] == subject["usernames"] == [subject["id"]]
    assert {s["id"] for s in conf["subjects"]} == set(ids)
    policies = {p["id"]: p for p in conf["policies"]}
    assert policies["operator"]["subjects"] == ["alice", "bob"]
    rules = {r["id"] for r in conf["rules"]}
    assert all(set(p["rules"]) <= rules for p in conf["policies"])
    with pytest.raises(ValueError, match="unknown kind"):
        acl({"mallory": "root"})


def _openssl(*args: str) -> str:
    r = subprocess.run(["openssl", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_certs_makes_a_pki_and_completes_it_without_replacing_anything(tmp_path: Path) -> None:
    d = tmp_path / "pki"
    r = _cli("certs", str(d), "--router-host", "router.lab", "--router-host", "10.0.0.5")
    assert r.returncode == 0, r.stderr
    for kind in KINDS:
        name = kind
        _openssl("verify", "-CAfile", str(d / "ca.pem"), str(d / f"{name}.pem"))
        subject = _openssl("x509", "-in", str(d / f"{name}.pem"), "-noout", "-subject")
        assert subject.strip().endswith(f"CN = {name}")
        assert (d / f"{name}-key.pem").stat().st_mode & 0o077 == 0
        node = load_config(NodeConfig, d / f"{name}.node.toml")
        assert node.bus.user == name and node.bus.mode == "client"
        assert node.bus.tls is not None and node.bus.tls.mtls
        assert node.bus.tls.certificate == str(d / f"{name}.pem")
        assert node.bus.connect == ["tls/router.lab:7447"]
    router = _openssl("x509", "-in", str(d / "router.pem"), "-noout", "-ext", "subjectAltName")
    assert "DNS:router.lab" in router and "IP Address:10.0.0.5" in router
    users = dict(line.split(":", 1) for line in (d / "users.txt").read_text().splitlines())
    assert set(users) == set(KINDS) and len(set(users.values())) == len(KINDS)
    assert (d / "users.txt").stat().st_mode & 0o077 == 0
    ca, solver = (d / "ca.pem").read_bytes(), (d / "solver.pem").read_bytes()

    # Again, with a second operator: everything that existed stays, bob is added.
    r = _cli("certs", str(d), "--operator", "operator", "--operator", "bob")
    assert r.returncode == 0, r.stderr
    again = dict(line.split(":", 1) for line in (d / "users.txt").read_text().splitlines())
    assert {k: again[k] for k in users} == users and "bob" in again
    assert (d / "ca.pem").read_bytes() == ca and (d / "solver.pem").read_bytes() == solver
    import zenoh

    conf = zenoh.Config.from_file(str(d / "router.json5"))
    subjects = json.loads(conf.get_json("access_control/subjects"))
    assert {s["id"] for s in subjects} == set(KINDS) | {"bob"}
    assert json.loads(conf.get_json("transport/link/tls/root_ca_certificate")) == str(d / "ca.pem")


def test_certs_refuses_bad_names_and_kinds(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="identity name"):
        make_pki(tmp_path, {"Bad Name": "solver"})
    with pytest.raises(ConfigError, match="unknown kind"):
        make_pki(tmp_path, {"mallory": "root"})
    r = _cli("certs", str(tmp_path), "--identity", "solver-gpu")
    assert r.returncode == 2 and "NAME=KIND" in r.stderr
