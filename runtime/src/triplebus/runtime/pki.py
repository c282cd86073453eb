"""A deployment's certificates and credentials: a CA, the router's certificate, and one client
certificate and password per identity (`triplebus certs DIR`), made with the `openssl` command.

Layout of DIR (what `triplebus.runtime.access.router_config(pki_dir=DIR)` refers to)::

    ca.pem  ca-key.pem             the deployment's CA (keep ca-key.pem offline)
    router.pem  router-key.pem     the router's certificate (SANs: the names clients dial)
    <name>.pem  <name>-key.pem     one client certificate per identity, CN = <name>
    users.txt                      <name>:<password> per identity (the router's dictionary)
    <name>.node.toml               the NodeConfig [bus] of <name>: client mode, its certificate,
                                   key and password (load_config(NodeConfig, ...) reads it)
    router.json5                   the secure router config with these paths and identities

Running it again on the same DIR keeps the CA, the identities' keys, certificates and
passwords that exist, adds the missing ones, and rewrites the router's certificate,
users.txt, the node files and router.json5 (for a new operator, say). Private keys and
users.txt are written mode 0600.
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import secrets
import shutil
import subprocess
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import NamedTuple

from triplebus.runtime.access import NODE_ROLE, TABLE, router_config_text
from triplebus.runtime.errors import ConfigError

__all__ = ["Pki", "make_pki"]

_NAME = re.compile(r"^[a-z][a-z0-9-]{0,62}$")
_RESERVED = {"ca", "router", "users"}


class Pki(NamedTuple):
    """What `make_pki` wrote: the directory, each identity's kind and password."""

    directory: Path
    identities: dict[str, str]
    passwords: dict[str, str]

    def node_file(self, name: str) -> Path:
        return self.directory / f"{name}.node.toml"


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise ConfigError("`openssl` is not on PATH: install it (e.g. apt-get install openssl)")
    r = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        raise ConfigError(f"openssl {args[0]} failed: {r.stderr.strip()[-500:]}")


def _private(path: Path) -> None:
    os.chmod(path, 0o600)


_KEY = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")


def _san(host: str) -> str:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return f"DNS:{host}"
    return f"IP:{host}"


def _sign(d: Path, name: str, extensions: str, days: int) -> None:
    """A key and a certificate with CN=name, signed by the CA in `d`."""
    _openssl("req", *_KEY, "-subj", f"/CN={name}", "-keyout", f"{name}-key.pem",
             "-out", f"{name}.csr", cwd=d)  # fmt: skip
    _private(d / f"{name}-key.pem")
    ext = d / f"{name}.ext"
    ext.write_text(extensions)
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
             "-set_serial", f"0x{secrets.token_hex(16)}", "-days", str(days),
             "-extfile", ext.name, "-out", f"{name}.pem", cwd=d)  # fmt: skip
    (d / f"{name}.csr").unlink()
    ext.unlink()


def _read_users(path: Path) -> dict[str, str]:
    if not path.is_file():
        return {}
    out: dict[str, str] = {}
    for line in path.read_text().splitlines():
        user, sep, password = line.partition(":")
        if sep:
            out[user] = password
    return out


def _toml(value: object) -> str:
    return json.dumps(value)  # JSON strings, lists of strings and booleans are TOML too


def _node_file(d: Path, name: str, kind: str, password: str, connect: list[str]) -> str:
    return "\n".join(
        [
            f"# Bus identity {name!r} (kind {kind}), written by `triplebus certs`. Use it as",
            "# the [node.bus] table of a process's config, or as a NodeConfig file.",
            f"role = {_toml(NODE_ROLE[kind])}",
            "",
            "[bus]",
            'mode = "client"',
            "listen = []",
            f"connect = {_toml(connect)}",
            f"user = {_toml(name)}",
            f"password = {_toml(password)}",
            "",
            "[bus.tls]",
            f"root_ca_certificate = {_toml(str(d / 'ca.pem'))}",
            f"certificate = {_toml(str(d / f'{name}.pem'))}",
            f"private_key = {_toml(str(d / f'{name}-key.pem'))}",
            "mtls = true",
            "",
        ]
    )


def make_pki(
    directory: str | Path,
    identities: Mapping[str, str],
    *,
    router_hosts: Iterable[str] = ("localhost", "127.0.0.1"),
    listen: Iterable[str] = ("tls/0.0.0.0:7447",),
    connect: Iterable[str] = (),
    days: int = 365,
) -> Pki:
    """Make (or complete) a deployment's PKI in `directory`; see the module doc.

    Args:
        identities: name -> kind (a key of `triplebus.runtime.access.TABLE`).
        router_hosts: the DNS names and addresses clients reach the router by (its
            certificate's SANs; clients verify the name they dial).
        listen: the router's listen endpoints (into router.json5).
        connect: the endpoints the node files dial (default: `tls/<first host>:7447`).

    Raises:
        ConfigError: a bad name or kind, or openssl failed.
    """
    d = Path(directory).resolve()
    hosts = list(router_hosts)
    if not hosts:
        raise ConfigError("the router needs at least one host name or address for its certificate")
    for name, kind in identities.items():
        if not _NAME.match(name) or name in _RESERVED:
            raise ConfigError(
                f"identity name {name!r}: lower-case letters, digits and '-', starting with a "
                f"letter, and not one of {sorted(_RESERVED)}"
            )
        if kind not in TABLE:
            raise ConfigError(f"identity {name!r}: unknown kind {kind!r}; kinds: {list(TABLE)}")
    d.mkdir(parents=True, exist_ok=True)
    if not ((d / "ca.pem").is_file() and (d / "ca-key.pem").is_file()):
        _openssl("req", "-x509", *_KEY, "-days", str(days), "-subj", "/CN=triplebus-ca",
                 "-addext", "basicConstraints=critical,CA:TRUE",
                 "-addext", "keyUsage=critical,keyCertSign,cRLSign",
                 "-keyout", "ca-key.pem", "-out", "ca.pem", cwd=d)  # fmt: skip
        _private(d / "ca-key.pem")
    sans = ",".join(_san(h) for h in hosts)
    _sign(d, "router", "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n"
          f"extendedKeyUsage=serverAuth\nsubjectAltName={sans}\n", days)  # fmt: skip
    known = _read_users(d / "users.txt")
    passwords: dict[str, str] = {}
    for name in identities:
        have = (d / f"{name}.pem").is_file() and (d / f"{name}-key.pem").is_file()
        if not have:
            _sign(d, name, "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                  "extendedKeyUsage=clientAuth\n", days)  # fmt: skip
        old = known.get(name) if have else None
        passwords[name] = old or secrets.token_urlsafe(24)
    users = d / "users.txt"
    users.write_text("".join(f"{n}:{p}\n" for n, p in sorted(passwords.items())))
    _private(users)
    dial = list(connect) or [f"tls/{hosts[0]}:7447"]
    for name, kind in identities.items():
        node = d / f"{name}.node.toml"
        node.write_text(_node_file(d, name, kind, passwords[name], dial))
        _private(node)
    (d / "router.json5").write_text(
        router_config_text(pki_dir=str(d), listen=tuple(listen), identities=dict(identities))
    )
    return Pki(d, dict(identities), passwords)
