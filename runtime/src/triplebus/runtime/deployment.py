"""Start and stop a set of triplebus processes, and hand them tasks (what `triplebus demo`,
`triplebus up`, `triplebus bench ldip` and the end-to-end tests share).

Every process is `python -c <call main> <package> --config FILE --set ...`: the same entry
point as its `triplebus-<name>` console script, so a deployment can move any of them to
another machine.
Two topologies. `peers` (the embedded default): the controlling process listens at `hub`,
everyone else connects there and meshes with the others. `recording-router`: the recorder is
a Zenoh router listening at `hub` and every other process, the controller included, is its
client; each message then travels once, to the router, and is recorded where it is routed,
instead of every publisher sending one more copy to a recorder peer (see the README's
recorder figures).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any, Literal

import msgspec
from triplebus.runtime import DEFAULT_HUB, BusConfig, ConfigError, Node, NodeConfig, load_config
from triplebus.runtime.errors import PeerLost, RemoteError
from triplebus.schemas import EpisodeResult, TaskSubmission

__all__ = [
    "MODULES",
    "Deployment",
    "DeploymentConfig",
    "HostSpec",
    "ProcSpec",
    "free_hub",
    "model_overrides",
    "submit",
]

log = logging.getLogger("triplebus.deploy")

MODULES: dict[str, str] = {
    "recorder": "triplebus.services.recorder",
    "sim": "triplebus.services.sim",
    "perception": "triplebus.services.perception",
    "library": "triplebus.services.library",
    # A model service before the roles, which may name it (`model.service`) instead of a URL.
    "llm": "triplebus.services.llm",
    "simplifier": "triplebus.agents.simplifier",
    "solver": "triplebus.agents.solver",
    "summarizer": "triplebus.agents.summarizer",
    "supervisor": "triplebus.agents.supervisor",
}
"""Role -> package whose `main(argv)` runs the role (its console script), in start order (the
recorder first sees everything)."""

# `python -m <package>` is not the service for every package (the sim's `__main__` is its
# CLI), so a process calls the package's `main`, exactly what its console script calls.
_LAUNCH = "import importlib, sys; sys.exit(importlib.import_module(sys.argv[1]).main(sys.argv[2:]))"


class ProcSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`count` instances of one role, with an optional config file and overrides.

    In a deployment across hosts, `host` says which host runs them and `identity` whose bus
    identity they join with (default: the role's, `<pki_dir>/<role>.node.toml`).
    """

    role: str
    count: int = 1
    config: str = ""
    set: list[str] = []
    host: str = ""
    identity: str = ""


class HostSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One host of a deployment across hosts: the router endpoint(s) it dials (each host may
    reach the router by another address)."""

    connect: list[str]


def _default_procs() -> list[ProcSpec]:
    # Not by default: perception (ground truth is the default) and a model service (it needs
    # a model file and the engine extra).
    return [
        ProcSpec(role=r, count=2 if r == "sim" else 1)
        for r in MODULES
        if r not in ("perception", "llm")
    ]


class DeploymentConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A whole deployment (`triplebus up CONFIG.toml`): on one machine, or across hosts.

    On one machine the processes meet at `hub` as peers (or, with the recording-router
    topology, at the recorder). With `hosts`, the file describes a deployment across
    machines: every process names its `host`, joins as a client of the secure router with its
    identity from `pki_dir` (what `triplebus certs` made), and `triplebus up CONFIG --host
    NAME` starts one host's part. `run_dir` and `pki_dir` must then be absolute paths, so a
    service manager starts it the same from any working directory.
    """

    ns: str = "default"
    hub: str = DEFAULT_HUB
    run_dir: str = "runs/up"
    processes: list[ProcSpec] = msgspec.field(default_factory=_default_procs)
    ready_timeout_s: float = 120.0
    topology: Literal["peers", "recording-router"] = "peers"
    pki_dir: str = ""
    hosts: dict[str, HostSpec] = {}

    def __post_init__(self) -> None:
        if self.hosts:
            if not self.pki_dir or not Path(self.pki_dir).is_absolute():
                raise ValueError(f"a deployment across hosts needs an absolute pki_dir, got "
                                 f"{self.pki_dir!r}")  # fmt: skip
            if not Path(self.run_dir).is_absolute():
                raise ValueError(f"a deployment across hosts needs an absolute run_dir, got "
                                 f"{self.run_dir!r}")  # fmt: skip
            if self.topology != "peers":
                raise ValueError("a deployment across hosts routes through its router: "
                                 "leave topology unset")  # fmt: skip
            for p in self.processes:
                if p.host not in self.hosts:
                    raise ValueError(f"process {p.role!r}: host {p.host!r} is not one of "
                                     f"{sorted(self.hosts)}")  # fmt: skip
        elif any(p.host for p in self.processes):
            raise ValueError("processes name hosts but the deployment has no [hosts] table")
        if self.topology == "recording-router":
            recorders = sum(p.count for p in self.processes if p.role == "recorder")
            if recorders != 1:
                raise ValueError(
                    f"topology 'recording-router' needs exactly one recorder (the router), "
                    f"got {recorders}"
                )


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM when the controlling process dies, however it
    dies (even SIGKILL), so a crashed `demo`/`bench` never leaves a deployment behind."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:  # not Linux/glibc: stop() still ends the children on a normal exit
        return
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


_PR_SET_PDEATHSIG = 1


