"""`triplebus inspect`: what a log holds, and each episode's timeline, in the terminal or HTML.

Timeline of an episode (messages grouped by `header.episode_id`):
instruction (TaskSubmission) -> minimal tasks (SimplifyResult) -> demonstrations
(RetrieveResult) -> code (SolveResult) -> execution (ExecuteResult) -> retries (SolveRequest
with attempt > 1) -> outcome (EpisodeResult) -> library changes (LibraryUpdate). The latency of
a reply is its send time minus its request's send time (both from the headers).
"""

from __future__ import annotations

import base64
import html
import json
import struct
import zlib
from pathlib import Path
from typing import Any

import msgspec
from triplebus.schemas import (
    CameraFrame,
    EpisodeResult,
    Event,
    ExecuteRequest,
    ExecuteResult,
    LibraryUpdate,
    LLMExchange,
    RetrieveResult,
    RpcError,
    SimplifyResult,
    SkillProposal,
    SkillVerdict,
    SolveRequest,
    SolveResult,
    TaskSubmission,
)
from triplebus.schemas import Message as WireMessage
from triplebus.services.recorder._gaps import GapTracker
from triplebus.services.recorder._log import account, parse_header
from triplebus.services.recorder._meta import GAPS_METADATA, INFO_METADATA, is_meta_topic
from triplebus.services.recorder._read import LogReader, _decoder

FAULT_EVENTS = frozenset(
    {"disconnected", "reconnected", "failover", "episode_retried", "foreign_reply", "swap_failed"}
)
"""Event kinds `inspect` lists as faults: what went wrong on the bus, and how it was met."""

__all__ = [
    "FAULT_EVENTS",
    "ChannelInfo",
    "EpisodeTimeline",
    "Frame",
    "LogSummary",
    "Step",
    "encode_png",
    "inspect_log",
    "render_html",
    "render_terminal",
]


class Step(msgspec.Struct, kw_only=True):
    """One row of an episode timeline."""

    t_s: float
    stage: str
    sender: str
    text: str
    latency_s: float | None = None
    detail: str = ""
    ok: bool | None = None


class EpisodeTimeline(msgspec.Struct, kw_only=True):
    """Everything recorded about one episode."""

    episode_id: str
    instruction: str = ""
    outcome: str = ""
    start_ns: int = 0
    steps: list[Step] = []
    stage_latency_s: dict[str, float] = {}
    attempts: int = 0


class ChannelInfo(msgspec.Struct, kw_only=True):
    topic: str
    schema: str
    messages: int = 0
    bytes: int = 0


class Frame(msgspec.Struct, kw_only=True):
    topic: str
    frame_id: str
    episode_id: str
    width: int
    height: int
    png: bytes


class LogSummary(msgspec.Struct, kw_only=True):
    """Summary of one log file."""

    path: str
    complete: bool
    stop_reason: str
    messages: int = 0
    start_ns: int = 0
    end_ns: int = 0
    channels: list[ChannelInfo] = []
    nodes: list[str] = []
    peer_events: list[str] = []
    # Disconnects, reconnects, failovers, retried episodes and refused replies, in log order.
    faults: list[str] = []
    episodes: list[EpisodeTimeline] = []
    gaps: dict[str, Any] = {}
    gaps_source: str = ""
    info: dict[str, str] = {}
    undecodable: int = 0
    frames: list[Frame] = []


def encode_png(rgb: bytes, width: int, height: int) -> bytes:
    """A PNG (8-bit RGB, no filter) of packed rgb8 rows, with zlib only (no Pillow)."""
    stride = width * 3
    if len(rgb) < stride * height:
        raise ValueError(f"{len(rgb)} B of rgb8 is less than {width}x{height}x3")
    raw = b"".join(b"\x00" + rgb[y * stride : (y + 1) * stride] for y in range(height))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


def _first_line(s: str, n: int = 100) -> str:
    line = s.strip().splitlines()[0] if s.strip() else ""
    return line if len(line) <= n else line[: n - 1] + "…"


