"""The recorder bench's interleaved latency instrument, with real processes."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from triplebus.schemas import topics
from triplebus.services.recorder import _bench
from triplebus.services.recorder._read import LogReader


def test_interleaved_pings_differ_only_in_what_the_recorder_takes(tmp_path: Path) -> None:
    # The A/B comparison rests on this: the same echo answers both key pairs, and the
    # recorder receives the recorded pairs only.
    n = 150
    rtts = _bench._one_setup("recorder", "peer", n, tmp_path, interleaved=True)
    assert len(rtts["recorded"]) == n and len(rtts["unrecorded"]) == n
    assert all(r > 0 for r in rtts["recorded"] + rtts["unrecorded"])
    keys = Counter(m.topic for m in LogReader(tmp_path / "lat.mcap").messages())
    ping = topics.event(_bench.NS, "cli", "ping").key
    pong = topics.event(_bench.NS, "cli", "pong").key
    assert keys[ping] == keys[pong] == n + _bench._WARMUP_PINGS
    assert not [k for k in keys if k.startswith(_bench._UNRECORDED)]