def free_hub() -> str:
    """A free loopback endpoint for a private deployment (demo, tests, benchmarks)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def model_overrides(spec: str) -> list[str]:
    """`rules`, `replay:FILE.mcap` or `openai:MODEL@URL` -> `--set` overrides of a role.

    Raises:
        ConfigError: the spec has none of these forms.
    """
    kind, _, rest = spec.partition(":")
    if kind == "rules" and not rest:
        return ["model.backend=rules", "model.model=rules-v1"]
    if kind == "replay" and rest:
        return ["model.backend=replay", f"model.replay_file={rest}", "model.model=replay"]
    if kind == "openai" and rest:
        model, _, url = rest.partition("@")
        out = ["model.backend=openai", f"model.model={model}"]
        return [*out, f"model.base_url={url}"] if url else out
    raise ConfigError(f"backend {spec!r}: expected rules, replay:FILE.mcap or openai:MODEL@URL")


class Deployment:
    """Processes of one deployment; `stop()` (or leaving the `with`) ends all of them."""

    def __init__(
        self,
        cfg: DeploymentConfig,
        extra_sets: dict[str, list[str]] | None = None,
        *,
        host: str = "",
    ) -> None:
        """
        Args:
            host: of a deployment across hosts, the host whose processes this one runs.

        Raises:
            ConfigError: an unknown role or host, a host missing or given when it has no
                meaning, or an identity without its node file in `pki_dir`.
        """
        self.cfg = cfg
        self.host = host
        self.run_dir = Path(cfg.run_dir)
        self.log_dir = self.run_dir / "logs"
        self.extra_sets = extra_sets or {}
        self.procs: list[tuple[str, subprocess.Popen[bytes], IO[bytes]]] = []
        for spec in cfg.processes:
            if spec.role not in MODULES:
                raise ConfigError(
                    f"$.processes: unknown role {spec.role!r}; roles: {sorted(MODULES)}"
                )
        if cfg.hosts and host not in cfg.hosts:
            raise ConfigError(
                f"this deployment spans hosts {', '.join(sorted(cfg.hosts))}: start each one's "
                f"part with --host NAME" + (f" (not {host!r})" if host else "")
            )
        if host and not cfg.hosts:
            raise ConfigError(f"--host {host!r}: the deployment has no [hosts] table")
        self.specs = [p for p in cfg.processes if not cfg.hosts or p.host == host]
        # identity -> its node file (its bus: certificate, key, password) and that bus
        self._identity: dict[str, tuple[Path, BusConfig]] = {}
        for spec in self.specs if cfg.hosts else []:
            name = spec.identity or spec.role
            self._identity[name] = self._identity_bus(name)

    def _identity_bus(self, name: str) -> tuple[Path, BusConfig]:
        node_file = Path(self.cfg.pki_dir) / f"{name}.node.toml"
        try:
            bus = load_config(NodeConfig, node_file).bus
        except ConfigError as exc:
            raise ConfigError(
                f"identity {name!r}: {exc} (make it with `triplebus certs {self.cfg.pki_dir}` "
                "and copy this host's identities there)"
            ) from exc
        return node_file, msgspec.structs.replace(
            bus, connect=list(self.cfg.hosts[self.host].connect)
        )

    @property
    def _routed(self) -> bool:
        return self.cfg.topology == "recording-router"

    def _role_sets(self, role: str, index: int, identity: str = "") -> list[str]:
        hub = json.dumps([self.cfg.hub])
        if self.cfg.hosts:
            # The identity's file by name, not its contents: a password never goes on a
            # command line, where every local user could read it.
            node_file, _ = self._identity[identity or role]
            connect = json.dumps(self.cfg.hosts[self.host].connect)
            bus = [f"node.bus_file={node_file}", f"node.bus.connect={connect}"]
        elif not self._routed:
            bus = [f"node.bus.connect={hub}"]
        elif role == "recorder":
            bus = ["node.bus.mode=router", f"node.bus.listen={hub}", "node.bus.connect=[]"]
        else:
            bus = ["node.bus.mode=client", "node.bus.listen=[]", f"node.bus.connect={hub}"]
        # node.role too: a partial [node] table must still name its role to validate.
        sets = [
            f"node.role={role}",
            f"node.ns={self.cfg.ns}",
            *bus,
            f"node.instance={role}-{index}",
        ]
        data = self.run_dir / "data"
        if role == "recorder":
            sets.append(f"output_dir={self.run_dir}")
        if role == "library":
            sets.append(f"data_dir={data / 'library'}")
        if role in ("simplifier", "solver", "summarizer"):
            sets.append(f"state_dir={data / 'state'}")  # a swapped model survives a restart
        return sets

    def start(self) -> None:
        """Spawn every process (logs under `<run_dir>/logs/`); with the recording-router
        topology, all but the recorder, which `controller()` has started."""
        started = {name for name, _, _ in self.procs}
        for spec, i in self._instances():
            if f"{spec.role}-{i}" not in started:
                self._spawn(spec, i)

    def _instances(self) -> list[tuple[ProcSpec, int]]:
        """Each process this host runs, with its index. Across hosts the index counts over
        the whole deployment, so that `sim-0` on one host and `sim-1` on another never
        collide."""
        out: list[tuple[ProcSpec, int]] = []
        seen: dict[str, int] = {}
        for spec in self.cfg.processes:
            for _ in range(spec.count):
                i = seen.get(spec.role, 0)
                seen[spec.role] = i + 1
                if spec in self.specs:
                    out.append((spec, i))
        return out

    def _spawn(self, spec: ProcSpec, index: int) -> subprocess.Popen[bytes]:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        args = [sys.executable, "-c", _LAUNCH, MODULES[spec.role]]
        if spec.config:
            args += ["--config", spec.config]
        for s in [
            *self._role_sets(spec.role, index, spec.identity),
            *spec.set,
            *self.extra_sets.get(spec.role, []),
        ]:
            args += ["--set", s]
        log = (self.log_dir / f"{spec.role}-{index}.log").open("wb")
        proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        self.procs.append((f"{spec.role}-{index}", proc, log))
        return proc

    def expected(self) -> dict[str, int]:
        """Instances per role that this host runs (on one machine: all of them)."""
        out: dict[str, int] = {}
        for spec in self.specs:
            out[spec.role] = out.get(spec.role, 0) + spec.count
        return out

    def wait_ready(self, node: Node, timeout: float | None = None, on_progress=None) -> None:  # type: ignore[no-untyped-def]
        """Wait until every expected instance announced itself; fail fast if one exits.

        Raises:
            RuntimeError: a process exited, or not all were up within the timeout (the
                message names them and points at their logs).
        """
        deadline = time.monotonic() + (timeout or self.cfg.ready_timeout_s)
        want = self.expected()
        # By name: across hosts another host's instances of a role are on the bus too.
        names: dict[str, set[str]] = {}
        for spec, i in self._instances():
            names.setdefault(spec.role, set()).add(f"{spec.role}-{i}")
        while True:
            dead = [(n, p.returncode) for n, p, _ in self.procs if p.poll() is not None]
            if dead:
                raise RuntimeError(
                    f"process(es) exited during start-up: {dead}; see {self.log_dir}"
                )
            have = {r: len(names[r] & set(node.peers(r))) for r in want}
            if on_progress is not None:
                on_progress(sum(min(have[r], want[r]) for r in want), sum(want.values()))
            missing = {r: want[r] - have[r] for r in want if have[r] < want[r]}
            if not missing:
                if "recorder" in want and not self.cfg.hosts:  # across hosts all is routed
                    self._wait_recorder_links(node, want, deadline)
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"not up within the timeout: {missing}; see {self.log_dir}")
            time.sleep(0.1)

    def _wait_recorder_links(self, node: Node, want: dict[str, int], deadline: float) -> None:
        """Wait (bounded) until each recorder has a link to every other process.

        The controller sees everyone because everyone connects to it, but peers mesh through
        gossip a little later, and a peer not yet linked to the recorder is not recorded
        (peers do not route for each other). Each recorder's heartbeat says how many nodes
        it sees; when one does not see all in time, this warns instead of failing.
        """
        import threading

        from triplebus.schemas import Status, topics

        need = sum(want.values()) - 1
        seen: dict[str, int] = {}
        cond = threading.Condition()

        def on_status(msg: Status) -> None:
            with cond:
                seen[msg.instance] = msg.seen
                cond.notify_all()

        def linked() -> bool:
            return sum(1 for n in seen.values() if n >= need) >= want["recorder"]

        sub = node.subscribe(topics.status_pattern(self.cfg.ns, "recorder"), on_status)
        try:
            with cond:
                cond.wait_for(
                    linked, max(0.0, min(deadline, time.monotonic() + 15) - time.monotonic())
                )
                if not linked():
                    log.warning(
                        "the recorder sees %s of the %d other processes; traffic of the rest "
                        "is not recorded until they link",
                        seen or "none",
                        need,
                    )
        finally:
            sub.close()

    def alive(self) -> list[str]:
        return [n for n, p, _ in self.procs if p.poll() is None]

    def kill(self, name: str) -> None:
        """SIGKILL one process by name (`solver-0`): what a crash looks like."""
        for n, p, _ in self.procs:
            if n == name and p.poll() is None:
                p.kill()
                p.wait(10)

    def stop(self, grace: float = 10.0) -> None:
        """SIGTERM everyone, wait up to `grace`, SIGKILL the rest; no stray processes.

        Recorders stop last, once the others have exited: a message published just before
        the stop (the last episode's result) may still be on its way to a recorder, and a
        recorder stopped at the same moment would close its subscription under it.
        """
        recorders = [p for n, p, _ in self.procs if n.startswith("recorder-")]
        others = [p for _, p, _ in self.procs if p not in recorders]
        deadline = time.monotonic() + grace
        for group in (others, recorders):
            for p in group:
                if p.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        p.send_signal(signal.SIGTERM)
            for p in group:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(max(0.1, deadline - time.monotonic()))
        for _, p, log in self.procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
            log.close()

    def __enter__(self) -> Deployment:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def controller(self, role: str = "cli") -> Node:
        """The controlling process's node.

        Among peers it listens on the hub the others connect to. With the recording-router
        topology the hub is the recorder, so this starts the recorder, waits until it
        listens, and connects to it as a client.

        Raises:
            RuntimeError: the recorder exited, or did not listen within `ready_timeout_s`.
        """
        if self.cfg.hosts:
            # A client of the router with one of this host's identities: it only watches
            # liveliness, which every identity may (it declares no token of its own).
            if not self.specs:
                raise ConfigError(f"host {self.host!r} runs no process")
            _, bus = self._identity[self.specs[0].identity or self.specs[0].role]
        elif not self._routed:
            bus = BusConfig(listen=[self.cfg.hub], connect=[])
        else:
            spec = next(p for p in self.cfg.processes if p.role == "recorder")
            try:
                self._wait_listening(self._spawn(spec, 0))
            except BaseException:
                self.stop()  # the caller has no deployment to stop yet
                raise
            bus = BusConfig(mode="client", listen=[], connect=[self.cfg.hub])
        return Node(NodeConfig(role=role, ns=self.cfg.ns, bus=bus, heartbeat_s=0))

    def _wait_listening(self, proc: subprocess.Popen[bytes]) -> None:
        host, _, port = self.cfg.hub.partition("/")[2].rpartition(":")
        host = host.strip("[]")  # tcp/[::1]:7447
        deadline = time.monotonic() + self.cfg.ready_timeout_s
        while True:
            if proc.poll() is not None:
                raise RuntimeError(
                    f"the recording router exited with status {proc.returncode} during "
                    f"start-up; see {self.log_dir / 'recorder-0.log'}"
                )
            with contextlib.suppress(OSError), socket.create_connection((host, int(port)), 0.2):
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"the recording router does not listen on {self.cfg.hub}")
            time.sleep(0.05)


def submit(
    node: Node,
    instruction: str,
    *,
    task_id: str = "",
    timeout: float = 300.0,
    retry_lost: bool = True,
    **fields: Any,
) -> EpisodeResult:
    """Send one task to a supervisor and wait for its episode result.

    If the supervisor running the episode is lost (its process died, or it was cut off longer
    than the lease), the same submission, with the same id, is sent once more to a live
    supervisor (a restarted one, or another), and a `episode_retried` event says so. Only
    once: a second loss is raised. The lost supervisor's work is not undone; on a real robot
    part of the episode may have run, as the event's text says.

    Raises:
        RequestError: no supervisor, or no answer in time, or the supervisor was lost twice.
        RemoteError: the supervisor answered with something else than an `EpisodeResult`.
    """
    header = node.header()
    sub = TaskSubmission(
        header=msgspec.structs.replace(header, episode_id=f"ep-{header.msg_id}"),
        task_id=task_id or header.msg_id,
        instruction=instruction,
        timeout_s=timeout,
        **fields,
    )
    try:
        rep = node.request("supervisor", sub, timeout=timeout + 5, peer_wait=30.0)
    except PeerLost as lost:
        if not retry_lost:
            raise
        node.report(
            "episode_retried",
            f"supervisor {lost.instance} was lost running episode {sub.header.episode_id} "
            f"({sub.task_id}); sending it once more, under the same id (what the lost one "
            "already executed is not undone)",
            "warning",
            episode_id=sub.header.episode_id,
            task_id=sub.task_id,
            lost=lost.instance,
        )
        log.warning("supervisor %s lost: episode %s sent again", lost.instance, sub.task_id)
        rep = node.request("supervisor", sub, timeout=timeout + 5, peer_wait=30.0)
    if not isinstance(rep, EpisodeResult):
        raise RemoteError(
            "supervisor", rep.header.sender, "UnexpectedReply",
            f"expected an EpisodeResult, got {type(rep).__name__}", False,
        )  # fmt: skip
    return rep
