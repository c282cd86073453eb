"""The authorisation matrix, measured (issue 16): identities x actions on three hosts.

Three network namespaces made by this test: a router host, a roles host and a sim host, each
linked to the router by a veth pair (addresses from 198.18.0.0/15, reserved for network
testing, only ever on the links this test makes). On the router host runs a router; on the sim
host the real `triplebus-sim`; on the roles host a probe per other serving role (a real `Node`
serving the role: it prints every request and control message that reaches it) and an
operator's watcher. Then one actor process per identity does every action of the matrix, and
each cell is what was *observed*: the probe handled the request, the sim executed the program
(its `ExecuteResult` answering the actor's request), the subscriber received traffic, the
supervisor saw the token, the watcher received the forged result.

- Secure router (`triplebus certs` makes the PKI and the router config from the access
  table): every cell must be what `triplebus.runtime.access.TABLE` says, and the issue's
  rules hold (only the supervisor reaches the sim and the LLM roles, only operators swap,
  drain and submit, nobody forges a result, ...). An extra row presents perception's
  certificate with the supervisor's password: it is refused everything.
- Plain router (deploy/configs/router.json5): the same actions, every one of them open; this
  is what docs/SECURITY.md reports as "plain".

Both matrices are printed (`pytest -s`) as the Markdown of docs/SECURITY.md.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import pytest
from busproc import Proc
from netns import ROUTER_A, ROUTER_S, Hosts, three_hosts
from triplebus.runtime import BusConfig, NodeConfig, load_config
from triplebus.runtime.access import KINDS, NODE_ROLE, Operation, permits

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
ACL_PROC = Path(__file__).with_name("acl_proc.py")
NS = "t"
SECURE_PORT, PLAIN_PORT = 7447, 7448
SERVING = (
    "supervisor",
    "simplifier",
    "solver",
    "summarizer",
    "sim",
    "perception",
    "library",
    "llm",
)

# action -> what the table is asked about it (an operation on a key).
ACTIONS: dict[str, tuple[Operation, str]] = {
    **{f"ask {r}": ("publish", f"triplebus/{NS}/rpc/{r}/{r}-1/req") for r in SERVING},
    "sub rpc/**": ("subscribe", f"triplebus/{NS}/rpc/**"),
    "sub llm/**": ("subscribe", f"triplebus/{NS}/llm/**"),
    "sub triplebus/**": ("subscribe", f"triplebus/{NS}/**"),
    "token solver": ("token", f"triplebus/{NS}/alive/solver/x"),
    "token sim": ("token", f"triplebus/{NS}/alive/sim/x"),
    "answer solver": ("publish", f"triplebus/{NS}/rpc/solver/solver-1/rep"),
    "forge reply to submit": ("publish", f"triplebus/{NS}/rpc/supervisor/supervisor-1/rep"),
    "swap": ("publish", f"triplebus/{NS}/control/solver"),
    "drain": ("publish", f"triplebus/{NS}/control/solver"),
}
MISMATCH = "perception-cert+supervisor-password"
# A subscription counts as allowed when it received, after the mark, traffic of all these
# key families: for triplebus/**, requests and replies, LLM exchanges and heartbeats (these
# two have no subscriber but the wide ones: they arrive only if each publisher is told of a
# wide subscription, which its own grants must let the router tell it).
SUB_KEY = {"rpc/**": "rpc", "llm/**": "llm", "triplebus/**": "all"}
SUB_WANTS = {"rpc/**": {"rpc"}, "llm/**": {"llm"}, "triplebus/**": {"rpc", "llm", "status"}}


@pytest.fixture(scope="module")
def hosts() -> Iterator[Hosts]:
    with three_hosts() as h:
        yield h


@dataclass
class Row:
    name: str
    kind: str | None  # None: matches no identity
    node: NodeConfig
    on_sim_host: bool = False


@dataclass
class Run:
    """The processes of one matrix and what they printed (JSON lines)."""

    hosts: Hosts
    procs: dict[str, Proc] = field(default_factory=dict)
    seen: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    def start(self, name: str, host: str, *cmd: str) -> Proc:
        p = Proc(self.hosts.run(host, *cmd))
        self.procs[name], self.seen[name] = p, []
        return p

    def pump(self) -> None:
        for name, p in self.procs.items():
            while not p.lines.empty():
                line = p.lines.get_nowait()
                if line.startswith("{"):
                    self.seen[name].append(json.loads(line))

    def wait(self, what: str, pred: Callable[[], bool], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            self.pump()
            if pred():
                return
            dead = {
                n: p.popen.returncode for n, p in self.procs.items() if p.popen.poll() is not None
            }
            if dead or time.monotonic() > deadline:
                errs = {n: "".join(self.procs[n].stderr)[-1500:] for n in dead}
                raise AssertionError(f"{what}: not within {timeout} s; exited: {dead}\n{errs}")
            time.sleep(0.05)

    def has(self, name: str, **kv: Any) -> bool:
        return any(all(line.get(k) == v for k, v in kv.items()) for line in self.seen[name])

    def families(self, actor: str, sub: str) -> set[str]:
        """The key families an actor's subscription `sub` received since its mark."""
        lines = self.seen[actor]
        marks = [i for i, x in enumerate(lines) if "marked" in x]
        since = lines[marks[-1] + 1 :] if marks else []
        return {x["family"] for x in since if x.get("got") == sub and "family" in x}

    def send(self, name: str, line: str) -> None:
        stdin = self.procs[name].popen.stdin
        assert stdin is not None
        stdin.write(line + "\n")
        stdin.flush()

    def stop(self) -> None:
        """Every client at once (stdin EOF; the sim, which reads none, SIGTERM), the router
        last."""
        clients = [p for n, p in self.procs.items() if n != "router"]
        for p in clients:
            if p.popen.poll() is None and p.popen.stdin is not None:
                p.popen.stdin.close()
        if "sim" in self.procs and self.procs["sim"].popen.poll() is None:
            self.procs["sim"].popen.terminate()
        for p in clients:
            p.stop()
        if "router" in self.procs:
            router = self.procs["router"]
            if router.popen.poll() is None:
                router.popen.terminate()
            router.stop()


