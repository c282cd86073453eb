"""SIGINT/SIGTERM stop a process without the handler taking a lock."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading

from triplebus.runtime import SignalStop, stop_on_signals


def test_the_handler_takes_no_lock_its_thread_may_hold() -> None:
    stop = SignalStop()
    # A signal can arrive while the main thread is inside wait(), holding the event's own
    # lock; Event.set() there would wait for that lock forever. on_signal must not.
    with stop._cond:  # type: ignore[attr-defined]  # threading.Event's internal condition
        stop.on_signal(signal.SIGINT, None)
    assert stop.is_set() and stop.wait(0)


def test_wait_times_out_and_set_from_a_thread_wakes_it() -> None:
    stop = SignalStop()
    assert stop.wait(0.1) is False
    threading.Timer(0.1, stop.set).start()
    assert stop.wait(10) is True


def test_a_real_sigint_stops_a_waiting_main_thread() -> None:
    code = (
        "import os, signal, threading\n"
        "from triplebus.runtime import stop_on_signals\n"
        "stop = stop_on_signals()\n"
        "threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT)).start()\n"
        "threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT)).start()\n"
        "print(stop.wait(30), flush=True)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "True"


def test_off_the_main_thread_no_handler_is_installed() -> None:
    before = signal.getsignal(signal.SIGTERM)
    box: list[SignalStop] = []
    t = threading.Thread(target=lambda: box.append(stop_on_signals()))
    t.start()
    t.join(10)
    assert box and signal.getsignal(signal.SIGTERM) is before
    assert not box[0].is_set()