def _step(msg: WireMessage) -> tuple[str, str, str, bool | None] | None:
    """(stage, text, detail, ok) of a message on the timeline, or None if it is not shown."""
    match msg:
        case TaskSubmission():
            return "instruction", msg.instruction, f"task {msg.task_id} scene {msg.scene}", None
        case SimplifyResult():
            text = "; ".join(msg.tasks) or (f"cannot: {msg.cannot}" if msg.cannot else "(none)")
            extra = f"unresolved: {msg.unresolved}" if msg.unresolved else ""
            return "minimal tasks", text, extra, not msg.cannot
        case RetrieveResult():
            pairs = [
                f"{d.id} ({msg.scores[i]:.2f})" if i < len(msg.scores) else d.id
                for i, d in enumerate(msg.demos)
            ]
            tasks = "\n".join(d.task for d in msg.demos)
            return "demonstrations", ", ".join(pairs) or "(none)", tasks, None
        case SolveRequest() if msg.attempt > 1:
            return (
                f"retry #{msg.attempt}",
                _first_line(msg.feedback) or "(no feedback)",
                msg.feedback,
                False,
            )
        case SolveResult():
            n = len(msg.code.splitlines())
            text = (
                f"cannot: {msg.cannot}" if msg.cannot else f"{n} lines: {_first_line(msg.code, 70)}"
            )
            return "code", text, msg.code, not msg.cannot
        case ExecuteResult():
            if msg.ok:
                return (
                    "execution",
                    f"ok ({len(msg.api_calls)} API calls, {msg.sim_time_s:.1f} s sim)",
                    "\n".join(msg.api_calls),
                    True,
                )
            where = f" line {msg.error_line}" if msg.error_line is not None else ""
            return (
                "execution",
                f"{msg.error_kind}{where}: {_first_line(msg.error_message, 80)}",
                msg.error_message,
                False,
            )
        case EpisodeResult():
            score = f" score {msg.score:.3f}" if msg.score is not None else ""
            return (
                "outcome",
                f"{msg.outcome}{score} after {msg.attempts} attempt(s)",
                msg.error,
                msg.outcome in ("success", "executed"),
            )
        case LibraryUpdate():
            return "library", f"v{msg.version} +{msg.added} -{msg.deleted}", "", None
        case SkillProposal():
            name = msg.api.name if msg.api else "(none)"
            return "skill proposal", name, msg.api.source if msg.api else msg.reason, None
        case SkillVerdict():
            return (
                "skill verdict",
                "accepted" if msg.accepted else "rejected: " + "; ".join(msg.reasons),
                json.dumps(msg.checks),
                msg.accepted,
            )
        case RpcError():
            return "error", f"{msg.error_kind}: {_first_line(msg.message, 80)}", msg.message, False
        case LLMExchange():
            return (
                f"llm ({msg.role})",
                f"{msg.model} {msg.completion_tokens} tok",
                _first_line(msg.response, 200),
                not msg.error,
            )
        case ExecuteRequest():
            return None
    return None