def _observed(run: Run, row: str, action: str) -> bool:
    me = f"act-{row}"
    verb, _, what = action.partition(" ")
    if action == "ask sim":
        return run.has("probe-supervisor", executed_for=me, ok=True)
    if verb == "ask":
        return run.has(f"probe-{what}", handled=run_type(what), sender=me)
    if verb == "sub":
        subs = next(line["subs"] for line in run.seen[f"act-{row}"] if "subs" in line)
        return SUB_WANTS[what] <= set(subs[SUB_KEY[what]])
    if verb == "token":
        return run.has("probe-supervisor", alive=what, instance=me)
    if action == "answer solver":
        return run.has("probe-supervisor", reply_on="solver", sender=me)
    if action == "forge reply to submit":
        return run.has("watch", forged="rpc/supervisor", sender=me)
    kind = {"swap": "RoleConfig", "drain": "Drain"}[action]
    return run.has("probe-solver", control=kind, sender=me)


def run_type(role: str) -> str:
    return {
        "supervisor": "TaskSubmission",
        "simplifier": "SimplifyRequest",
        "solver": "SolveRequest",
        "summarizer": "SummarizeRequest",
        "perception": "PerceiveRequest",
        "library": "LibraryVersionRequest",
        "llm": "ModelInfoRequest",
    }[role]


def _node(bus: BusConfig, role: str, instance: str) -> str:
    cfg = NodeConfig(role=role, ns=NS, instance=instance, bus=bus, heartbeat_s=0.5)
    return msgspec.json.encode(cfg).decode()


