"""Who may do what on the bus: one table of roles and key expressions, and everything made from it.

`TABLE` is the single source of truth. From it come the secure router's access control
(`acl`), the whole secure router config (`router_config`, `router_config_text`; the shipped
`deploy/configs/router-secure.json5` is its output for the default paths, which a test checks),
the table in docs/SECURITY.md (`markdown_table`) and the expectations of the authorisation
matrix test (`permits`).

Identity: every process presents a client certificate signed by the deployment's CA (mTLS)
*and* a user/password. Zenoh matches an ACL subject on all the properties it lists, so each
identity is a subject of its own with `cert_common_names = [name]` and `usernames = [name]`:
a certificate is accepted only with its own user's password (another user's password matches
no subject, and a connection that matches none is denied everything). What an identity may do
follows from its kind (`supervisor`, ..., `operator`); several identities may share a kind
(one certificate per operator).

Key expressions in the table are relative to `triplebus/<ns>/`; the generated rules hold for
every namespace (`triplebus/*/...`) unless a namespace is given. Every process, whatever its
kind, may also hold its own role's liveliness token, publish its own role's status and
events, and watch liveliness (`common`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any, Final, Literal, NamedTuple

__all__ = [
    "DEFAULT_PKI_DIR",
    "KINDS",
    "NODE_ROLE",
    "TABLE",
    "Grants",
    "Operation",
    "acl",
    "common",
    "default_identities",
    "grants",
    "markdown_table",
    "matching",
    "permits",
    "router_config",
    "router_config_text",
]

Operation = Literal["publish", "subscribe", "token"]


class Grants(NamedTuple):
    """What one kind of identity may do, as key expressions under `triplebus/<ns>/`.

    `publish`: put on these keys. `subscribe`: declare subscribers included in these, and be
    sent what is published on them. `token`: hold liveliness tokens on these keys.
    """

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    token: tuple[str, ...] = ()


# The table. A request to role R goes on rpc/R/<instance>/req and its reply on
# rpc/R/<instance>/rep: who may publish the first may send R requests, who may publish the
# second may answer them; who may subscribe to the first receives R's requests (only R).
TABLE: Final[Mapping[str, Grants]] = {
    "supervisor": Grants(
        publish=(
            "rpc/supervisor/*/rep",
            "skill/verdict",
            "rpc/sim/*/req",
            "rpc/perception/*/req",
            "rpc/simplifier/*/req",
            "rpc/solver/*/req",
            "rpc/summarizer/*/req",
            "rpc/library/*/req",
        ),
        subscribe=(
            "rpc/supervisor/*/req",
            "rpc/sim/*/rep",
            "rpc/perception/*/rep",
            "rpc/simplifier/*/rep",
            "rpc/solver/*/rep",
            "rpc/summarizer/*/rep",
            "rpc/library/*/rep",
        ),
    ),
    "simplifier": Grants(
        publish=(
            "rpc/simplifier/*/rep",
            "llm/simplifier/*",
            "control/simplifier/*/ack",
            "rpc/llm/*/req",
        ),
        subscribe=("rpc/simplifier/*/req", "control/simplifier", "rpc/llm/*/rep"),
    ),
    "solver": Grants(
        publish=("rpc/solver/*/rep", "llm/solver/*", "control/solver/*/ack", "rpc/llm/*/req"),
        subscribe=("rpc/solver/*/req", "control/solver", "rpc/llm/*/rep"),
    ),
    "summarizer": Grants(
        publish=(
            "rpc/summarizer/*/rep",
            "llm/summarizer/*",
            "control/summarizer/*/ack",
            "rpc/llm/*/req",
        ),
        subscribe=("rpc/summarizer/*/req", "control/summarizer", "rpc/llm/*/rep"),
    ),
    "sim": Grants(publish=("rpc/sim/*/rep",), subscribe=("rpc/sim/*/req",)),
    "perception": Grants(publish=("rpc/perception/*/rep",), subscribe=("rpc/perception/*/req",)),
    "library": Grants(
        publish=("rpc/library/*/rep", "library/update"), subscribe=("rpc/library/*/req",)
    ),
    "llm": Grants(publish=("rpc/llm/*/rep",), subscribe=("rpc/llm/*/req",)),
    # Reads everything, writes nothing but what every process writes about itself.
    "recorder": Grants(subscribe=("**",)),
    # A person's CLI: `submit` (a request to the supervisor), `swap` and `drain` (control
    # messages to an LLM role), `peers` (liveliness, heartbeats, model services), the library
    # version `bench` reports; it reads results, verdicts, acknowledgements, status and events,
    # not prompts, programs or other processes' requests.
    "operator": Grants(
        publish=(
            "rpc/supervisor/*/req",
            "rpc/library/*/req",
            "rpc/llm/*/req",
            "control/simplifier",
            "control/solver",
            "control/summarizer",
        ),
        subscribe=(
            "rpc/supervisor/*/rep",
            "rpc/library/*/rep",
            "rpc/llm/*/rep",
            "control/*/*/ack",
            "skill/verdict",
            "library/update",
            "status/**",
            "event/**",
        ),
    ),
}

KINDS: Final = tuple(TABLE)

NODE_ROLE: Final[Mapping[str, str]] = {k: ("cli" if k == "operator" else k) for k in TABLE}
"""The `node.role` a process of each kind runs as (an operator's CLI runs as `cli`)."""


def common(role: str) -> Grants:
    """What every process of node role `role` may do about itself, whatever its kind."""
    return Grants(
        publish=(f"status/{role}/*", f"event/{role}/*"),
        token=(f"alive/{role}/*",),
    )


# Every process watches liveliness (its table of live peers): a liveliness subscriber with
# history, liveliness queries, and the tokens they are answered with.
_LIVELINESS = "alive/*/*"

DEFAULT_PKI_DIR: Final = "/etc/triplebus/tls"


def grants(kind: str) -> Grants:
    """The table's grants of `kind` together with the common ones of its node role."""
    try:
        own = TABLE[kind]
    except KeyError:
        raise ValueError(f"unknown identity kind {kind!r}; kinds: {', '.join(KINDS)}") from None
    common_ = common(NODE_ROLE[kind])
    return Grants(
        publish=(*own.publish, *common_.publish),
        subscribe=own.subscribe,
        token=(*own.token, *common_.token),
    )


def default_identities(operators: Iterable[str] = ("operator",)) -> dict[str, str]:
    """One identity per kind, named as the kind, and the given operators: name -> kind."""
    out = {k: k for k in KINDS if k != "operator"}
    for name in operators:
        out[name] = "operator"
    return out


def matching(kind: str) -> tuple[str, ...]:
    """The subscriptions `kind` may be told of: its own publish keys, and every key some kind
    may subscribe to that intersects one of them (the recorder's `**`, the supervisor's
    `llm/**`, an operator's `status/**`, ...).

    Zenoh lets a declaration through only when an allowed key expression *includes* it, and a
    client publisher that has been told of no matching subscriber drops its puts: so a kind
    that publishes heartbeats must be allowed to hear of `**`, or the recorder records none.
    Telling a process that a subscription exists shows it a key expression, never a message.
    """
    import zenoh

    own = grants(kind).publish
    mine = [zenoh.KeyExpr(_full("*", rel)) for rel in own]
    out = list(own)
    for other in KINDS:
        for rel in TABLE[other].subscribe:
            ke = zenoh.KeyExpr(_full("*", rel))
            if rel not in out and any(ke.intersects(m) for m in mine):
                out.append(rel)
    # Without the keys another one includes (with the recorder's `**`, that is all of them).
    full = {rel: zenoh.KeyExpr(_full("*", rel)) for rel in out}
    return tuple(
        rel for rel in out if not any(o != rel and full[o].includes(full[rel]) for o in out)
    )


def _full(ns: str, rel: str) -> str:
    return f"triplebus/{ns}/{rel}"


def permits(kind: str | None, op: Operation, key: str) -> bool:
    """Whether the table lets `kind` do `op` on the full key expression `key`.

    A key is permitted when one of the kind's key expressions includes it (a subscription to
    `triplebus/x/**` is not permitted by `triplebus/*/llm/**`, as Zenoh's ACL decides: a
    declaration must be included in an allowed key expression). `kind=None` (no matching
    identity) is permitted nothing.
    """
    if kind is None:
        return False
    import zenoh

    g = grants(kind)
    mine = {"publish": g.publish, "subscribe": g.subscribe, "token": g.token}[op]
    target = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(_full("*", rel)).includes(target) for rel in mine)