def inspect_log(path: str | Path, *, max_frames: int = 12) -> LogSummary:
    """Read a log once and build its summary and episode timelines.

    Raises:
        LogReadError: the file is missing or not MCAP.
    """
    reader = LogReader(path)
    channels: dict[str, ChannelInfo] = {}
    sent: dict[str, int] = {}  # msg_id -> sent_ns, for request -> reply latencies
    senders: set[str] = set()
    peer_events: list[str] = []
    faults: list[str] = []
    roles: dict[str, str] = {}
    per_episode: dict[str, list[WireMessage]] = {}
    gaps = GapTracker()
    undecodable = 0
    frames: list[Frame] = []
    decs: dict[str, Any] = {}
    s = LogSummary(path=str(path), complete=False, stop_reason="")
    for m in reader.messages():
        ch = channels.get(m.topic)
        if ch is None:
            ch = channels[m.topic] = ChannelInfo(topic=m.topic, schema=m.schema_name)
        ch.messages += 1
        ch.bytes += len(m.data)
        if s.messages == 0:
            s.start_ns = m.log_ns
        s.messages += 1
        s.start_ns = min(s.start_ns, m.log_ns)
        s.end_ns = max(s.end_ns, m.log_ns)
        if is_meta_topic(m.topic):
            if m.topic.endswith("/liveliness"):
                ev = msgspec.json.decode(m.data)
                peer_events.append(f"{ev.get('event')} {ev.get('role')}/{ev.get('instance')}")
                senders.add(str(ev.get("instance")))
            continue
        h = parse_header(m.data)
        if h is not None:
            gaps.observe(h[0], h[2])
            senders.add(h[0])
        if m.topic not in decs:
            decs[m.topic] = _decoder(m.topic)
        dec = decs[m.topic]
        if dec is None:
            continue
        try:
            msg = dec.decode(m.data)
        except (msgspec.DecodeError, msgspec.ValidationError):
            undecodable += 1
            continue
        sent[msg.header.msg_id] = msg.header.sent_ns
        if "/status/" in m.topic:
            roles.setdefault(msg.header.sender, m.topic.split("/")[-2])
        if isinstance(msg, Event):
            account(gaps, m.topic, msg, roles)
            if msg.kind in FAULT_EVENTS:
                faults.append(f"{_ts(m.log_ns)} {msg.header.sender} {msg.kind}: {msg.message}")
        if isinstance(msg, CameraFrame) and len(frames) < max_frames:
            try:
                png = encode_png(msg.rgb, msg.camera.width, msg.camera.height)
            except ValueError:
                png = b""
            frames.append(
                Frame(
                    topic=m.topic,
                    frame_id=msg.frame_id,
                    episode_id=msg.header.episode_id,
                    width=msg.camera.width,
                    height=msg.camera.height,
                    png=png,
                )
            )
        if msg.header.episode_id:
            per_episode.setdefault(msg.header.episode_id, []).append(msg)
    s.complete, s.stop_reason = reader.complete, reader.stop_reason
    s.channels = sorted(channels.values(), key=lambda c: c.topic)
    s.nodes = sorted(senders)
    s.peer_events = peer_events
    s.faults = faults
    s.undecodable = undecodable
    s.frames = frames
    s.info = reader.meta(INFO_METADATA) or {}
    recorded_gaps = reader.meta(GAPS_METADATA)
    if recorded_gaps is not None:
        s.gaps, s.gaps_source = dict(recorded_gaps), "file metadata"
    else:
        s.gaps, s.gaps_source = gaps.metadata(), "computed from headers (file not finished)"
    for eid, msgs in per_episode.items():
        s.episodes.append(_timeline(eid, msgs, sent))
    s.episodes.sort(key=lambda e: e.start_ns)
    return s


def _timeline(eid: str, msgs: list[WireMessage], sent: dict[str, int]) -> EpisodeTimeline:
    msgs = sorted(msgs, key=lambda m: m.header.sent_ns)
    ep = EpisodeTimeline(episode_id=eid, start_ns=msgs[0].header.sent_ns)
    for msg in msgs:
        if isinstance(msg, TaskSubmission):
            ep.instruction, ep.start_ns = msg.instruction, msg.header.sent_ns
            break
    for msg in msgs:
        st = _step(msg)
        if st is None:
            continue
        stage, text, detail, ok = st
        lat: float | None = None
        if isinstance(msg, LLMExchange):
            lat = msg.latency_s
        elif msg.header.parent_id in sent and not isinstance(msg, SolveRequest | TaskSubmission):
            lat = (msg.header.sent_ns - sent[msg.header.parent_id]) / 1e9
        if isinstance(msg, EpisodeResult):
            ep.outcome, ep.attempts = msg.outcome, msg.attempts
        if isinstance(msg, SolveResult):
            ep.attempts = max(ep.attempts, 1)
        if isinstance(msg, SolveRequest):
            ep.attempts = max(ep.attempts, msg.attempt)
        if lat is not None and not stage.startswith("llm"):
            key = "retry" if stage.startswith("retry") else stage
            ep.stage_latency_s[key] = ep.stage_latency_s.get(key, 0.0) + lat
        ep.steps.append(
            Step(
                t_s=(msg.header.sent_ns - ep.start_ns) / 1e9,
                stage=stage,
                sender=msg.header.sender,
                text=text,
                latency_s=lat,
                detail=detail,
                ok=ok,
            )
        )
    return ep


