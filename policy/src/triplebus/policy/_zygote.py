"""The zygote: a warmed interpreter inside the sandbox that forks one policy process per program.

Started by the sim worker (`triplebus.services.sim._isolation`) already inside its own PID,
mount, network, IPC and UTS namespaces, on a read-only view of the filesystem, as an
unprivileged user without capabilities. It imports numpy and the policy runtime once, builds
the seccomp filter once, and then serves a control socket (fd given in argv):

    {"op": "spawn"} + two fds (program's read end, program's write end)  -> {"pid": N}
    {"op": "reap", "grace": G}  kill the program if it still runs     -> {"status": S,
                                after G s at most, and wait               "killed": K}

Each forked child closes every other fd, sets its rlimits, loads the seccomp filter and runs
exactly one program (`_process.run`); it never returns here. The zygote itself never runs
model-written code, so every program starts from the same clean interpreter state.
"""

from __future__ import annotations

import os
import sys

# Before numpy loads: one BLAS thread (the policy process may not create threads at all).
os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["OMP_NUM_THREADS"] = "1"

import contextlib
import json
import signal
import socket
import time
from typing import Any

from triplebus.policy.seccomp import seccomp_filter

__all__ = ["main"]


def _child(rfd: int, wfd: int, flt: Any) -> None:
    from triplebus.policy import _process

    lo, hi = sorted((rfd, wfd))
    os.closerange(0, lo)
    os.closerange(lo + 1, hi)
    os.closerange(hi + 1, 1 << 16)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
        signal.signal(sig, signal.SIG_DFL)
    _process.run(rfd, wfd, flt.load if flt is not None else lambda: None)


def main() -> None:
    """Entry point: `python -I -S -c ... <json config>` (see `_isolation.zygote_command`)."""
    # The zygote is PID 1 of its namespace: the kernel ignores signals it has no handler for,
    # and Python's own SIGINT handler is the one it would have. No signal is meant for it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    config = json.loads(sys.argv[1])
    ctrl = socket.socket(fileno=int(config["ctrl_fd"]))
    flt = seccomp_filter(config["libs"]) if config.get("seccomp", True) else None
    # Warm everything a program needs, so a fork is all a program costs.
    from triplebus.policy import _facade, _process  # noqa: F401

    _facade.make_numpy()
    ctrl.sendall(json.dumps({"ready": True, "pid": os.getpid()}).encode())
    child = 0
    while True:
        msg, fds, _flags, _addr = socket.recv_fds(ctrl, 4096, 2)
        if not msg:
            break  # the worker is gone
        request = json.loads(msg)
        op = request.get("op")
        if op == "spawn" and len(fds) == 2 and not child:
            child = os.fork()
            if child == 0:
                ctrl.close()
                _child(fds[0], fds[1], flt)
            for fd in fds:
                os.close(fd)
            ctrl.sendall(json.dumps({"pid": child}).encode())
        elif op == "reap" and child:
            # Whether it had ended by itself tells the worker whose the exit status is. A
            # process that closed its pipe is given `grace` seconds to finish dying.
            until = time.monotonic() + min(float(request.get("grace", 0.0)), 1.0)
            pid, status = os.waitpid(child, os.WNOHANG)
            while pid == 0 and time.monotonic() < until:
                time.sleep(0.002)
                pid, status = os.waitpid(child, os.WNOHANG)
            killed = pid == 0
            if killed:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(child, signal.SIGKILL)
                _, status = os.waitpid(child, 0)
            child = 0
            reply = {"status": os.waitstatus_to_exitcode(status), "killed": killed}
            ctrl.sendall(json.dumps(reply).encode())
        else:
            for fd in fds:
                os.close(fd)
            ctrl.sendall(json.dumps({"error": f"unexpected {op!r}"}).encode())
    os._exit(0)


if __name__ == "__main__":
    main()