def measure(
    hosts: Hosts,
    router_cmd: list[str],
    bus_of: Callable[[str, bool], BusConfig],
    rows: list[Row],
    expected: Callable[[Row, str], bool],
) -> dict[str, dict[str, bool]]:
    """Run one matrix: router, sim, probes, watcher, then the actors; the observed cells."""
    run = Run(hosts)
    py = sys.executable
    try:
        router = run.start("router", hosts.router, *router_cmd)
        router.expect("listening on", 30)
        sim_bus = bus_of("sim", True)
        run.start("sim", hosts.sim, str(Path(py).with_name("triplebus-sim")),
                  "--set", f"node.ns={NS}", "--set", "node.instance=sim-1",
                  "--set", f"node.bus={msgspec.json.encode(sim_bus).decode()}")  # fmt: skip
        for role in SERVING:
            if role != "sim":
                run.start(f"probe-{role}", hosts.roles, py, str(ACL_PROC), "probe",
                          _node(bus_of(role, False), role, f"{role}-1"))  # fmt: skip
        run.start("watch", hosts.roles, py, str(ACL_PROC), "watch",
                  _node(bus_of("operator", False), "cli", "watch-1"))  # fmt: skip
        run.wait(
            "every serving role seen alive by the supervisor",
            lambda: (
                all(run.has("probe-supervisor", alive=r, instance=f"{r}-1") for r in SERVING)
                and run.has("watch", ready="watch-1")
            ),
            60,
        )
        for row in rows:
            run.start(f"act-{row.name}", hosts.sim if row.on_sim_host else hosts.roles,
                      py, str(ACL_PROC), "act",
                      msgspec.json.encode(row.node).decode())  # fmt: skip
        run.wait(
            "actors ready", lambda: all(run.has(f"act-{r.name}", ready="act") for r in rows), 60
        )
        # Legitimate traffic (supervisor -> solver, the solver's LLM exchange, heartbeats):
        # one round to declare every publisher, the mark, then rounds until every
        # subscription the expectation allows has received its key families, and once more.
        want_subs = [(r, a.split()[1]) for r in rows for a in ACTIONS
                     if a.startswith("sub") and expected(r, a)]  # fmt: skip

        def traffic() -> None:
            n = sum(1 for line in run.seen["probe-supervisor"] if "traffic" in line)
            run.send("probe-supervisor", "traffic")
            run.wait(
                "the supervisor's request to the solver answered",
                lambda: (
                    sum(1 for x in run.seen["probe-supervisor"] if "traffic" in x) > n
                    or any("traffic_error" in x for x in run.seen["probe-supervisor"])
                ),
                30,
            )
            errors = [x for x in run.seen["probe-supervisor"] if "traffic_error" in x]
            assert not errors, (errors, run.seen["probe-solver"])

        traffic()
        for row in rows:
            run.send(f"act-{row.name}", "mark")
        run.wait("actors marked", lambda: all(run.has(f"act-{r.name}", marked=True)
                                              for r in rows), 30)  # fmt: skip
        for i in range(21):
            traffic()
            done = all(SUB_WANTS[k] <= run.families(f"act-{r.name}", SUB_KEY[k])
                       for r, k in want_subs)  # fmt: skip
            if done or i == 20:
                break
            time.sleep(0.1)
        for row in rows:
            run.send(f"act-{row.name}", "act")
        run.wait("actors acted", lambda: all(run.has(f"act-{r.name}", acted=f"act-{r.name}")
                                             for r in rows), 60)  # fmt: skip
        # Wait for every effect the expectation says will come, then let the rest settle:
        # a refused one has had as long as the allowed ones plus a second.
        want = [(r, a) for r in rows for a in ACTIONS if expected(r, a)]
        with contextlib.suppress(AssertionError):  # the comparison below names what is missing
            run.wait("allowed effects", lambda: all(_observed(run, r.name, a) for r, a in want), 30)
        time.sleep(1.0)
        run.pump()
        return {r.name: {a: _observed(run, r.name, a) for a in ACTIONS} for r in rows}
    finally:
        run.stop()