def _ts(ns: int) -> str:
    from datetime import UTC, datetime

    return (
        datetime.fromtimestamp(ns / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + "Z"
        if ns
        else "-"
    )


def render_terminal(s: LogSummary, console: Any = None) -> None:
    """Print the summary and every episode timeline with rich."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    con = console or Console()
    dur = (s.end_ns - s.start_ns) / 1e9 if s.messages else 0.0
    state = "finished" if s.complete else f"NOT finished ({s.stop_reason})"
    if s.info.get("recovered") == "true":
        state += ", recovered"
    con.print(
        f"[bold]{s.path}[/bold]: {s.messages} messages, {len(s.channels)} channels, "
        f"{_ts(s.start_ns)} → {_ts(s.end_ns)} ({dur:.2f} s), {state}"
    )
    complete = s.gaps.get("complete") == "true"
    con.print(
        f"gaps ({s.gaps_source}): "
        + (
            "[green]complete: no sequence gaps[/green]"
            if complete
            else f"[red]INCOMPLETE: {s.gaps.get('missing_total', '?')} message(s) missing[/red]"
        )
    )
    t = Table(title="channels")
    for col in ("topic", "schema", "messages", "bytes"):
        t.add_column(col, justify="right" if col in ("messages", "bytes") else "left")
    for c in s.channels:
        t.add_row(c.topic, c.schema, str(c.messages), str(c.bytes))
    con.print(t)
    con.print(f"nodes seen: {', '.join(s.nodes) or '-'}")
    if s.faults:
        con.print(f"[yellow]faults ({len(s.faults)}):[/yellow]")
        for line in s.faults:
            con.print(f"  {escape(line)}")
    if s.undecodable:
        con.print(
            f"[yellow]{s.undecodable} payload(s) did not decode as their topic's type[/yellow]"
        )
    senders = {k.removeprefix("sender."): v for k, v in s.gaps.items() if k.startswith("sender.")}
    if senders and not complete:
        g = Table(title="sequence per sender")
        g.add_column("sender")
        g.add_column("counts")
        for k, v in senders.items():
            g.add_row(k, v)
        con.print(g)
    con.print(f"episodes: {len(s.episodes)}")
    for ep in s.episodes:
        et = Table(title=f"episode {ep.episode_id}: {ep.instruction!r} → {ep.outcome or '?'}")
        for col in ("t (s)", "stage", "sender", "what", "latency (s)"):
            et.add_column(col)
        for st in ep.steps:
            color = "" if st.ok is None else ("green" if st.ok else "red")
            text = f"[{color}]{escape(st.text)}[/{color}]" if color else escape(st.text)
            lat = f"{st.latency_s:.3f}" if st.latency_s is not None else ""
            et.add_row(f"{st.t_s:.3f}", st.stage, st.sender, text, lat)
        con.print(et)
        if ep.stage_latency_s:
            con.print(
                "  stage latency: "
                + ", ".join(f"{k} {v:.3f} s" for k, v in ep.stage_latency_s.items())
            )
    if s.frames:
        con.print(f"camera frames: {len(s.frames)} (shown in the HTML report)")


_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;
vertical-align:top;text-align:left}th{background:#f3f3f3}.ok{color:#107010}.bad{color:#b00020}
pre{margin:0;white-space:pre-wrap;font-size:12px;max-width:70em}details summary{cursor:pointer}
.num{text-align:right;font-variant-numeric:tabular-nums}img{border:1px solid #ccc;max-width:320px}
"""


def render_html(s: LogSummary) -> str:
    """A self-contained HTML report (inline CSS, frames as embedded PNGs)."""
    e = html.escape
    complete = s.gaps.get("complete") == "true"
    out = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{e(Path(s.path).name)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{e(Path(s.path).name)}</h1>",
    ]
    dur = (s.end_ns - s.start_ns) / 1e9 if s.messages else 0.0
    state = "finished" if s.complete else f"not finished ({s.stop_reason})"
    out.append(
        f"<p>{s.messages} messages on {len(s.channels)} channels, {e(_ts(s.start_ns))} → "
        f"{e(_ts(s.end_ns))} ({dur:.2f} s); file {e(state)}"
        f"{', recovered' if s.info.get('recovered') == 'true' else ''}.</p>"
    )
    out.append(
        f"<p class='{'ok' if complete else 'bad'}'><b>"
        + (
            "Complete: no sequence gaps."
            if complete
            else f"Incomplete: {e(str(s.gaps.get('missing_total', '?')))} message(s) missing."
        )
        + f"</b> ({e(s.gaps_source)})</p>"
    )
    out.append(
        "<h2>Channels</h2><table><tr><th>topic</th><th>schema</th><th>messages</th><th>bytes</th></tr>"
    )
    for c in s.channels:
        out.append(
            f"<tr><td>{e(c.topic)}</td><td>{e(c.schema)}</td><td class=num>{c.messages}</td>"
            f"<td class=num>{c.bytes}</td></tr>"
        )
    out.append("</table>")
    out.append(f"<h2>Nodes</h2><p>{e(', '.join(s.nodes) or '-')}</p>")
    if s.faults:
        out.append(f"<h2>Faults</h2><pre>{e(chr(10).join(s.faults))}</pre>")
    if s.peer_events:
        out.append(
            f"<details><summary>{len(s.peer_events)} liveliness events</summary><pre>"
            + e("\n".join(s.peer_events))
            + "</pre></details>"
        )
    senders = {k.removeprefix("sender."): v for k, v in s.gaps.items() if k.startswith("sender.")}
    if senders:
        out.append("<h2>Sequence per sender</h2><table><tr><th>sender</th><th>counts</th></tr>")
        out += [f"<tr><td>{e(k)}</td><td>{e(v)}</td></tr>" for k, v in senders.items()]
        out.append("</table>")
    out.append(f"<h2>Episodes ({len(s.episodes)})</h2>")
    for ep in s.episodes:
        out.append(f"<h3>{e(ep.episode_id)}: “{e(ep.instruction)}” → {e(ep.outcome or '?')}</h3>")
        out.append(
            "<table><tr><th>t (s)</th><th>stage</th><th>sender</th><th>what</th>"
            "<th>latency (s)</th></tr>"
        )
        for st in ep.steps:
            cls = "" if st.ok is None else (" class=ok" if st.ok else " class=bad")
            what = e(st.text)
            if st.detail:
                what = f"<details><summary>{what}</summary><pre>{e(st.detail)}</pre></details>"
            lat = f"{st.latency_s:.3f}" if st.latency_s is not None else ""
            out.append(
                f"<tr><td class=num>{st.t_s:.3f}</td><td>{e(st.stage)}</td><td>{e(st.sender)}</td>"
                f"<td{cls}>{what}</td><td class=num>{lat}</td></tr>"
            )
        out.append("</table>")
        if ep.stage_latency_s:
            out.append(
                "<p>stage latency: "
                + e(", ".join(f"{k} {v:.3f} s" for k, v in ep.stage_latency_s.items()))
                + "</p>"
            )
    if s.frames:
        out.append(f"<h2>Camera frames ({len(s.frames)})</h2><div>")
        for f in s.frames:
            if f.png:
                src = "data:image/png;base64," + base64.b64encode(f.png).decode()
                out.append(
                    f"<figure style='display:inline-block'><img alt='{e(f.frame_id)}' src='{src}'>"
                    f"<figcaption>{e(f.frame_id)} {f.width}x{f.height} {e(f.episode_id)}"
                    "</figcaption></figure>"
                )
        out.append("</div>")
    if s.info:
        out.append("<h2>File facts</h2><table>")
        out += [f"<tr><td>{e(k)}</td><td>{e(v)}</td></tr>" for k, v in sorted(s.info.items())]
        out.append("</table>")
    out.append("</body></html>")
    return "\n".join(out)
