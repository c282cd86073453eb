"""Progress of a run: per method and overall, the ETA at this session's pace, plain lines
when not on a terminal, rich bars when on one."""

from __future__ import annotations

import io

from rich.console import Console
from triplebus.bench.metrics import Row
from triplebus.bench.progress import Progress, format_eta


def _row(method: str, i: int, success: bool = True) -> Row:
    return Row(
        method=method, run=0, epoch=0, index=i, instruction="t", family="f", level=1,
        outcome="success" if success else "error", executed=True, err=0.0, success=success,
        wall_s=12.5,
    )  # fmt: skip


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_counts_per_method_and_overall_with_an_eta_from_this_session() -> None:
    out = io.StringIO()
    console = Console(file=out, force_terminal=False, width=200)
    clock = Clock()
    # A resumed run: 2 triple-s episodes were done by an earlier session (one succeeded).
    earlier = [_row("triple-s", 0), _row("triple-s", 1, success=False)]
    with Progress(console, {"triple-s": 4, "cfr": 4}, earlier, clock=clock) as bar:
        assert bar.eta_s() is None  # nothing finished in this session yet
        clock.t += 60.0
        bar.add(_row("triple-s", 2))
        # 5 episodes left, 60 s for the one this session finished.
        assert bar.eta_s() == 5 * 60.0
        clock.t += 60.0
        bar.add(_row("cfr", 0, success=False))
        assert bar.eta_s() == 4 * 60.0
        bar.stage("cfr", "run 0: starting processes")
    lines = out.getvalue().splitlines()
    assert lines[0].endswith(
        "triple-s r0 e0 #2 success 12.5 s | triple-s 3/4 SR 66.7% | all 3/8 | ETA 0:05:00"
    )
    assert lines[1].endswith("cfr r0 e0 #0 error 12.5 s | cfr 1/4 SR 0.0% | all 4/8 | ETA 0:04:00")
    assert lines[2].endswith("cfr: run 0: starting processes")


def test_bars_on_a_terminal_and_nothing_when_disabled() -> None:
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120)
    with Progress(console, {"triple-s": 2}, []) as bar:
        bar.stage("triple-s", "run 0 epoch 0: 2 episodes")
        bar.add(_row("triple-s", 0))
        bar.add(_row("triple-s", 1))
    text = out.getvalue()
    assert "2/2" in text and "SR 100.0%" in text and "ETA" in text
    quiet = io.StringIO()
    with Progress(Console(file=quiet), {"cfr": 1}, [], enabled=False) as bar:
        bar.add(_row("cfr", 0))
        bar.stage("cfr", "x")
    assert quiet.getvalue() == "" and bar.done == {"cfr": 1}


def test_format_eta() -> None:
    assert format_eta(None) == "?"
    assert format_eta(3725.4) == "1:02:05"
    assert format_eta(-3) == "0:00:00"
