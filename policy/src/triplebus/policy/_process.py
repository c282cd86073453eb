"""One policy program, run in a policy process that holds no simulator.

The zygote (`_zygote.py`) forks a process per program and calls `run`. The process reads its
`Start` frame, applies its limits (rlimits, then the seccomp filter), builds the program's
namespace from the facades and a `pri` whose every call is a `Call` frame to the robot, runs
the program and reports how it ended in a `Done` frame. It never sees the world state: the
robot computes the final state, the score and the reply itself, so nothing this process does,
even when compromised, can change them except through the robot API.
"""

from __future__ import annotations

import ast
import math
import os
import resource
import signal
import sys
import traceback
import types
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import Any, NoReturn

import msgspec
import numpy as np
from triplebus.policy._facade import (
    Printer,
    make_math,
    make_numpy,
    policy_array,
    safe_builtins,
)
from triplebus.policy.api import API_RETURNS, BUILTIN_API_NAMES
from triplebus.policy.names import strip_allowed_imports
from triplebus.policy.wire import (
    MAX_MESSAGE,
    MAX_PRINTED,
    Call,
    Done,
    Enter,
    Raise,
    Ret,
    Start,
    numbers,
    read_frame,
    write_frame,
)

__all__ = ["MAX_START_FRAME", "POLICY_FILE", "CpuLimit", "RobotError", "WallTimeout", "run"]

POLICY_FILE = "<policy>"
MAX_START_FRAME = 4 << 20
_MAX_REPLY_FRAME = 64 * 1024


class WallTimeout(BaseException):
    """The program ran past its wall-clock budget (a BaseException: code cannot catch it)."""


class CpuLimit(BaseException):
    """The program used more CPU time than its budget."""


class RobotError(Exception):
    """A robot API call was refused or failed; `kind` is the robot's error kind.

    An `Exception`, as the simulator's own errors are, so `except Exception` in a program
    behaves as it does against the robot directly.
    """

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    raise WallTimeout()


def _on_xcpu(signum: int, frame: FrameType | None) -> None:
    raise CpuLimit()