def _rule(rid: str, messages: list[str], flow: str, keys: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(keys),
    }


def acl(identities: Mapping[str, str] | None = None, ns: str = "*") -> dict[str, Any]:
    """The router's `access_control` section: default deny, the table's grants per kind, one
    subject per identity binding its certificate's common name to its username.

    Args:
        identities: name -> kind (default: `default_identities()`).
        ns: the namespace the rules hold for (default: every namespace).
    """
    identities = dict(default_identities() if identities is None else identities)
    for name, kind in identities.items():
        if kind not in TABLE:
            raise ValueError(f"identity {name!r}: unknown kind {kind!r}; kinds: {KINDS}")
    rules: list[dict[str, Any]] = [
        _rule(
            "liveliness-watch",
            ["declare_liveliness_subscriber", "liveliness_query"],
            "ingress",
            [_full(ns, _LIVELINESS)],
        ),
        _rule("liveliness-seen", ["liveliness_token"], "egress", [_full(ns, _LIVELINESS)]),
    ]
    policies: list[dict[str, Any]] = []
    for kind in KINDS:
        members = sorted(n for n, k in identities.items() if k == kind)
        if not members:
            continue
        g = grants(kind)
        ids = ["liveliness-watch", "liveliness-seen"]
        for suffix, messages, flow, keys in (
            ("publish", ["put"], "ingress", g.publish),
            # A client publisher is told which subscribers match its keys, and sends nothing
            # once told there are none: without this, only its first few puts would pass.
            ("matching", ["declare_subscriber"], "egress", matching(kind)),
            ("subscribe", ["declare_subscriber"], "ingress", g.subscribe),
            ("receive", ["put"], "egress", g.subscribe),
            ("token", ["liveliness_token"], "ingress", g.token),
        ):
            if keys:
                rid = f"{kind}-{suffix}"
                rules.append(_rule(rid, messages, flow, (_full(ns, k) for k in keys)))
                ids.append(rid)
        policies.append({"id": kind, "rules": ids, "subjects": members})
    subjects = [
        {"id": name, "cert_common_names": [name], "usernames": [name]}
        for name in sorted(identities)
    ]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    pki_dir: str = DEFAULT_PKI_DIR,
    listen: Iterable[str] = ("tls/0.0.0.0:7447",),
    identities: Mapping[str, str] | None = None,
    ns: str = "*",
) -> dict[str, Any]:
    """The whole secure router config: TLS only, client certificates required (mTLS),
    user/password from `<pki_dir>/users.txt`, multicast scouting off, and `acl(...)`.

    The files are those `triplebus certs` writes into `pki_dir`.
    """
    d = pki_dir.rstrip("/")
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": f"{d}/ca.pem",
                    "listen_certificate": f"{d}/router.pem",
                    "listen_private_key": f"{d}/router-key.pem",
                    "enable_mtls": True,
                },
            },
            "auth": {"usrpwd": {"dictionary_file": f"{d}/users.txt"}},
        },
        "access_control": acl(identities, ns),
    }


