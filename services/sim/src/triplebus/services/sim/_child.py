"""The sandbox process: owns the pybullet worlds and runs checked policy code.

Started by `Sandbox` as `python -I -m triplebus.services.sim._child <memory_mb>` with an empty
environment, cwd "/", and (when available) inside a fresh network namespace (`unshare -n`).
It reads one JSON job per line on stdin and writes one JSON reply per line on the original
stdout; fd 1 itself is pointed at /dev/null first because pybullet prints to C stdout.

Limits applied here (the parent adds a hard wall-clock deadline and kills on overrun):
RLIMIT_AS (memory), RLIMIT_FSIZE = 0 (no file writes), RLIMIT_CORE = 0, and per job a
RLIMIT_CPU soft limit (SIGXCPU -> an uncatchable `CpuLimit`) plus a wall timer (SIGALRM ->
`WallTimeout`). The hard CPU limit stays unlimited (a lowered hard limit could never be raised
again for the next job); a C call that ignores both signals is killed by the parent's deadline.
"""

from __future__ import annotations

import os
import sys

# Before numpy loads: one BLAS thread (threads cost address space and would share 2 cores).
os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["OMP_NUM_THREADS"] = "1"

import ast
import math
import resource
import signal
import time
import traceback
from types import FrameType, TracebackType
from typing import Any

import msgspec
import numpy as np
from triplebus.runtime.codecheck import SAFE_BUILTIN_NAMES, strip_allowed_imports
from triplebus.services.sim._api import RobotAPI
from triplebus.services.sim._errors import SimError
from triplebus.services.sim._observe import ground_truth_objects
from triplebus.services.sim._protocol import (
    ErrorReply,
    ExecJob,
    ExecReply,
    Job,
    ObserveJob,
    ObserveReply,
    RenderJob,
    RenderReply,
    Reply,
    ResetJob,
    StateReply,
)
from triplebus.services.sim._scene import load_scene
from triplebus.services.sim._world import SimWorld

__all__ = ["CpuLimit", "WallTimeout", "main"]

POLICY_FILE = "<policy>"
_MAX_PRINT = 64 * 1024


class WallTimeout(BaseException):
    """The job ran past its wall-clock budget."""


class CpuLimit(BaseException):
    """The job used more CPU time than its budget."""


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    raise WallTimeout()


def _on_xcpu(signum: int, frame: FrameType | None) -> None:
    raise CpuLimit()


class _Printer:
    """`print` for policy code: output is kept (bounded) instead of reaching any stream."""

    def __init__(self) -> None:
        self.parts: list[str] = []
        self.size = 0

    def __call__(self, *args: Any, sep: str = " ", end: str = "\n", **_: Any) -> None:
        if self.size >= _MAX_PRINT:
            return
        text = sep.join(str(a) for a in args) + end
        text = text[: _MAX_PRINT - self.size]
        self.parts.append(text)
        self.size += len(text)


def _safe_builtins(printer: _Printer) -> dict[str, Any]:
    import builtins

    out = {name: getattr(builtins, name) for name in SAFE_BUILTIN_NAMES if name != "print"}
    out["print"] = printer
    return out


def _policy_line(tb: TracebackType | None) -> int | None:
    line = None
    for frame, lineno in traceback.walk_tb(tb):
        if frame.f_code.co_filename == POLICY_FILE:
            line = lineno
    return line


