"""inspect, replay and --rerun: on real files, over real Zenoh with real processes."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import zlib
from collections.abc import Iterator
from pathlib import Path

import pytest
from recorder_testkit import NS, wait_until, write_episode_log
from triplebus.runtime import Node
from triplebus.schemas import ExecuteRequest, topics
from triplebus.services.recorder import LogReader
from triplebus.services.recorder._inspect import encode_png, inspect_log, render_html
from triplebus.services.recorder._playback import PlaybackOptions, play, select
from triplebus.services.recorder._rerun import rerun

HERE = Path(__file__).parent


def _triplebus(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "triplebus.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_png_encoder_writes_a_valid_png() -> None:
    png = encode_png(bytes(range(24)), 4, 2)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    idat = png.index(b"IDAT")
    n = int.from_bytes(png[idat - 4 : idat], "big")
    raw = zlib.decompress(png[idat + 4 : idat + 4 + n])
    assert raw == b"\x00" + bytes(range(12)) + b"\x00" + bytes(range(12, 24))


def test_inspect_builds_the_episode_timeline(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    write_episode_log(path)
    s = inspect_log(path)
    # 17 bus messages + the camera frame's foxglove.RawImage view on the recorder's channel.
    assert s.complete and s.messages == 18 and s.gaps["complete"] == "true"
    (ep,) = s.episodes
    assert ep.outcome == "success" and ep.attempts == 2
    stages = [st.stage for st in ep.steps]
    assert stages == [
        "instruction",
        "minimal tasks",
        "llm (simplifier)",
        "demonstrations",
        "code",
        "execution",
        "retry #2",
        "code",
        "execution",
        "outcome",
        "library",
    ]
    failed = ep.steps[5]
    assert failed.ok is False and "NameError line 2" in failed.text
    assert ep.stage_latency_s["code"] == pytest.approx(0.02)
    html = render_html(s)
    assert "data:image/png;base64," in html and "retry #2" in html
    out = _triplebus("inspect", str(path), "--html", str(tmp_path / "r.html"))
    assert out.returncode == 0, out.stderr
    assert "put the red block" in out.stdout and (tmp_path / "r.html").is_file()
    js = _triplebus("inspect", str(path), "--json")
    assert json.loads(js.stdout)["episodes"][0]["outcome"] == "success"


def test_select_filters_and_play_keeps_order_and_scaled_timing(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    write_episode_log(path)
    everything = select([path], PlaybackOptions())
    assert len(everything) == 17
    solver = select([path], PlaybackOptions(include=["rpc/solver/**"]))
    assert {m.topic.split("/")[3] for m in solver} == {"solver"} and len(solver) == 4
    no_rpc = select([path], PlaybackOptions(exclude=["triplebus/*/rpc/**"]))
    assert not any("/rpc/" in m.topic for m in no_rpc)
    window = select([path], PlaybackOptions(start_s=0.05, window_s=0.05))
    t0 = everything[0].log_ns
    assert all(0.05e9 <= m.log_ns - t0 < 0.1e9 for m in window) and window

    sent: list[tuple[str, bytes]] = []
    slept: list[float] = []
    opts = PlaybackOptions(rate=2.0, loop=2, ns="copy")
    n = play(lambda k, p: sent.append((k, p)), everything, opts, sleep=slept.append)
    assert n == 34 and [p for _, p in sent[:17]] == [m.data for m in everything]
    assert all(k.startswith("triplebus/copy/") for k, _ in sent)
    # the whole log spans 0.16 s; at rate 2 no single wait exceeds 0.08 s
    assert slept and max(slept) <= 0.16 / 2 + 0.01


def test_replay_republishes_bytes_on_a_live_bus(tmp_path: Path, hub: Node, hub_port: int) -> None:
    path = tmp_path / "ep.mcap"
    write_episode_log(path)
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on(k: str, p: bytes, _t: int) -> None:
        with lock:
            got.append((k, p))

    hub.subscribe_raw(f"triplebus/{NS}/**", on)
    hub.announce()  # the replay waits for this token before publishing
    out = _triplebus(
        "replay",
        str(path),
        "--fast",
        "--no-progress",
        "--wait-for",
        "cli",
        "--exclude",
        "rpc/sim/sim-2/**",
        "--connect",
        f"tcp/127.0.0.1:{hub_port}",
    )
    assert out.returncode == 0, out.stdout + out.stderr
    wait_until(lambda: len(got) >= 16, 20, "16 replayed messages")
    expect = [
        (m.topic, m.data) for m in select([path], PlaybackOptions(exclude=["rpc/sim/sim-2/**"]))
    ]
    assert got == expect


@pytest.fixture
def standins(hub: Node, hub_port: int) -> Iterator[list[subprocess.Popen[str]]]:
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                str(HERE / "recorder_standin.py"),
                "--port",
                str(hub_port),
                "--role",
                role,
                "--ns",
                NS,
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for role in ("solver", "sim")
    ]
    try:
        hub.wait_for_peers("solver", 1, timeout=20)
        hub.wait_for_peers("sim", 1, timeout=20)
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.communicate(timeout=10)


def test_rerun_diffs_replies_and_executes_both_codes(
    tmp_path: Path, hub: Node, standins: list[subprocess.Popen[str]]
) -> None:
    path = tmp_path / "ep.mcap"
    write_episode_log(path)
    rep = rerun(hub, path, "solver", timeout=20, execute=True)
    assert (rep.requests, rep.same, rep.different, rep.failed) == (2, 1, 1, 0)
    first, second = rep.items
    assert not first.same and "-boom()" in first.diff and "+pick('red_block')" in first.diff
    assert first.exec_recorded.startswith("NameError") and first.exec_new == "ok"
    assert second.same and second.exec_recorded == second.exec_new == "ok"


def test_rerun_executes_nothing_unless_asked(
    tmp_path: Path, hub: Node, standins: list[subprocess.Popen[str]]
) -> None:
    """A sim is live, yet by default not one ExecuteRequest reaches it: on a real robot a
    re-run that executes moves the arm. Re-running the sim itself needs `execute` too."""
    path = tmp_path / "ep.mcap"
    write_episode_log(path)
    sent: list[ExecuteRequest] = []
    hub.subscribe(topics.Topic(f"triplebus/{NS}/rpc/sim/*/req", ExecuteRequest), sent.append)
    rep = rerun(hub, path, "solver", timeout=20)
    assert (rep.requests, rep.same, rep.different, rep.failed) == (2, 1, 1, 0)
    assert all(it.exec_recorded == it.exec_new == "" for it in rep.items)
    with pytest.raises(ValueError, match="--execute"):
        rerun(hub, path, "sim", timeout=20)
    rerun(hub, path, "solver", timeout=20, execute=True)
    assert len(sent) == 4  # the control: executing does reach the sim, and is seen here


def test_rerun_cli_swaps_the_model_first(
    tmp_path: Path, hub_port: int, standins: list[subprocess.Popen[str]]
) -> None:
    path = tmp_path / "ep.mcap"
    write_episode_log(path)
    out = _triplebus(
        "replay",
        str(path),
        "--rerun",
        "solver",
        "--ns",
        NS,
        "--model",
        "m-new",
        "--base-url",
        "http://127.0.0.1:1/v1",
        "--timeout",
        "20",
        "--json",
        "--connect",
        f"tcp/127.0.0.1:{hub_port}",
    )
    assert out.returncode == 0, out.stdout + out.stderr
    rep = json.loads(out.stdout.strip().splitlines()[-1])
    assert rep["acked_by"] == ["solver-standin"]
    assert rep["swapped_to"] == "openai:m-new@http://127.0.0.1:1/v1"
    # the swapped model shows in every reply, so both now differ from the recording
    assert rep["different"] == 2
    assert any("m-new" in d for it in rep["items"] for d in it["diff"])


def test_record_recover_cli(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    write_episode_log(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])  # lose the footer and part of the summary
    out = _triplebus("record", "--recover", str(cut), str(tmp_path / "ok.mcap"))
    assert out.returncode == 0, out.stderr
    r = LogReader(tmp_path / "ok.mcap")
    assert len(list(r.messages())) == 18 and r.complete  # 17 + the frame's RawImage view


def test_cli_help() -> None:
    for cmd in (["record"], ["replay"], ["inspect"], ["bench", "recorder"]):
        out = _triplebus(*cmd, "--help")
        assert out.returncode == 0 and "usage" in out.stdout
