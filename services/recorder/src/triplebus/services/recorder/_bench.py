"""`triplebus bench recorder`: throughput with zero loss, added latency, kill -9 recovery.

Every phase runs the publisher and the recorder in separate processes talking Zenoh over
loopback (one listens on a free port, the other connects; multicast scouting off). This
module is also the worker: ``python -m triplebus.services.recorder._bench <worker> ...``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import msgspec
from triplebus.runtime import BusConfig, Node, NodeConfig, stop_on_signals
from triplebus.schemas import Event, topics

__all__ = ["main"]

NS = "bench"
_WARMUP_PINGS = 200
_AB_BLOCK = 100  # pings per block when recorded and unrecorded pings alternate
_UNRECORDED = "benchunrecorded"  # a key prefix outside triplebus/<ns>/**: nobody records it
_TARGETS = {"throughput_msg_s": 50_000, "latency_overhead_pct": 10.0, "recovered_pct": 100.0}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _bus(port: int, listen: bool, mode: str = "peer") -> BusConfig:
    ep = f"tcp/127.0.0.1:{port}"
    if mode == "client":  # through a router listening on `port`
        return BusConfig(mode="client", listen=[], connect=[ep])
    if mode == "router":
        return BusConfig(mode="router", listen=[ep], connect=[])
    # The connecting side also listens (ephemeral loopback port) so gossip meshes every peer:
    # Zenoh peers do not route for each other, a recorder must reach each publisher directly.
    if listen:
        return BusConfig(listen=[ep], connect=[])
    return BusConfig(listen=["tcp/127.0.0.1:0"], connect=[ep])


def _node(role: str, port: int, listen: bool, instance: str = "", mode: str = "peer") -> Node:
    return Node(
        NodeConfig(role=role, ns=NS, instance=instance, bus=_bus(port, listen, mode), heartbeat_s=0)
    )


def _payload(node: Node, size: int, filler: str) -> bytes:
    h = node.header()
    b = msgspec.json.encode(Event(header=h, kind="bench", message=filler))
    return b


def _filler(node: Node, size: int) -> str:
    probe = len(msgspec.json.encode(Event(header=node.header(), kind="bench", message="")))
    return "x" * max(0, size - probe)


def _line(out: IO[str], **kw: Any) -> None:
    out.write(json.dumps(kw) + "\n")
    out.flush()


# --- workers (separate processes) -----------------------------------------------------------


def _worker_pub(a: argparse.Namespace) -> int:
    """Publish as fast as BLOCK congestion control allows (or at --rate) for --seconds."""
    with _node("cli", a.port, a.listen, "benchpub") as node:
        node.wait_for_peers("recorder", 1, timeout=30)
        key = topics.event(NS, "cli", "benchpub").key
        fill = _filler(node, a.size)
        _line(sys.stdout, event="started")
        sent_log: list[tuple[int, int]] = []
        n, t0 = 0, time.monotonic()
        t_end = t0 + a.seconds
        while True:
            now = time.monotonic()
            if now >= t_end:
                break
            if a.rate:
                due = int((now - t0) * a.rate) + 1
                if n >= due:
                    time.sleep(0.0005)
                    continue
            burst = 64 if not a.rate else min(64, due - n)
            for _ in range(burst):
                h = node.header()
                node.publish_raw(
                    key, msgspec.json.encode(Event(header=h, kind="bench", message=fill))
                )
                if a.sent_log:
                    sent_log.append((h.seq, h.sent_ns))
            n += burst
        t1 = time.monotonic()
        if a.sent_log:
            Path(a.sent_log).write_text(json.dumps(sent_log))
        _line(sys.stdout, event="done", sent=n, seconds=t1 - t0)
        sys.stdin.readline()  # stay on the bus until told: nothing in flight is cut off
    return 0


def _worker_rec(a: argparse.Namespace) -> int:
    """The real Recorder on a real Node, printing its written count every 0.1 s."""
    from triplebus.services.recorder._config import RecorderConfig
    from triplebus.services.recorder._recorder import Recorder

    cfg = RecorderConfig(
        node=NodeConfig(role="recorder", ns=NS, bus=_bus(a.port, a.listen), heartbeat_s=0),
        path=a.out,
    )
    stop = stop_on_signals()
    with _node("recorder", a.port, a.listen) as node:
        rec = Recorder(cfg, instance=node.instance)
        node.subscribe_raw(topics.everything(NS), rec.submit, poll_s=cfg.poll_s)
        node.announce()
        while not stop.wait(0.1):
            _line(
                sys.stdout,
                t=time.monotonic(),
                written=rec.stats.written,
                throttled=rec.stats.throttled,
            )
        node.close()
        rec.close()
        _line(sys.stdout, t=time.monotonic(), written=rec.stats.written, final=True)
    return 0


def _worker_null(a: argparse.Namespace) -> int:
    """A second subscriber to everything that does nothing: Zenoh's fan-out cost alone."""
    with _node("recorder", a.port, a.listen, "benchnull", a.mode) as node:
        node.subscribe_raw(topics.everything(NS), lambda _k, _p, _t: None)
        node.announce()
        sys.stdin.readline()
    return 0


