"""`triplebus bench bus` end to end: two real processes, every burst complete."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_bus_json_reports_every_kind_and_ratio() -> None:
    # Short bursts: this checks the measurement works (and that no message is lost, which
    # the benchmark itself verifies burst by burst), not the figures.
    out = subprocess.run(
        [sys.executable, "-m", "triplebus.cli", "bench", "bus", "--json",
         "--seconds", "0.2", "--pings", "50", "--rounds", "2"],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    figures = json.loads(out.stdout)
    for kind in ("raw_fifo", "raw_callback", "typed", "json_only"):
        for size in (256, 4096):
            rtt = figures[kind][f"rtt_{size}"]
            assert 0 < rtt["p50_us"] <= rtt["p99_us"]
            bursts = figures[kind][f"tput_{size}_bursts"]
            assert len(bursts) == 2 and min(bursts) > 0
    assert set(figures["ratios"]) == {
        f"{what}_{size}_{kind}_over_{base}"
        for size in (256, 4096)
        for kind in ("typed", "json_only")
        for what, base in (("rtt_p50", "raw"), ("tput", "raw"), ("tput", "raw_callback"))
    }


def test_bench_bus_secure_measures_both_routers() -> None:
    """Through the secure router (TLS, client certificates, the ACL) and the plain one: both
    answer every round trip, as the operator asking an echo supervisor."""
    out = subprocess.run(
        [sys.executable, "-m", "triplebus.cli", "bench", "bus", "--secure", "--json",
         "--pings", "20"],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    figures = json.loads(out.stdout)
    for kind in ("plain", "secure"):
        assert 0 < figures[kind]["p50_us"] <= figures[kind]["p99_us"]
    assert figures["pings"] == 20 and figures["secure_over_plain_p50"] > 0


def test_bench_failover_reroutes_every_killed_request() -> None:
    """The instance holding the request is killed; the node's own failover sends it to the
    other one, which answers (the benchmark checks who answered)."""
    out = subprocess.run(
        [sys.executable, "-m", "triplebus.cli", "bench", "failover", "--rounds", "2", "--json"],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    figures = json.loads(out.stdout)
    assert figures["rounds"] == 2
    assert 0 < figures["detect_ms"]["p50"] <= figures["reroute_ms"]["p50"]
