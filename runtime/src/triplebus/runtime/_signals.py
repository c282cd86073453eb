"""Stopping on SIGINT/SIGTERM without deadlocking.

A Python signal handler runs on the main thread between two bytecodes, possibly while that
thread is inside `threading.Event.wait()` holding the event's internal lock. A handler that
calls `Event.set()` then waits for a lock its own thread holds, and the process hangs until
SIGKILL (seen with a second Ctrl-C arriving during shutdown). The handler here only writes an
attribute; waiting polls it.
"""

from __future__ import annotations

import signal
import threading
import time

__all__ = ["SignalStop", "stop_on_signals"]

_POLL_S = 0.05


class SignalStop(threading.Event):
    """A `threading.Event` that SIGINT/SIGTERM also set (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__()
        self._signalled = False

    def on_signal(self, _signum: int, _frame: object) -> None:
        self._signalled = True  # no lock: safe in a signal handler

    def is_set(self) -> bool:
        return self._signalled or super().is_set()

    def wait(self, timeout: float | None = None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            left = _POLL_S if deadline is None else min(_POLL_S, deadline - time.monotonic())
            if left <= 0:
                return False
            super().wait(left)
        return True


def stop_on_signals() -> SignalStop:
    """A stop event that SIGINT and SIGTERM set (handlers are installed only on the main
    thread, where Python delivers signals)."""
    stop = SignalStop()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, stop.on_signal)
    return stop
