"""`triplebus router` and `triplebus peers`: the bus itself."""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from triplebus.runtime import ConfigError, Node, stop_on_signals
from triplebus.runtime.cliopts import add_bus_options, bus_node_config

__all__ = ["register", "register_bench", "run_router"]

_DEFAULT_ROUTER_CONF = Path(__file__).resolve().parents[3] / "configs" / "router.json5"


def _configured_endpoints(conf: Any) -> list[str]:
    try:
        value = json.loads(conf.get_json("listen/endpoints"))
    except Exception:  # a missing key raises zenoh's own error type, bad JSON ValueError
        return []
    # Either a list, or per-mode lists: {"router": [...], "peer": [...]}.
    if isinstance(value, dict):
        value = value.get("router", [])
    return [str(v) for v in value] if isinstance(value, list) else []


def run_router(
    config: Path | None,
    listen: list[str],
    ready: threading.Event | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Run a Zenoh router (zenoh-python in router mode) until SIGINT/SIGTERM or `stop`.

    The same JSON5 file works with a stock `zenohd -c FILE`.
    """
    import zenoh

    try:
        conf = zenoh.Config.from_file(str(config)) if config else zenoh.Config()
        conf.insert_json5("mode", '"router"')
        if not config:
            conf.insert_json5("scouting/multicast/enabled", "false")
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
    except (zenoh.ZError, OSError) as exc:
        raise ConfigError(f"router config {config}: {exc}") from exc
    stop = stop or stop_on_signals()
    with zenoh.open(conf) as session:
        # Where this zenoh-python reports its locators, show them (they resolve port 0);
        # otherwise, or when it reports none, the configured endpoints.
        locators = (
            [str(loc) for loc in session.info.locators()]
            if hasattr(session.info, "locators")
            else []
        ) or _configured_endpoints(conf)
        print(f"triplebus router {session.zid()} listening on {', '.join(locators)}", flush=True)
        if ready is not None:
            ready.set()
        stop.wait()
    return 0


def _router(args: argparse.Namespace) -> int:
    conf = args.config
    if conf is None and not args.listen and _DEFAULT_ROUTER_CONF.is_file():
        conf = _DEFAULT_ROUTER_CONF
    return run_router(conf, args.listen)


def client_node(args: argparse.Namespace) -> Node:
    """The node a one-shot CLI command joins the bus with (options from `add_bus_options`)."""
    return Node(bus_node_config(args))


def _peers(args: argparse.Namespace) -> int:
    with client_node(args) as node:
        found: dict[str, set[str]] = {}
        first = threading.Event()

        def on_peer(role: str, instance: str, alive: bool) -> None:
            insts = found.setdefault(role, set())
            (insts.add if alive else insts.discard)(instance)
            first.set()

        # Liveliness history arrives shortly after the session opens: wait (bounded) for the
        # first node, then briefly for the rest of the history.
        node.on_peer(on_peer)
        if first.wait(args.wait):
            time.sleep(0.3)
        listed = {r: sorted(i) for r, i in sorted(found.items()) if i and r != "cli"}
        sees = _links(node, node.ns, found, args.wait) if args.links else {}
        models = _models(node, listed.get("llm", []), args.wait)
        others = sum(len(i) for i in found.values()) - 1
        if args.json:
            out: dict[str, Any] = (
                {"nodes": listed, "sees": sees, "others": others} if args.links else listed
            )
            if models and args.links:
                out["models"] = models
            elif models:
                out = {**listed, "models": models}
            print(json.dumps(out))
        else:
            for role, insts in listed.items():
                shown = [i if i not in sees else f"{i} (sees {sees[i]}/{others})" for i in insts]
                if role == "llm":
                    pairs = zip(shown, insts, strict=True)
                    shown = [f"{s} ({_model_line(models.get(i))})" for s, i in pairs]
                print(f"{role:12s} {' '.join(shown)}")
            if not listed:
                print("no triplebus nodes seen", file=sys.stderr)
            partial = sorted(i for i, n in sees.items() if n < others)
            if partial:
                print(
                    f"not linked to every node: {', '.join(partial)} (among peers, traffic "
                    "between unlinked nodes does not flow; check listen endpoints and gossip)",
                    file=sys.stderr,
                )
    missing = {
        role: n - len(listed.get(role, [])) for role, n in _expected(args.expect or []).items()
    }
    missing = {r: k for r, k in missing.items() if k > 0}
    for role, k in sorted(missing.items()):
        print(f"expected {k} more live {role} instance(s)", file=sys.stderr)
    if missing:
        return PEERS_MISSING
    return 0 if listed else PEERS_NONE


PEERS_NONE = 1
"""`triplebus peers` saw no node at all (nothing runs, or the bus config is wrong)."""
PEERS_MISSING = 3
"""`triplebus peers --expect` saw fewer live instances of a role than expected."""


def _expected(specs: list[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for spec in specs:
        role, _, n = spec.partition("=")
        try:
            out[role] = int(n) if n else 1
        except ValueError:
            raise ConfigError(f"--expect {spec!r}: expected ROLE or ROLE=N") from None
    return out


def _models(node: Node, instances: list[str], wait: float) -> dict[str, dict[str, Any]]:
    """What each model service serves and where, asked over the bus (bounded)."""
    from triplebus.runtime import TriplebusError
    from triplebus.schemas import ModelInfo, ModelInfoRequest

    out: dict[str, dict[str, Any]] = {}
    for inst in instances:
        try:
            info = node.request(
                "llm", ModelInfoRequest(header=node.header()), timeout=wait, instance=inst
            )
        except TriplebusError as exc:
            out[inst] = {"error": str(exc)}
            continue
        if isinstance(info, ModelInfo):
            out[inst] = {"model": info.model, "base_url": info.base_url, "engine": info.engine}
    return out


def _model_line(m: dict[str, Any] | None) -> str:
    if not m:
        return "model unknown"
    if "error" in m:
        return f"no model info: {m['error']}"
    return f"model {m['model']} at {m['base_url']}"


def _links(node: Node, ns: str, found: dict[str, set[str]], wait: float) -> dict[str, int]:
    """Each node's own count of the nodes it sees, from one heartbeat of each (bounded)."""
    from triplebus.schemas import Status, topics

    sees: dict[str, int] = {}
    want = {i for insts in found.values() for i in insts}

    def on_status(msg: Status) -> None:
        sees[msg.instance] = msg.seen

    for role in found:
        node.subscribe(topics.status_pattern(ns, role), on_status)
    deadline = time.monotonic() + wait + 1.5  # heartbeats come every second by default
    while not want <= set(sees) and time.monotonic() < deadline:
        time.sleep(0.05)
    return dict(sorted(sees.items()))


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "router",
        help="run a Zenoh router (zenoh-python in router mode)",
        description="Run a Zenoh router from a JSON5 config "
        "(default deploy/configs/router.json5). A stock `zenohd -c FILE` works the same.",
    )
    p.add_argument("--config", type=Path, default=None, help="JSON5 router config")
    p.add_argument(
        "--listen",
        nargs="+",
        default=[],
        metavar="ENDPOINT",
        help="override listen endpoints, e.g. tcp/127.0.0.1:7447",
    )
    p.set_defaults(func=_router)

    p = sub.add_parser(
        "peers",
        help="list the live nodes of a deployment (a health check with --expect)",
        description="List live triplebus nodes (from liveliness tokens). Exit status: 0 when "
        "it saw nodes (and every --expect holds), 1 when it saw none, 2 when the bus could "
        "not be joined (a bad bus config, refused credentials), 3 when an --expect failed.",
    )
    add_bus_options(p)
    p.add_argument(
        "--expect",
        action="append",
        metavar="ROLE[=N]",
        help="fail (exit 3) unless at least N (default 1) instances of ROLE are live; repeatable",
    )
    p.add_argument("--wait", type=float, default=2.0, help="seconds to wait for the first node")
    p.add_argument(
        "--links",
        action="store_true",
        help="also show how many other nodes each one sees (from its heartbeat): among "
        "peers, a node that does not see everyone neither sends to nor hears from the rest",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_peers)