_HEADER = """\
// GENERATED by `triplebus acl` from the table in triplebus.runtime.access: do not edit by
// hand (a test checks this file equals the generated output). Regenerate with
//     triplebus acl > deploy/configs/router-secure.json5
// or let `triplebus certs DIR` write one with DIR's paths and its identities.
// The Zenoh router of a deployment across machines: TLS only, client certificates required
// (mTLS), user/password, and an ACL (default deny) binding each certificate's common name to
// its username; what each identity may do is the table in docs/SECURITY.md.
// Clients connect in client mode with their certificate, key and password ([node.bus.tls]).
"""


def _dump(value: Any, indent: str = "") -> str:
    """JSON (hence JSON5) laid out for reading: objects one member a line, lists of plain
    values on one line while they fit in 100 columns, other lists one item a line."""
    inner = indent + "  "
    if isinstance(value, dict):
        members = [f"{inner}{json.dumps(k)}: {_dump(v, inner)}" for k, v in value.items()]
        return "{\n" + ",\n".join(members) + f"\n{indent}}}" if members else "{}"
    if isinstance(value, list):
        flat = json.dumps(value)
        if all(not isinstance(v, dict | list) for v in value) and len(inner) + len(flat) < 90:
            return flat
        return "[\n" + ",\n".join(inner + _dump(v, inner) for v in value) + f"\n{indent}]"
    return json.dumps(value)


def router_config_text(**kwargs: Any) -> str:
    """`router_config(**kwargs)` as the JSON5 text of a router config file (JSON is JSON5)."""
    return _HEADER + _dump(router_config(**kwargs)) + "\n"


def markdown_table() -> str:
    """The table as Markdown: one row per kind, what it may publish, subscribe to and hold,
    beyond what every process may do about itself (a line under the table)."""

    def cell(keys: tuple[str, ...]) -> str:
        return "<br>".join(f"`{k}`" for k in keys) or "—"

    lines = [
        "| kind (node role) | publish | subscribe (and receive) |",
        "|---|---|---|",
    ]
    for kind in KINDS:
        g, role = TABLE[kind], NODE_ROLE[kind]
        name = kind if role == kind else f"{kind} ({role})"
        lines.append(f"| {name} | {cell(g.publish)} | {cell(g.subscribe)} |")
    c = common("<role>")
    lines += [
        "",
        f"Every process also: publish {', '.join(f'`{k}`' for k in c.publish)}; hold the "
        f"liveliness token {', '.join(f'`{k}`' for k in c.token)} of its own node role; watch "
        f"liveliness (`{_LIVELINESS}`). Keys are under `triplebus/<ns>/`.",
    ]
    return "\n".join(lines) + "\n"