class _Link:
    """The program's end of the pipe pair to the robot."""

    def __init__(self, rfd: int, wfd: int) -> None:
        self.rfd, self.wfd = rfd, wfd
        self.encode = msgspec.json.Encoder(enc_hook=numbers).encode
        self.decode = msgspec.json.Decoder(Ret | Raise).decode

    def send(self, msg: Call | Enter | Done) -> None:
        write_frame(self.wfd, self.encode(msg))

    def call(self, api: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        try:
            frame = self.encode(Call(api=api, args=list(args), kwargs=kwargs))
        except (TypeError, msgspec.EncodeError) as exc:
            raise RobotError("api_usage", f"pri.{api}: {exc}") from None
        write_frame(self.wfd, frame)
        reply = self.decode(read_frame(self.rfd, _MAX_REPLY_FRAME))
        if isinstance(reply, Raise):
            raise RobotError(reply.kind, reply.message)
        return _rebuild(api, reply.value)


def _rebuild(api: str, value: Any) -> Any:
    kind = API_RETURNS.get(api, "none")
    if kind == "pose":
        pos, quat = value
        return policy_array((np.array(pos, dtype=float), np.array(quat, dtype=float)))
    if kind == "float":
        return float(value)
    return None


def _builtin(link: _Link, api: str) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        if api == "say":  # the robot stores text; what the program passed is shown as str()
            args = tuple(str(a) for a in args)
            kwargs = {k: str(v) for k, v in kwargs.items()}
        return link.call(api, args, kwargs)

    call.__name__ = api
    return call


def _learned(link: _Link, api: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        try:
            link.send(Enter(api=api, args=list(args), kwargs=kwargs))
        except (TypeError, msgspec.EncodeError):
            link.send(Enter(api=api, args=[repr(a) for a in args], kwargs={}))
        return fn(*args, **kwargs)

    call.__name__ = api
    return call


def _policy_line(tb: TracebackType | None) -> int | None:
    line = None
    for frame, lineno in traceback.walk_tb(tb):
        if frame.f_code.co_filename == POLICY_FILE:
            line = lineno
    return line


def _limit(start: Start) -> None:
    budget = max(1.0, start.timeout_s)
    used = resource.getrusage(resource.RUSAGE_SELF)
    soft = math.ceil(used.ru_utime + used.ru_stime + budget)
    memory = start.memory_mb << 20
    resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    resource.setrlimit(resource.RLIMIT_NOFILE, (16, 16))
    # SIGXCPU at the soft limit (a CpuLimit the program cannot catch); SIGKILL one second on.
    resource.setrlimit(resource.RLIMIT_CPU, (soft, soft + 1))
    signal.signal(signal.SIGALRM, _on_alarm)
    signal.signal(signal.SIGXCPU, _on_xcpu)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past FSIZE fails with EFBIG
    signal.setitimer(signal.ITIMER_REAL, budget)


def _namespace(link: _Link, printer: Printer, start: Start) -> dict[str, Any]:
    pri = types.SimpleNamespace(**{api: _builtin(link, api) for api in BUILTIN_API_NAMES})
    ns: dict[str, Any] = {"__builtins__": safe_builtins(printer), "pri": pri}
    ns["np"], ns["math"] = make_numpy(), make_math()
    for name, source in start.apis:
        # Learned APIs (checked by the robot's side before the run) share the program's
        # namespace, so they call `pri` and each other; one of an encapsulated API's name
        # replaces the robot's implementation.
        tree = strip_allowed_imports(ast.parse(source, filename=f"<api:{name}>"))
        exec(compile(tree, f"<api:{name}>", "exec"), ns)
        setattr(pri, name, _learned(link, name, ns[name]))
    return ns


def _execute(link: _Link, start: Start) -> Done:
    printer = Printer(MAX_PRINTED)
    budget = max(1.0, start.timeout_s)
    kind, message, line = "", "", None
    # Every program starts from the same random state on every worker: runs are reproducible.
    np.random.seed(0)
    ns: dict[str, Any] = {}
    try:
        if start.unrestricted:
            ns.update(__builtins__=__builtins__, __name__="__native__", print=printer.print)
            code = compile(start.code, POLICY_FILE, "exec")
        else:
            ns.update(_namespace(link, printer, start))
            tree = strip_allowed_imports(ast.parse(start.code, filename=POLICY_FILE))
            code = compile(tree, POLICY_FILE, "exec")
        exec(code, ns)
    except WallTimeout as exc:
        kind, message = "timeout", f"policy code ran longer than {budget:.3g} s (wall time)"
        line = _policy_line(exc.__traceback__)
    except CpuLimit as exc:
        kind, message = "cpu_limit", f"policy code used more than {budget:.3g} s of CPU"
        line = _policy_line(exc.__traceback__)
    except RobotError as exc:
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
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        # What the program built (a list that took all its memory, say) goes before the
        # report is made, so that there is room to make it.
        ns.clear()
    return Done(
        ok=not kind,
        error_kind=kind,
        error_message=message[:MAX_MESSAGE],
        error_line=line,
        printed=printer.text(),
    )


def run(rfd: int, wfd: int, confine: Callable[[], None]) -> NoReturn:
    """Run one program in this (freshly forked) process, then exit.

    Args:
        rfd: the pipe the robot writes to (`Start`, replies).
        wfd: the pipe the robot reads (calls, `Done`).
        confine: applies the last, irreversible step of isolation (the seccomp filter),
            called after the rlimits are set and before any of the program runs.
    """
    status = 0
    try:
        link = _Link(rfd, wfd)
        start = msgspec.json.decode(read_frame(rfd, MAX_START_FRAME), type=Start)
        _limit(start)
        confine()
        try:
            done = _execute(link, start)
        except (WallTimeout, CpuLimit) as exc:  # the signal came while another was handled
            kind = "timeout" if isinstance(exc, WallTimeout) else "cpu_limit"
            done = Done(ok=False, error_kind=kind, error_message="policy code ran out of time")
        except MemoryError:  # out of memory again while the first one was being handled
            done = Done(
                ok=False, error_kind="memory", error_message="policy code ran out of memory"
            )
        try:
            link.send(done)
        except MemoryError:
            link.send(Done(ok=False, error_kind="memory", error_message="report too large"))
    except BaseException:
        status = 70
    finally:
        sys.stdout = sys.stderr = None
        os._exit(status)