def register_bench(bench_sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = bench_sub.add_parser(
        "bus",
        help="raw zenoh-python vs the typed runtime: latency and throughput",
        description="Cross-process round-trip latency (p50/p99) and one-way "
        "throughput of raw zenoh-python against the typed runtime, "
        "for 256 B and 4 KiB payloads.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures")
    p.add_argument("--seconds", type=float, default=1.0, help="duration of each throughput burst")
    p.add_argument("--pings", type=int, default=3000, help="round trips per latency run")
    p.add_argument(
        "--rounds",
        type=int,
        default=5,
        help="throughput bursts per kind and size, interleaved; the median is reported",
    )

    p.add_argument(
        "--secure",
        action="store_true",
        help="instead: request/reply round trips through the secure router (TLS, client "
        "certificates, the ACL) against the plain one",
    )

    def run(args: argparse.Namespace) -> int:
        if args.secure:
            from triplebus.cli._bench_faults import run_secure

            return run_secure(args.pings, args.json)
        from triplebus.cli._bench_bus import run_bench

        return run_bench(args.seconds, args.pings, args.json, args.rounds)

    p.set_defaults(func=run)

    p = bench_sub.add_parser(
        "failover",
        help="time to detect a dead instance and reroute its request",
        description="Kill (SIGKILL) the instance holding a request, ROUNDS times: how long "
        "until the requester notices and until the other instance has answered.",
    )
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures")

    def run_failover(args: argparse.Namespace) -> int:
        from triplebus.cli._bench_faults import run_failover

        return run_failover(args.rounds, args.json)

    p.set_defaults(func=run_failover)