def _ping_keys(recorded: bool) -> tuple[str, str]:
    """(ping, pong) keys inside the recorded namespace, or outside it.

    A recorder (or the do-nothing subscriber) takes `triplebus/<ns>/**`; the same echo
    answers both pairs, so pings alternating between them differ in one thing only: whether
    the recorder receives the ping and the pong.
    """
    if recorded:
        return topics.event(NS, "cli", "ping").key, topics.event(NS, "cli", "pong").key
    return f"{_UNRECORDED}/ping", f"{_UNRECORDED}/pong"


def _worker_echo(a: argparse.Namespace) -> int:
    """Republish every ping as a pong, on recorded and unrecorded keys alike."""
    with _node("cli", a.port, a.mode == "peer", "benchecho", a.mode) as node:
        for recorded in (True, False):
            ping, pong = _ping_keys(recorded)

            def echo(_k: str, p: bytes, _t: int, pong: str = pong) -> None:
                node.publish_raw(pong, p)

            node.subscribe_raw(ping, echo)
        node.announce()
        sys.stdin.readline()
    return 0


# --- orchestration ----------------------------------------------------------------------


def _spawn(*argv: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "triplebus.services.recorder._bench", *argv],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )


@contextlib.contextmanager
def _procs() -> Iterator[list[subprocess.Popen[Any]]]:
    ps: list[subprocess.Popen[Any]] = []
    try:
        yield ps
    finally:
        for p in ps:
            if p.poll() is None:
                p.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.communicate(timeout=10)


def _read_json(p: subprocess.Popen[str], timeout: float) -> dict[str, Any]:
    box: list[str] = []
    t = threading.Thread(target=lambda: box.append(p.stdout.readline() if p.stdout else ""))
    t.start()
    t.join(timeout)
    if not box or not box[0]:
        raise RuntimeError(f"worker {p.args!r} said nothing within {timeout} s (rc={p.poll()})")
    return dict(json.loads(box[0]))


