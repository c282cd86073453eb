"""`triplebus certs` and `triplebus acl`: a deployment's identities and the router's access
control, both from the one table in `triplebus.runtime.access`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register"]


def _identities(args: argparse.Namespace) -> dict[str, str]:
    from triplebus.runtime import ConfigError
    from triplebus.runtime.access import default_identities

    out = default_identities(args.operator or ["operator"])
    for spec in args.identity or []:
        name, sep, kind = spec.partition("=")
        if not sep:
            raise ConfigError(f"--identity {spec!r}: expected NAME=KIND, e.g. solver-gpu=solver")
        out[name] = kind
    return out


def _certs(args: argparse.Namespace) -> int:
    from triplebus.runtime.pki import make_pki

    pki = make_pki(
        args.dir,
        _identities(args),
        router_hosts=args.router_host or ["localhost", "127.0.0.1"],
        listen=args.listen or ["tls/0.0.0.0:7447"],
        connect=args.connect or [],
        days=args.days,
    )
    d = pki.directory
    print(f"triplebus certs: CA, router and {len(pki.identities)} identities in {d}")
    for name, kind in sorted(pki.identities.items()):
        print(f"  {name:12s} {kind:11s} {d / (name + '.pem')}  {pki.node_file(name)}")
    print(f"router: triplebus router --config {d / 'router.json5'}")
    print("keep ca-key.pem off the hosts; give each host only its identities' files")
    return 0


def _acl(args: argparse.Namespace) -> int:
    from triplebus.runtime.access import DEFAULT_PKI_DIR, markdown_table, router_config_text

    if args.markdown:
        sys.stdout.write(markdown_table())
        return 0
    sys.stdout.write(
        router_config_text(
            pki_dir=str(args.pki_dir or DEFAULT_PKI_DIR),
            listen=tuple(args.listen or ["tls/0.0.0.0:7447"]),
            identities=_identities(args),
            ns=args.ns,
        )
    )
    return 0


def _identity_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--operator",
        action="append",
        metavar="NAME",
        help="an operator identity (repeatable; default: one named 'operator')",
    )
    p.add_argument(
        "--identity",
        action="append",
        metavar="NAME=KIND",
        help="another identity of a kind, e.g. solver-gpu=solver (repeatable)",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="the router's listen endpoint (repeatable; default tls/0.0.0.0:7447)",
    )


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "certs",
        help="make a CA, the router's certificate and one certificate per identity",
        description="Make (or complete) a deployment's PKI in DIR with openssl: a CA, the "
        "router's certificate, a client certificate, key and password per identity (one per "
        "role and operator), users.txt for the router, a NodeConfig file per identity and "
        "router.json5, the secure router config generated from the access table. An "
        "existing CA and identities are kept.",
    )
    p.add_argument("dir", type=Path, help="where to write (created if missing)")
    _identity_args(p)
    p.add_argument(
        "--router-host",
        action="append",
        metavar="NAME|ADDR",
        help="a DNS name or address clients dial the router by (repeatable; default "
        "localhost and 127.0.0.1): the router certificate's names",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="the endpoint the identities' node files dial (default tls/<first host>:7447)",
    )
    p.add_argument("--days", type=int, default=365, help="validity of new certificates")
    p.set_defaults(func=_certs)

    p = sub.add_parser(
        "acl",
        help="print the secure router config (or the access table) generated from the table",
        description="Print the secure router config generated from the access table in "
        "triplebus.runtime.access (what deploy/configs/router-secure.json5 holds), or the "
        "table itself as Markdown.",
    )
    _identity_args(p)
    p.add_argument("--pki-dir", default="", help="where the certificates are (default /etc/...)")
    p.add_argument("--ns", default="*", help="the namespace the rules hold for (default: all)")
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    p.set_defaults(func=_acl)