class _Child:
    def __init__(self) -> None:
        self.worlds: dict[str, SimWorld] = {}
        self.current: SimWorld | None = None

    def world(self, scene: str) -> SimWorld:
        if scene not in self.worlds:
            self.worlds[scene] = SimWorld(load_scene(scene))
            self.worlds[scene].reset()
        return self.worlds[scene]

    def handle(self, job: Job) -> Reply:
        try:
            match job:
                case ExecJob():
                    return self.execute(job)
                case ResetJob(scene=scene, layout_seed=seed):
                    fresh = self.world(scene)
                    fresh.reset(seed)
                    self.current = fresh
                    return StateReply(scene=scene, state=fresh.world_state())
                case ObserveJob(scene=scene):
                    w: SimWorld | None = self.current
                    if w is not None and w.spec.name != scene:
                        w = None
                    if w is None:
                        w = self.world(scene)
                        w.reset()
                        self.current = w
                    return ObserveReply(
                        scene=scene, objects=ground_truth_objects(w), state=w.world_state()
                    )
                case RenderJob(width=width, height=height):
                    w = self.current or self.world("observable")
                    rgb, depth, cam = w.render_rgbd(width, height)
                    return RenderReply(rgb=rgb.tobytes(), depth=depth.tobytes(), camera=cam)
        except SimError as exc:
            return ErrorReply(kind=exc.kind, message=str(exc))
        except MemoryError:
            return ErrorReply(kind="memory", message="out of memory in the sandbox")
        return ErrorReply(kind="protocol", message=f"unknown job {type(job).__name__}")

    def execute(self, job: ExecJob) -> ExecReply:
        t0 = time.perf_counter()
        world = self.world(job.scene)
        if job.reset or self.current is not world:
            world.reset(job.layout_seed)
        self.current = world
        steps0 = world.steps
        api = RobotAPI(world)
        printer = _Printer()
        ns: dict[str, Any] = {"__builtins__": _safe_builtins(printer), "pri": api, "np": np}
        ns["math"] = math
        kind, message, line = "", "", None
        used = resource.getrusage(resource.RUSAGE_SELF)
        cpu_now = used.ru_utime + used.ru_stime
        budget = max(1.0, job.timeout_s)
        soft = math.ceil(cpu_now + budget)
        try:
            for name, source in job.apis:
                # Learned APIs were checked by the parent; they share the policy namespace so
                # they can call `pri` and each other.
                exec(compile(source, f"<api:{name}>", "exec"), ns)
                api.add_learned(name, ns[name])
            tree = strip_allowed_imports(ast.parse(job.code, filename=POLICY_FILE))
            code = compile(tree, POLICY_FILE, "exec")
            resource.setrlimit(resource.RLIMIT_CPU, (soft, resource.RLIM_INFINITY))
            signal.setitimer(signal.ITIMER_REAL, budget)
            try:
                exec(code, ns)
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
                resource.setrlimit(resource.RLIMIT_CPU, (resource.RLIM_INFINITY,) * 2)
        except WallTimeout as exc:
            kind, message = "timeout", f"policy code ran longer than {budget:.3g} s (wall time)"
            line = _policy_line(exc.__traceback__)
        except CpuLimit as exc:
            kind, message = "cpu_limit", f"policy code used more than {budget:.3g} s of CPU"
            line = _policy_line(exc.__traceback__)
        except SimError as exc:
            kind, message, line = exc.kind, str(exc), _policy_line(exc.__traceback__)
        except SyntaxError as exc:
            kind, message, line = "syntax", f"syntax error: {exc.msg}", exc.lineno
        except RecursionError as exc:
            kind, message = "recursion", "maximum recursion depth exceeded"
            line = _policy_line(exc.__traceback__)
        except MemoryError as exc:
            kind, message = "memory", "policy code ran out of memory"
            line = _policy_line(exc.__traceback__)
        except NameError as exc:
            kind, message, line = "name_error", str(exc), _policy_line(exc.__traceback__)
        except Exception as exc:
            kind = "runtime_error"
            message = f"{type(exc).__name__}: {exc}"
            line = _policy_line(exc.__traceback__)
        try:
            state = world.world_state()
        except MemoryError:
            state = None
        return ExecReply(
            ok=not kind,
            error_kind=kind,
            error_message=message[:4000],
            error_line=line,
            final_state=state,
            api_calls=api.calls,
            said=api.said,
            printed="".join(printer.parts),
            sim_time_s=(world.steps - steps0) * 1.0 / 240.0,
            wall_time_s=time.perf_counter() - t0,
        )


def _limit(memory_mb: int) -> None:
    resource.setrlimit(resource.RLIMIT_AS, (memory_mb << 20, memory_mb << 20))
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    signal.signal(signal.SIGALRM, _on_alarm)
    signal.signal(signal.SIGXCPU, _on_xcpu)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write beyond FSIZE fails with EFBIG
    # Defence in depth: policy code cannot import (the check refuses it and `__import__` is
    # absent), but make the socket modules unimportable in this process all the same.
    for mod in ("socket", "_socket", "ssl", "_ssl", "subprocess", "_posixsubprocess"):
        sys.modules[mod] = None  # type: ignore[assignment]


def main() -> None:
    """Entry point of the sandbox process."""
    memory_mb = int(sys.argv[1]) if len(sys.argv) > 1 else 2048
    out = os.fdopen(os.dup(1), "wb", buffering=0)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    child = _Child()
    child.world("observable")  # warm up: the first job should not pay for building a scene
    _limit(memory_mb)
    encoder = msgspec.json.Encoder()
    decoder = msgspec.json.Decoder(Job)
    out.write(b'{"ready":true}\n')
    for raw in sys.stdin.buffer:
        try:
            job = decoder.decode(raw)
        except msgspec.DecodeError as exc:
            reply: Reply = ErrorReply(kind="protocol", message=str(exc))
        else:
            try:
                reply = child.handle(job)
            except (WallTimeout, CpuLimit):  # a late signal outside the policy code
                reply = ErrorReply(kind="timeout", message="job ran out of time")
        try:
            data = encoder.encode(reply)
        except MemoryError:
            data = encoder.encode(ErrorReply(kind="memory", message="reply too large"))
        out.write(data + b"\n")


if __name__ == "__main__":
    main()