def bench_throughput(seconds: float, size: int, tmp: Path) -> dict[str, Any]:
    from triplebus.services.recorder._read import LogReader

    port = _free_port()
    out = tmp / "throughput.mcap"
    with _procs() as ps:
        rec = _spawn("rec", "--port", str(port), "--listen", "--out", str(out))
        ps.append(rec)
        pub = _spawn("pub", "--port", str(port), "--seconds", str(seconds), "--size", str(size))
        ps.append(pub)
        _read_json(pub, 60)  # started: the recorder is alive
        progress: list[dict[str, Any]] = []
        done: dict[str, Any] = {}
        reader = threading.Thread(target=lambda: done.update(_read_json(pub, seconds + 120)))
        reader.start()
        sent = None
        deadline = time.monotonic() + seconds + 120
        while time.monotonic() < deadline:
            progress.append(_read_json(rec, 30))
            if not reader.is_alive():
                sent = done["sent"]
                if progress[-1]["written"] >= sent or time.monotonic() > deadline - 1:
                    break
                # stalled for 5 s after the publisher finished: the rest is lost
                stalled = [x for x in progress if x["written"] == progress[-1]["written"]]
                if len(stalled) > 50:
                    break
        assert pub.stdin and rec.stdin
        rec.send_signal(signal.SIGINT)
        rec.communicate(timeout=60)
        pub.stdin.write("\n")
        pub.stdin.flush()
        pub.communicate(timeout=30)
    key = topics.event(NS, "cli", "benchpub").key
    lr = LogReader(out)
    recorded = sum(1 for _ in lr.messages([key]))
    gaps = lr.meta("triplebus.recorder.gaps") or {}
    first = next(x for x in progress if x["written"] > 0)
    last = next((x for x in progress if sent is not None and x["written"] >= sent), progress[-1])
    span = max(1e-9, last["t"] - first["t"])
    return {
        "seconds": seconds,
        "size_b": size,
        "sent": sent,
        "recorded": recorded,
        "lost": (sent or 0) - recorded,
        "gaps_missing": int(gaps.get("missing_total", "-1")),
        "publisher_msg_s": (sent or 0) / done.get("seconds", seconds),
        "recorded_msg_s": (last["written"] - first["written"]) / span,
        "file_mb": out.stat().st_size / 1e6,
    }


def _pings(node: Node, n: int, interleaved: bool) -> dict[str, list[float]]:
    """Round trips (µs) of 256 B pings: `recorded` ones, and with `interleaved` also
    `unrecorded` ones (see `_ping_keys`) in alternating blocks of `_AB_BLOCK`, so that
    drifts of the host's speed land on both alike."""
    got = threading.Event()
    routes = {"recorded": _ping_keys(True)}
    if interleaved:
        routes["unrecorded"] = _ping_keys(False)
    for _ping, pong in routes.values():
        node.subscribe_raw(pong, lambda *_: got.set())
    payload = _payload(node, 256, _filler(node, 256))
    out: dict[str, list[float]] = {name: [] for name in routes}

    def run(name: str, count: int, keep: bool) -> None:
        ping = routes[name][0]
        for _ in range(count):
            got.clear()
            t0 = time.perf_counter_ns()
            node.publish_raw(ping, payload)
            if got.wait(2.0) and keep:
                out[name].append((time.perf_counter_ns() - t0) / 1e3)

    for name in routes:  # warm up each route first (the first samples carry connection setup)
        run(name, _WARMUP_PINGS, keep=False)
    block = _AB_BLOCK if interleaved else n
    for start in range(0, n, block):
        for name in routes:
            run(name, min(block, n - start), keep=True)
    return out


# Latency setups: (name, topology, what else is on the bus). In the peer topology every
# subscriber is one more direct link for each publisher; in the router topology publishers
# send to the router only, and a recorder that *is* the router adds no link at all.
_SETUPS = (
    ("peers", "peer", ""),
    ("peers + do-nothing subscriber", "peer", "null"),
    ("peers + recorder", "peer", "recorder"),
    ("router", "router", "router"),
    ("router + recorder as a client", "router", "router+recorder"),
    ("recording router", "router", "recording-router"),
)


# Setups measured again with recorded and unrecorded pings interleaved (see `_pings`).
_INTERLEAVED = (
    ("peers, nobody records (control)", "peer", ""),  # the instrument's zero
    ("peers + do-nothing subscriber", "peer", "null"),
    ("peers + recorder", "peer", "recorder"),
    ("recording router", "router", "recording-router"),
)


