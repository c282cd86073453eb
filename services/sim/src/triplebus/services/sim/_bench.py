"""Figures for `triplebus bench sim`: what isolating each program costs, and the golden states.

- per program: an empty program through `Sandbox.execute` (check, pre-flight, the worker, a
  fresh policy process forked from the zygote, its rlimits and seccomp filter, `Start` and
  `Done`, the reap);
- per `pri` call: a program making 2,000 `pri.get_current_pose()` calls against one making
  none, per call; beside it the same call made directly on a `RobotAPI` in this process, so
  the difference is what the pipe costs;
- golden states: the final state of every LDIP1_v1 reference program against the digests
  of `triplebus.services.sim.golden`.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence
from typing import Any

__all__ = ["bench_isolation"]

_CALLS = 2000


def _percentile(values: Sequence[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * (len(ordered) - 1) + 0.5))]


def bench_isolation(runs: int = 40) -> dict[str, Any]:
    """Time the isolation of programs and `pri` calls (see the module docstring)."""
    from triplebus.services.sim._api import RobotAPI
    from triplebus.services.sim._executor import Sandbox
    from triplebus.services.sim._scene import load_scene
    from triplebus.services.sim._world import SimWorld

    t0 = time.perf_counter()
    box = Sandbox()
    box.start()
    startup = time.perf_counter() - t0
    try:
        if box.refusal:
            return {"refusal": box.refusal}
        box.execute("x = 1")  # warm: the first program builds the scene's state once
        empty = []
        for _ in range(runs):
            out = box.execute("x = 1")
            if not out.ok:  # a figure of failures would be no figure at all
                raise RuntimeError(
                    f"an empty program failed: {out.error_kind}: {out.error_message}"
                )
            empty.append(out.wall_time_s)
        calls = f"for i in range({_CALLS}):\n    pri.get_current_pose()\n"
        many = []
        for _ in range(5):
            out = box.execute(calls, timeout_s=60)
            if not out.ok:
                raise RuntimeError(f"the call loop failed: {out.error_kind}: {out.error_message}")
            many.append(out.wall_time_s)
        isolation = box.isolation
    finally:
        box.close()
    world = SimWorld(load_scene("observable"))
    try:
        api = RobotAPI(world, max_calls=0)
        direct = []
        for _ in range(5):
            t = time.perf_counter()
            for _ in range(_CALLS):
                api.get_current_pose()
            direct.append(time.perf_counter() - t)
    finally:
        world.close()
    per_call = (statistics.median(many) - statistics.median(empty)) / _CALLS
    per_direct = statistics.median(direct) / _CALLS
    return {
        "isolation": isolation,
        "worker_startup_s": startup,
        "program_ms_p50": 1e3 * statistics.median(empty),
        "program_ms_p95": 1e3 * _percentile(empty, 0.95),
        "call_ms": 1e3 * per_call,
        "call_direct_ms": 1e3 * per_direct,
        "call_overhead_ms": 1e3 * (per_call - per_direct),
        "runs": runs,
        "calls": _CALLS,
    }