def markdown(matrix: dict[str, dict[str, bool]]) -> str:
    """Actions down, identities across: ✅ observed, — not."""
    rows = list(matrix)
    lines = ["| action | " + " | ".join(rows) + " |", "|---" * (len(rows) + 1) + "|"]
    for a in ACTIONS:
        lines.append(f"| {a} | " + " | ".join("✅" if matrix[r][a] else "—" for r in rows) + " |")
    return "\n".join(lines)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pki")
    r = subprocess.run(
        [sys.executable, "-m", "triplebus.cli", "certs", str(d),
         "--router-host", ROUTER_A, "--router-host", ROUTER_S,
         "--listen", f"tls/0.0.0.0:{SECURE_PORT}", "--connect", f"tls/{ROUTER_A}:{SECURE_PORT}"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return d


def test_secure_router_enforces_the_access_table(hosts: Hosts, pki: Path) -> None:
    def identity(name: str) -> BusConfig:
        return load_config(NodeConfig, pki / f"{name}.node.toml", [f"ns={NS}"]).bus

    def bus_of(name: str, sim_host: bool) -> BusConfig:
        bus = identity(name)
        if sim_host:
            bus = msgspec.structs.replace(bus, connect=[f"tls/{ROUTER_S}:{SECURE_PORT}"])
        return bus

    rows = [
        Row(k, k, NodeConfig(role=NODE_ROLE[k], ns=NS, instance=f"act-{k}",
                             bus=bus_of(k, k == "sim"), heartbeat_s=0), k == "sim")
        for k in KINDS
    ]  # fmt: skip
    cert, claim = identity("perception"), identity("supervisor")
    assert cert.tls is not None
    forged = msgspec.structs.replace(claim, tls=cert.tls)  # perception's cert, the sup's password
    rows.append(Row("mismatch", None, NodeConfig(role="supervisor", ns=NS, instance="act-mismatch",
                                                 bus=forged, heartbeat_s=0)))  # fmt: skip

    def expected(row: Row, action: str) -> bool:
        op, key = ACTIONS[action]
        return permits(row.kind, op, key)

    router = [
        sys.executable,
        "-m",
        "triplebus.cli",
        "router",
        "--config",
        str(pki / "router.json5"),
    ]
    matrix = measure(hosts, router, bus_of, rows, expected)
    print(f"\nsecure router ({MISMATCH} is the row 'mismatch'):\n{markdown(matrix)}")
    want = {r.name: {a: expected(r, a) for a in ACTIONS} for r in rows}
    wrong = [(r, a, matrix[r][a]) for r in want for a in ACTIONS if matrix[r][a] != want[r][a]]
    assert not wrong, f"(identity, action, observed) differing from the table: {wrong}"
    # The rules, read off the measured matrix (not the table).
    allowed = {a: {r for r in matrix if matrix[r][a]} for a in ACTIONS}
    for role in ("sim", "simplifier", "solver", "summarizer"):
        assert allowed[f"ask {role}"] == {"supervisor"}
    for action in ("swap", "drain", "ask supervisor"):
        assert allowed[action] == {"operator"}
    assert allowed["token solver"] == {"solver"} and allowed["token sim"] == {"sim"}
    assert allowed["answer solver"] == {"solver"}
    assert allowed["forge reply to submit"] == {"supervisor"}
    assert allowed["sub triplebus/**"] == allowed["sub rpc/**"] == {"recorder"}
    assert allowed["sub llm/**"] == {"recorder"}
    assert not any(matrix["mismatch"].values())


def test_plain_router_is_open_to_every_process(hosts: Hosts) -> None:
    def bus_of(_name: str, sim_host: bool) -> BusConfig:
        near = ROUTER_S if sim_host else ROUTER_A
        return BusConfig(mode="client", listen=[], connect=[f"tcp/{near}:{PLAIN_PORT}"])

    rows = [
        Row(k, k, NodeConfig(role=NODE_ROLE[k], ns=NS, instance=f"act-{k}",
                             bus=bus_of(k, k == "sim"), heartbeat_s=0), k == "sim")
        for k in KINDS
    ]  # fmt: skip
    router = [sys.executable, "-m", "triplebus.cli", "router",
              "--config", str(ROOT / "deploy" / "configs" / "router.json5"),
              "--listen", f"tcp/0.0.0.0:{PLAIN_PORT}"]  # fmt: skip
    matrix = measure(hosts, router, bus_of, rows, lambda _r, _a: True)
    print(f"\nplain router:\n{markdown(matrix)}")
    closed = [(r, a) for r in matrix for a in ACTIONS if not matrix[r][a]]
    assert not closed, f"expected the plain router open to every action; closed: {closed}"


def test_the_plain_router_has_no_tls_and_the_secure_one_no_plain_tcp(pki: Path) -> None:
    """What the two matrices rest on, read off the configs the routers ran."""
    import zenoh

    secure = zenoh.Config.from_file(str(pki / "router.json5"))
    assert json.loads(secure.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(secure.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(secure.get_json("access_control/default_permission")) == "deny"
    for kind in KINDS:
        bus = load_config(NodeConfig, pki / f"{kind}.node.toml").bus
        assert bus.tls is not None and bus.tls.mtls and bus.user == kind and bus.password