def _wait_port(port: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
            return
        time.sleep(0.05)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


def _recorder_proc(toml: Path) -> subprocess.Popen[Any]:
    return subprocess.Popen(
        [sys.executable, "-m", "triplebus.services.recorder", "--config", str(toml)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _one_setup(
    extra: str, topology: str, n: int, tmp: Path, interleaved: bool = False
) -> dict[str, list[float]]:
    port = _free_port()
    client = topology == "router"
    with _procs() as ps:
        if extra.startswith("router"):
            ps.append(
                subprocess.Popen(
                    [sys.executable, "-m", "triplebus.cli", "router", "--listen",
                     f"tcp/127.0.0.1:{port}"],
                    stdout=subprocess.DEVNULL,
                )
            )  # fmt: skip
        elif extra == "recording-router":
            toml = _rec_toml(tmp / "lat.toml", port, tmp / "latency.mcap", mode="router")
            ps.append(_recorder_proc(toml))
        if client:
            _wait_port(port, 30)
        echo = _spawn("echo", "--port", str(port), "--mode", "client" if client else "peer")
        ps.append(echo)
        if not client:
            _wait_port(port, 30)
        if extra == "null":
            ps.append(_spawn("null", "--port", str(port)))
        elif extra in ("recorder", "router+recorder"):
            mode = "client" if client else "peer"
            ps.append(
                _recorder_proc(_rec_toml(tmp / "lat.toml", port, tmp / "lat.mcap", mode=mode))
            )
        try:
            with _node("cli", port, False, "benchping", "client" if client else "peer") as node:
                if not node.wait_for_peers("cli", 1, timeout=30):
                    raise RuntimeError("the echo worker did not come up")
                if extra not in ("", "router") and not node.wait_for_peers("recorder", 1, 30):
                    raise RuntimeError(f"the {extra} did not come up")
                time.sleep(0.3)  # let every subscription reach every publisher
                return _pings(node, n, interleaved)
        finally:
            for p in ps:
                if p.stdin is not None:
                    with contextlib.suppress(OSError):
                        p.stdin.write("\n")
                        p.stdin.flush()
                else:
                    p.send_signal(signal.SIGINT)
            for p in ps:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=30)


def bench_latency(n: int, tmp: Path, rounds: int = 3) -> dict[str, Any]:
    """Round-trip latency of 256 B ping/pong in each setup of `_SETUPS`.

    Rounds interleave the setups (each round starts every setup afresh) and the median over
    rounds of each setup's p50 is reported, so a load burst on the host does not land on one
    setup only.
    """
    p50s: dict[str, list[float]] = {name: [] for name, _, _ in _SETUPS}
    p99s: dict[str, list[float]] = {name: [] for name, _, _ in _SETUPS}
    for _ in range(rounds):
        for name, topology, extra in _SETUPS:
            rtts = _one_setup(extra, topology, n, tmp)["recorded"]
            if len(rtts) < n // 2:
                raise RuntimeError(f"{name}: only {len(rtts)} of {n} pings came back")
            p50s[name].append(statistics.median(rtts))
            p99s[name].append(statistics.quantiles(rtts, n=100)[98])
    p50 = {k: statistics.median(v) for k, v in p50s.items()}
    p99 = {k: statistics.median(v) for k, v in p99s.items()}
    # The same comparison with nothing else changing: all processes stay up and blocks of
    # pings alternate between keys the recorder takes and keys it does not. What the
    # recorder costs by merely running on the host (its own wake-ups) is not in this figure;
    # the setup comparison above has it, and the host's drift with it.
    ab: dict[str, list[float]] = {name: [] for name, _, _ in _INTERLEAVED}
    for _ in range(rounds):
        for name, topology, extra in _INTERLEAVED:
            r = _one_setup(extra, topology, 2 * n, tmp, interleaved=True)
            if min(len(v) for v in r.values()) < n:
                raise RuntimeError(f"{name}: more than half of {2 * n} pings were lost")
            on, off = statistics.median(r["recorded"]), statistics.median(r["unrecorded"])
            ab[name].append(100.0 * (on - off) / off)
    ab_p50 = {k: statistics.median(v) for k, v in ab.items()}

    def over(name: str, base: str) -> float:
        return 100.0 * (p50[name] - p50[base]) / p50[base]

    return {
        "pings": n,
        "rounds": rounds,
        "rtt_p50_us": p50,
        "rtt_p99_us": p99,
        "rtt_p50_us_rounds": p50s,
        # The embedded default: peers on loopback, the recorder one more peer.
        "overhead_p50_pct": over("peers + recorder", "peers"),
        "overhead_p50_pct_null_subscriber": over("peers + do-nothing subscriber", "peers"),
        "overhead_p50_pct_recorder_client": over("router + recorder as a client", "router"),
        "overhead_p50_pct_recording_router": over("recording router", "router"),
        "interleaved_block": _AB_BLOCK,
        "interleaved_overhead_p50_pct": ab_p50,
        "interleaved_overhead_p50_pct_rounds": ab,
    }


def _rec_toml(path: Path, port: int, out: Path, flush_s: float = 0.5, mode: str = "peer") -> Path:
    bus = {
        "peer": f'listen = ["tcp/127.0.0.1:0"]\nconnect = ["tcp/127.0.0.1:{port}"]\n',
        "client": f'mode = "client"\nlisten = []\nconnect = ["tcp/127.0.0.1:{port}"]\n',
        "router": f'mode = "router"\nlisten = ["tcp/127.0.0.1:{port}"]\nconnect = []\n',
    }[mode]
    path.write_text(
        f'path = {json.dumps(str(out))}\nflush_s = {flush_s}\n[node]\nrole = "recorder"\n'
        f'ns = "{NS}"\nheartbeat_s = 0\n[node.bus]\n{bus}'
    )
    return path


def bench_kill9(tmp: Path, rate: int = 10_000, before_kill_s: float = 3.0) -> dict[str, Any]:
    from triplebus.services.recorder._read import read_messages, recover

    port = _free_port()
    out, fixed, log = tmp / "kill9.mcap", tmp / "kill9-recovered.mcap", tmp / "sent.json"
    flush_s = 0.5
    with _procs() as ps:
        pub = _spawn(
            "pub",
            "--port",
            str(port),
            "--listen",
            "--seconds",
            str(before_kill_s + 3),
            "--rate",
            str(rate),
            "--sent-log",
            str(log),
        )
        ps.append(pub)
        rec = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "triplebus.services.recorder",
                "--config",
                str(_rec_toml(tmp / "k9.toml", port, out, flush_s)),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        ps.append(rec)
        _read_json(pub, 60)
        time.sleep(before_kill_s)  # the bench's own pacing, not a readiness wait
        t_kill = time.time_ns()
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(timeout=10)
        _read_json(pub, 30)
        assert pub.stdin
        pub.stdin.write("\n")
        pub.stdin.flush()
        pub.communicate(timeout=30)
    sent = json.loads(log.read_text())
    rep = recover(out, fixed)
    got = {
        m.header.seq for _, _, m in read_messages(fixed, [topics.event(NS, "cli", "benchpub").key])
    }
    must = [s for s, t in sent if t <= t_kill - int(1e9)]
    before = [s for s, t in sent if t <= t_kill]
    ok = sum(1 for s in must if s in got)
    return {
        "rate_msg_s": rate,
        "flush_s": flush_s,
        "sent_before_kill": len(before),
        "sent_more_than_1s_before_kill": len(must),
        "recovered": len(got),
        "recovered_of_older_than_1s_pct": 100.0 * ok / max(1, len(must)),
        "recovered_of_all_before_kill_pct": 100.0 * len(got & set(before)) / max(1, len(before)),
        "recover_stop_reason": rep.stop_reason,
    }


def main(*, seconds: float = 10.0, as_json: bool = False, size: int = 256) -> int:
    """Run the three phases; print a table or one JSON object."""
    with tempfile.TemporaryDirectory(prefix="triplebus-bench-rec-") as d:
        tmp = Path(d)
        res = {
            "throughput": bench_throughput(seconds, size, tmp),
            "latency": bench_latency(3000, tmp),
            "kill9": bench_kill9(tmp),
            "targets": _TARGETS,
        }
    t, lat, k = res["throughput"], res["latency"], res["kill9"]
    res["pass"] = {
        "throughput": t["lost"] == 0 and t["recorded_msg_s"] >= _TARGETS["throughput_msg_s"],
        "latency": lat["overhead_p50_pct"] <= _TARGETS["latency_overhead_pct"],
        "latency_recording_router": lat["overhead_p50_pct_recording_router"]
        <= _TARGETS["latency_overhead_pct"],
        "kill9": k["recovered_of_older_than_1s_pct"] >= _TARGETS["recovered_pct"],
    }
    for name, _, extra in _INTERLEAVED:  # the target is about recording, not a bare subscriber
        added = lat["interleaved_overhead_p50_pct"][name]
        res["pass"][f"latency_interleaved: {name}"] = (
            None if extra in ("", "null") else added <= _TARGETS["latency_overhead_pct"]
        )
    if as_json:
        print(json.dumps(res))
        return 0
    from rich.console import Console
    from rich.table import Table

    tb = Table(title=f"triplebus bench recorder ({t['size_b']} B messages, {t['seconds']:g} s)")
    for c in ("metric", "value", "target", "ok"):
        tb.add_column(c)
    p = res["pass"]
    tb.add_row(
        "recorded throughput",
        f"{t['recorded_msg_s']:,.0f} msg/s",
        f">= {_TARGETS['throughput_msg_s']:,} msg/s",
        "✓" if p["throughput"] else "✗",
    )
    tb.add_row(
        "sent / recorded / lost",
        f"{t['sent']:,} / {t['recorded']:,} / {t['lost']:,}",
        "0 lost",
        "✓" if t["lost"] == 0 else "✗",
    )
    tb.add_row("publisher rate", f"{t['publisher_msg_s']:,.0f} msg/s", "", "")
    for name, _, _ in _SETUPS:
        tb.add_row(
            f"RTT p50 / p99: {name}",
            f"{lat['rtt_p50_us'][name]:.0f} / {lat['rtt_p99_us'][name]:.0f} µs",
            "",
            "",
        )
    tb.add_row(
        "added by a do-nothing subscriber (peers)",
        f"{lat['overhead_p50_pct_null_subscriber']:+.1f} %",
        "",
        "",
    )
    tb.add_row(
        "added by the recorder (peers, the default)",
        f"{lat['overhead_p50_pct']:+.1f} %",
        f"<= {_TARGETS['latency_overhead_pct']:g} %",
        "✓" if p["latency"] else "✗",
    )
    for name, _, _ in _INTERLEAVED:
        ok = p[f"latency_interleaved: {name}"]
        tb.add_row(
            f"added per message, interleaved: {name}",
            f"{lat['interleaved_overhead_p50_pct'][name]:+.1f} %",
            "" if ok is None else f"<= {_TARGETS['latency_overhead_pct']:g} %",
            "" if ok is None else ("✓" if ok else "✗"),
        )
    tb.add_row(
        "added by the recorder as a router client",
        f"{lat['overhead_p50_pct_recorder_client']:+.1f} %",
        "",
        "",
    )
    tb.add_row(
        "added by recording in the router",
        f"{lat['overhead_p50_pct_recording_router']:+.1f} %",
        f"<= {_TARGETS['latency_overhead_pct']:g} %",
        "✓" if p["latency_recording_router"] else "✗",
    )
    tb.add_row(
        "kill -9: recovered (sent > 1 s before kill)",
        f"{k['recovered_of_older_than_1s_pct']:.2f} % of {k['sent_more_than_1s_before_kill']:,}",
        "100 %",
        "✓" if p["kill9"] else "✗",
    )
    tb.add_row(
        "kill -9: recovered (all sent before kill)",
        f"{k['recovered_of_all_before_kill_pct']:.2f} % of {k['sent_before_kill']:,}",
        "",
        "",
    )
    Console().print(tb)
    return 0


def _worker_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="triplebus.services.recorder._bench")
    p.add_argument("worker", choices=["pub", "rec", "echo", "null"])
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--listen", action="store_true")
    p.add_argument("--mode", choices=["peer", "client"], default="peer")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--rate", type=int, default=0)
    p.add_argument("--sent-log", default="")
    p.add_argument("--out", default="")
    a = p.parse_args(argv)
    return {"pub": _worker_pub, "rec": _worker_rec, "echo": _worker_echo, "null": _worker_null}[
        a.worker
    ](a)


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
