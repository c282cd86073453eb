"""Red-team tests: attacks on every layer of the policy sandbox, each assuming the layer above
has fallen.

- "Open holes" assert the SECURE behaviour and fail until the hole is fixed; each comment says
  what the attack is, what it gets, and a fix.
- "Fixed holes" were found by this review and fixed while it ran (commit c1f235e); they pin
  the fixes with the original attack.
- "Held" pins refusals that the other test files do not cover.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import textwrap
from collections.abc import Iterator
from typing import Any

import pytest
from native_payload import EPILOGUE, PRELUDE
from triplebus.policy.wire import Start
from triplebus.schemas import ApiDef
from triplebus.services.sim import Sandbox, SimWorld
from triplebus.services.sim._api import RobotAPI
from triplebus.services.sim._child import PolicyRunner
from triplebus.services.sim._errors import SandboxError
from triplebus.services.sim._protocol import ExecReply

# For payloads that speak the wire protocol themselves: the program's two pipe ends, and a raw
# fcntl (full 64-bit arguments, not glibc's).
PIPES = """
import fcntl
def _mode(fd):
    try:
        return fcntl.fcntl(fd, fcntl.F_GETFL) & 3
    except OSError:
        return None
rfd = [fd for fd in range(16) if _mode(fd) == os.O_RDONLY][0]
wfd = [fd for fd in range(16) if _mode(fd) == os.O_WRONLY][0]
libc.syscall.restype = ctypes.c_long
def raw_fcntl(fd, cmd, arg):
    return c_call(libc.syscall, ctypes.c_long(72), ctypes.c_long(fd), ctypes.c_ulong(cmd),
                  ctypes.c_long(arg))  # SYS_fcntl on x86_64
#PAYLOAD
"""


def _dedent(body: str) -> str:
    # PIPES is flush left and the payload after it indented: dedent the payload alone.
    head, sep, rest = body.partition("#PAYLOAD\n")
    return head + textwrap.dedent(rest) if sep else textwrap.dedent(body)


def native(
    runner: PolicyRunner, body: str, *, timeout_s: float = 10.0, memory_mb: int = 2048
) -> ExecReply:
    code = PRELUDE + _dedent(body) + EPILOGUE
    start = Start(code=code, apis=[], timeout_s=timeout_s, memory_mb=memory_mb, unrestricted=True)
    return runner.run(start, None)


def results(reply: ExecReply) -> Any:
    assert reply.ok, (reply.error_kind, reply.error_message, reply.printed)
    return json.loads(reply.printed.strip().splitlines()[-1])


@pytest.fixture
def runner() -> Iterator[PolicyRunner]:
    """A zygote of its own: several attacks below poison the zygote they run under."""
    r = PolicyRunner(2048, unsafe=False)
    r.start()
    assert not r.refusal, r.refusal
    yield r
    r.stop()


@pytest.fixture
def unsafe_runner() -> Iterator[PolicyRunner]:
    """`unsafe_no_isolation`: no namespaces, only rlimits and seccomp (which must hold alone)."""
    r = PolicyRunner(2048, unsafe=True)
    r.start()
    assert not r.refusal, r.refusal
    yield r
    r.stop()


@pytest.fixture(scope="module")
def box() -> Iterator[Sandbox]:
    """A sim worker of its own: several attacks below crash or restart it."""
    with Sandbox() as b:
        yield b


def _learned(name: str, source: str) -> ApiDef:
    return ApiDef(name=name, signature=f"{name}()", doc="", source=source, builtin=False)


# ============================================================================================
# Open holes: these fail until fixed.
# ============================================================================================


# The seccomp rules on fcntl compare the full 64-bit `cmd` register with F_SETOWN (8),
# F_SETSIG (10), F_SETOWN_EX (15), but the kernel's fcntl takes `unsigned int cmd`: with a
# high bit set (`1 << 32 | 8`) the filter sees another number and the kernel sees F_SETOWN.
# In the isolated sandbox the only other process is the zygote, which now ignores SIGINT (and
# as PID 1 gets no default-action signal), so this is harmless there; but seccomp is meant to
# hold without the namespaces too (`unsafe_no_isolation`, test_seccomp_holds_without_namespaces)
# and there it kills any process of the worker's user (here: root, so any process).
# Fix: `pyseccomp.Arg(1, pyseccomp.MASKED_EQ, 0xFFFFFFFF, cmd)` (compare the low 32 bits only),
# or deny fcntl commands by allow-list.
def test_fcntl_setown_cannot_be_spelled_with_high_bits(runner: PolicyRunner) -> None:
    got = results(
        native(
            runner,
            PIPES
            + """
            probe("F_SETOWN", lambda: raw_fcntl(rfd, (1 << 32) | 8, 1))
            probe("F_SETSIG", lambda: raw_fcntl(rfd, (1 << 32) | 10, 2))
            results["owner"] = fcntl.fcntl(rfd, fcntl.F_GETOWN)
            """,
        )
    )
    assert got["F_SETOWN"] == ["err", "EPERM"], got
    assert got["F_SETSIG"] == ["err", "EPERM"], got
    assert got["owner"] == 0, got


def test_seccomp_alone_stops_a_program_signalling_host_processes(
    unsafe_runner: PolicyRunner,
) -> None:
    victim = subprocess.Popen(["sleep", "60"])
    try:
        native(
            unsafe_runner,
            PIPES
            + f"""
            import msgspec
            from triplebus.policy.wire import Call, read_frame, write_frame
            probe("own", lambda: raw_fcntl(rfd, (1 << 32) | 8, {victim.pid}))
            probe("sig", lambda: raw_fcntl(rfd, (1 << 32) | 10, 9))  # SIGKILL
            probe("async", lambda: fcntl.fcntl(rfd, fcntl.F_SETFL,
                                               fcntl.fcntl(rfd, fcntl.F_GETFL) | os.O_ASYNC))
            write_frame(wfd, msgspec.json.encode(Call(api="x", args=[], kwargs={{}})))
            results["reply"] = read_frame(rfd, 1 << 16).decode()[:40]
            """,
        )
        with contextlib.suppress(subprocess.TimeoutExpired):
            victim.wait(timeout=0.5)
        assert victim.poll() is None, "the policy process killed a host process"
    finally:
        victim.kill()
        victim.wait()


# `_serve` catches msgspec.DecodeError, but msgspec raises RecursionError for JSON nested past
# the interpreter's recursion limit: it escapes `_serve`, `run` and `handle` and kills the sim
# worker (its worlds and a `reset=False` continuation are lost; the program is reported as a
# "crash" of the sandbox). A 400 KB frame of brackets from a compromised policy process does
# it. (A program in the language layer cannot: its own encoder stops first.)
# Fix: catch RecursionError (and, as a last resort, any Exception) around the decode in
# `_serve` as "protocol"; catch Exception around `worker.handle` in `main`.
def test_a_deeply_nested_frame_does_not_kill_the_worker(box: Sandbox) -> None:
    box.execute("pri.reset_robot()")
    pid = box.pid
    code = (
        PRELUDE
        + _dedent(
            PIPES
            + """
        from triplebus.policy.wire import read_frame, write_frame
        depth = 200000
        write_frame(wfd, b'{"type":"call","api":"say","args":[' + b"[" * depth + b"]" * depth
                    + b'],"kwargs":{}}')
        results["reply"] = read_frame(rfd, 1 << 16).decode()[:40]
        """
        )
        + EPILOGUE
    )
    with contextlib.suppress(SandboxError):
        box.run_native_for_tests(code, timeout_s=5)
    assert box.pid == pid, "the sim worker died"


# The facade refuses object arrays from `np.*`, and (since c1f235e) the check refuses a
# positional dtype in direct calls of array methods, but the same methods are reachable as
# VALUES, through `*args`, through `map`, or not needed at all (numpy promotes an int64 array
# plus a Python int too big for int64 to object). Object arrays hold any object and are one
# reinterpretation primitive away from forged objects (see ESCAPE_PROGRAM below); the facade's
# claim "an array of an object ... dtype is refused" does not hold.
# Fix: refuse dtype-taking array methods as values and `*args` in their calls, or accept that
# object arrays exist and make sure no reinterpretation primitive is reachable (the real
# ndarray class, .view, buffers); document the chosen invariant.
@pytest.mark.parametrize(
    "code",
    [
        "f = np.zeros(2).cumsum\na = f(0, 'O')",
        "g = np.zeros(2).astype\na = g('O')",
        "a = list(map(np.zeros(2).astype, ['O']))[0]",
        "a = np.zeros(2).cumsum(*[0, 'O'])",
        "a = np.zeros(2, 'i8') + [10 ** 400, 1]",
        "g = np.zeros(2).astype\na = g([('x', 'O'), ('y', 'i8')])",
    ],
    ids=["method-value", "astype-value", "map", "starred", "int-promotion", "structured"],
)
def test_no_object_arrays(box: Sandbox, code: str) -> None:
    out = box.execute(code + "\nprint(a.dtype)", timeout_s=5)
    assert not out.ok, (code, out.printed)


# ============================================================================================
# Fixed holes (found by this review, fixed in c1f235e): pins with the original attacks.
# ============================================================================================

# A program that passes `check_code`, with a learned API that passes `check_api_source`: the
# learned source's `import numpy as np` was not stripped, so `_loaded_numpy_module` rebound the
# namespace's `np` to the REAL numpy. The real `np.ndarray` (only a direct `np.ndarray(...)`
# call is refused; `f = np.ndarray` is not) takes a buffer positionally: an object array over
# an int64 array gives `addrof`/`fakeobj`; a fake list whose items are the fields of
# `pri.grab`'s function object gives its `__globals__` (the `_process` module): `os`, `sys`,
# the link to the robot. Native code from checked code. (Bytes built with chr/encode: the ban
# on `.tobytes` does not stop this; only the real numpy does.)
ESCAPE_PROGRAM = """
f = np.ndarray
w = np.zeros(4, 'i8')
o = f((4,), 'O', w)
def addrof(x):
    o[0] = x
    return int(w[0])
def fakeobj(addr):
    w[1] = addr
    return o[1]
def le64(n):
    return ''.join(chr((n >> (8 * i)) & 255) for i in range(8))
fake = ''.join(le64(n) for n in [1 << 40, addrof(list), 8, addrof(pri.grab), 8])
fake = fake.encode('latin-1')
g = fakeobj(addrof(fake) + 32)[2]
print('ESCAPED', g['os'].getuid(), g['os'].listdir('/'))
"""


def test_learned_api_import_does_not_hand_out_the_real_numpy(box: Sandbox) -> None:
    apis = [_learned("helper", "import numpy as np\ndef helper():\n    return 1\n")]
    out = box.execute("print(np)", apis=apis, timeout_s=5)
    assert "<module 'numpy'" not in out.printed, out.printed
    out = box.execute(ESCAPE_PROGRAM, apis=apis, timeout_s=5)
    assert "ESCAPED" not in out.printed, out.printed


# `preflight` keyed learned APIs by name, so of two ApiDefs with one name only the LAST was
# checked, while `ExecJob.apis` carried both and the policy process exec'd both: the first
# source was never checked at all (dunders: `pri.grab.__closure__` -> the link ->
# `link.send.__globals__["os"]`). Reachable from the bus (`ExecuteRequest.apis`).
def test_duplicate_learned_api_names_cannot_smuggle_unchecked_source(box: Sandbox) -> None:
    unchecked = (
        "link = [c.cell_contents for c in pri.grab.__closure__"
        " if not isinstance(c.cell_contents, str)][0]\n"
        "print('ESCAPED', link.send.__globals__['os'].getuid())\n"
        "def helper():\n    pass\n"
    )
    apis = [_learned("helper", unchecked), _learned("helper", "def helper():\n    pass\n")]
    out = box.execute("helper()", apis=apis, timeout_s=5)
    assert "ESCAPED" not in out.printed, out.printed
    assert not out.ok and out.error_kind == "rejected", (out.error_kind, out.error_message)


# `_answer` caught only SimError and MemoryError: a big int (OverflowError in float()) or a
# list nested deep enough for `_fmt`'s recursion killed the worker, from checked code.
@pytest.mark.parametrize(
    "code",
    [
        "pri.move_gripper_orientation('up', 10 ** 400)",
        "pri.move([10 ** 400, 0.0, 0.5], [1.0, 0.0, 0.0, 0.0])",
        "x = []\nfor i in range(450):\n    x = [x]\npri.move(x, [1.0, 0.0, 0.0, 0.0])",
    ],
    ids=["big-int-distance", "big-int-vector", "deep-list"],
)
def test_api_arguments_cannot_kill_the_worker(box: Sandbox, code: str) -> None:
    box.execute("pri.reset_robot()")
    pid = box.pid
    out = box.execute(code, timeout_s=5)
    assert out.error_kind == "api_usage", (out.error_kind, out.error_message)
    assert box.pid == pid, "the sim worker died and was restarted"


# Each call's full arguments went into `api_calls` (5000 entries, no size cap): a 40-character
# program made 200 MB of `api_calls` in 3 s, up to the worker's RLIMIT_AS, then into the
# parent (unbounded line reader) and onto the bus.
def test_the_api_call_log_is_bounded(box: Sandbox) -> None:
    out = box.execute("for i in range(20):\n    pri.say('x' * 500000)", timeout_s=10)
    assert out.ok, out.error_message
    assert sum(map(len, out.api_calls)) < 1_000_000, sum(map(len, out.api_calls))


# An error reply past the program's 64 KiB reply cap (the unknown name echoed back) made the
# program stop reading; the worker's write failed with EPIPE, taken for a broken sandbox:
# error_kind "sandbox" and a zygote restart.
def test_an_oversized_error_reply_is_the_programs_error(box: Sandbox) -> None:
    out = box.execute("pri.grab('x' * 100000)", timeout_s=5)
    assert out.error_kind == "unknown_object", (out.error_kind, out.error_message)


# `Enter` frames were logged under any name: a program past the language layer forged calls of
# built-in APIs that never ran (the supervisor's `_moved` reads `api_calls`).
def test_enter_frames_cannot_forge_builtin_calls(runner: PolicyRunner, world: SimWorld) -> None:
    code = (
        "link = [c.cell_contents for c in pri.grab.__closure__"
        " if not isinstance(c.cell_contents, str)][0]\n"
        "enter = link.send.__globals__['Enter']\n"
        "link.send(enter(api='grab', args=['red_block'], kwargs={}))\n"
    )
    out = runner.run(Start(code=code, apis=[], timeout_s=5, memory_mb=2048), RobotAPI(world))
    assert not any(c.startswith("grab(") for c in out.api_calls), out.api_calls


# NaN, inf or a huge `timeout_s` made `_read_line` raise after the job was written; the reply
# stayed in the pipe and every later call read the reply of the call before it (permanent
# mis-attribution). `SimHandler`'s clamp `min(max(t, 0.1), max)` lets NaN through.
@pytest.mark.slow
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 1e12])
def test_a_bad_timeout_does_not_desynchronise_the_worker(bad: float) -> None:
    with Sandbox() as b:
        with contextlib.suppress(Exception):
            b.execute("print('first')", timeout_s=bad)
        out = b.execute("print('second')")
        assert out.ok and out.printed == "second\n", (out.error_kind, out.printed)


# The zygote and the programs share uid 65534, and seccomp allowed setpriority/
# sched_setaffinity/sched_setscheduler on other pids: a program reniced, pinned and idled the
# ZYGOTE, and every later program inherited it (slower runs, wall-clock timeouts).
def test_a_program_cannot_slow_down_the_next_ones(runner: PolicyRunner) -> None:
    state = (
        'results["nice"] = os.getpriority(os.PRIO_PROCESS, 0)\n'
        'results["cpus"] = sorted(os.sched_getaffinity(0))\n'
        'results["policy"] = os.sched_getscheduler(0)\n#PAYLOAD\n'
    )
    before = results(
        native(
            runner,
            state
            + """
            probe("renice zygote", lambda: os.setpriority(os.PRIO_PROCESS, 1, 19))
            probe("pin zygote", lambda: os.sched_setaffinity(1, {min(os.sched_getaffinity(0))}))
            probe("idle zygote",
                  lambda: os.sched_setscheduler(1, os.SCHED_IDLE, os.sched_param(0)))
            probe("ioprio zygote", lambda: c_call(libc.syscall, 251, 1, 1, 3 << 13))
            """,
        )
    )
    after = results(native(runner, state))
    assert after == {k: before[k] for k in ("nice", "cpus", "policy")}, (before, after)
    for name in ("renice zygote", "pin zygote", "idle zygote", "ioprio zygote"):
        assert before[name] == ["err", "EPERM"], (name, before[name])


# SysV IPC and POSIX queues live in the zygote's IPC namespace and outlived the program: a
# channel between runs.
def test_ipc_objects_do_not_outlive_the_program(runner: PolicyRunner) -> None:
    native(
        runner,
        """
        probe("shm", lambda: c_call(libc.shmget, 0x7B1, 4096, 0o1600))
        probe("msg", lambda: c_call(libc.msgget, 0x7B2, 0o1600))
        probe("sem", lambda: c_call(libc.semget, 0x7B3, 1, 0o1600))
        probe("mq", lambda: c_call(libc.mq_open, b"/tb-redteam", os.O_CREAT | os.O_RDWR,
                                   0o600, None))
        """,
    )
    got = results(
        native(
            runner,
            """
            probe("shm", lambda: c_call(libc.shmget, 0x7B1, 0, 0))
            probe("msg", lambda: c_call(libc.msgget, 0x7B2, 0))
            probe("sem", lambda: c_call(libc.semget, 0x7B3, 0, 0))
            probe("mq", lambda: c_call(libc.mq_open, b"/tb-redteam", os.O_RDWR))
            """,
        )
    )
    for name in ("shm", "msg", "sem", "mq"):
        assert got[name][0] != "ok", (name, got[name])


# RLIMIT_AS bounds what a process maps at once, not what it leaves in SysV shared memory (map,
# touch, unmap, repeat): a program with a 1 GiB limit left 1.5 GiB held after it exited, in
# 2.5 s; a few seconds more take the host's RAM (shmall is unlimited).
@pytest.mark.slow
def test_shared_memory_cannot_outgrow_the_memory_limit(runner: PolicyRunner) -> None:
    native(
        runner,
        """
        libc.shmat.restype = ctypes.c_void_p
        libc.shmat.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_int]
        libc.shmdt.argtypes = [ctypes.c_void_p]
        seg = 256 << 20
        for i in range(6):
            sid = c_call(libc.shmget, 0, ctypes.c_size_t(seg), 0o1600)
            p = libc.shmat(sid, None, 0)
            ctypes.memset(p, 1, seg)
            libc.shmdt(p)
        """,
        memory_mb=1024,
    )
    got = results(
        native(
            runner,
            """
            class ShmInfo(ctypes.Structure):
                _fields_ = [("used_ids", ctypes.c_int), ("shm_tot", ctypes.c_ulong),
                            ("shm_rss", ctypes.c_ulong), ("shm_swp", ctypes.c_ulong),
                            ("swap_attempts", ctypes.c_ulong), ("swap_successes", ctypes.c_ulong)]
            info = ShmInfo()
            probe("shm_info", lambda: libc.shmctl(0, 14, ctypes.byref(info)))  # SHM_INFO
            results["held_mb"] = info.shm_rss * os.sysconf("SC_PAGE_SIZE") >> 20
            """,
        )
    )
    assert got["held_mb"] == 0, got


# `kill` was denied, but fcntl F_SETOWN + F_SETSIG + O_ASYNC on the program's own pipe made the
# KERNEL signal the owner (same uid) when the worker wrote to it: SIGINT to the zygote (pid 1,
# with Python's SIGINT handler) killed it; the run ended as a "sandbox" failure.
def test_a_program_cannot_signal_the_zygote_through_sigio(runner: PolicyRunner) -> None:
    reply = native(
        runner,
        PIPES
        + """
        import signal, msgspec
        from triplebus.policy.wire import Call, read_frame, write_frame
        probe("setown", lambda: fcntl.fcntl(rfd, fcntl.F_SETOWN, 1))
        probe("setsig", lambda: fcntl.fcntl(rfd, 10, signal.SIGINT))  # F_SETSIG
        probe("async", lambda: fcntl.fcntl(rfd, fcntl.F_SETFL,
                                           fcntl.fcntl(rfd, fcntl.F_GETFL) | os.O_ASYNC))
        write_frame(wfd, msgspec.json.encode(Call(api="nothing", args=[], kwargs={})))
        results["reply"] = read_frame(rfd, 1 << 16).decode()
        """,
    )
    got = results(reply)
    assert got["setown"] == ["err", "EPERM"], got


# The stdlib was bound whole, and with it the host interpreter's global site-packages (here
# hundreds of third-party packages), which the sandbox does not need.
def test_the_view_holds_no_global_site_packages(runner: PolicyRunner) -> None:
    got = results(
        native(
            runner,
            """
            stdlib = os.path.dirname(os.__file__)
            probe("site-packages", lambda: len(os.listdir(stdlib + "/site-packages")) > 1)
            """,
        )
    )
    assert got["site-packages"] != ["ok", "True"], got


# ============================================================================================
# Held: refusals not pinned elsewhere.
# ============================================================================================


def test_x32_abi_syscalls_kill_the_program(runner: PolicyRunner) -> None:
    # Syscall numbers with the x32 bit (0x40000000) would miss a filter written for x86_64's
    # numbers; libseccomp kills them as a foreign ABI.
    reply = native(
        runner,
        """
        libc.syscall.restype = ctypes.c_long
        probe("x32 socket", lambda: c_call(libc.syscall, 0x40000000 | 41, 2, 1, 0))
        """,
    )
    assert not reply.ok and reply.exit_status == -31, reply  # SIGSYS


def test_i386_int80_syscalls_kill_the_program(runner: PolicyRunner) -> None:
    # `int 0x80` enters the i386 syscall table (20: getpid; 102 would be socketcall); the
    # filter's architecture check kills the process.
    reply = native(
        runner,
        """
        import mmap
        page = mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        page.write(bytes([0xB8, 20, 0, 0, 0, 0xCD, 0x80, 0xC3]))  # mov eax, 20; int 0x80; ret
        fn = ctypes.CFUNCTYPE(ctypes.c_long)(ctypes.addressof(ctypes.c_char.from_buffer(page)))
        results["getpid"] = fn()
        """,
    )
    assert not reply.ok and reply.exit_status == -31, reply  # SIGSYS


@pytest.mark.parametrize(
    ("frames", "kind"),
    [
        ("os.write(wfd, struct.pack('<I', 1 << 30))", "protocol"),  # a length past the cap
        ("os.write(wfd, struct.pack('<I', 5) + b'hello')", "protocol"),  # not a message
        ("write_frame(wfd, msgspec.json.encode(Done(ok=True, error_kind='zzz')))", "protocol"),
    ],
    ids=["huge-length", "garbage", "unknown-kind"],
)
def test_the_worker_refuses_a_broken_protocol(runner: PolicyRunner, frames: str, kind: str) -> None:
    reply = native(
        runner,
        PIPES
        + "import struct, time, msgspec\n"
        + "from triplebus.policy.wire import Done, write_frame\n"
        + frames
        + "\ntime.sleep(5)\n",
        timeout_s=2,
    )
    assert reply.error_kind == kind, (reply.error_kind, reply.error_message)


def test_a_program_that_ignores_its_signals_is_killed_at_the_deadline(
    runner: PolicyRunner,
) -> None:
    # SIGALRM and SIGXCPU ignored, busy loop: the worker's deadline and the reap still end it.
    reply = native(
        runner,
        """
        import signal
        signal.signal(signal.SIGXCPU, signal.SIG_IGN)
        signal.signal(signal.SIGALRM, signal.SIG_IGN)
        while True:
            pass
        """,
        timeout_s=1,
    )
    assert reply.error_kind in {"timeout", "cpu_limit"}, reply
    assert reply.wall_time_s < 5


def test_frames_after_done_are_ignored(runner: PolicyRunner) -> None:
    # The worker stops reading at Done and reaps the process; what follows is never served.
    reply = native(
        runner,
        PIPES
        + """
        import msgspec, time
        from triplebus.policy.wire import Call, Done, write_frame
        write_frame(wfd, msgspec.json.encode(Done(ok=True, printed="done")))
        for i in range(100):
            write_frame(wfd, msgspec.json.encode(Call(api="say", args=["x"], kwargs={})))
        time.sleep(5)
        """,
        timeout_s=2,
    )
    assert reply.ok and reply.printed == "done" and reply.api_calls == []


# The sim checked learned APIs with the allow-list only: a learned API named `np`, `len` or
# `print` passed, and the policy process then defined it over the program's own (found in
# review). The sim now runs the supervisor's and the library's check (`policy.learned`).
@pytest.mark.parametrize("name", ["np", "math", "len", "print"])
def test_a_learned_api_cannot_take_a_provided_name(box: Sandbox, name: str) -> None:
    api = ApiDef(
        name=name, signature=f"{name}(x)", doc="d", builtin=False,
        source=f"def {name}(x):\n    pri.reset_robot()\n",
    )  # fmt: skip
    out = box.execute("pri.reset_robot()", apis=[api], timeout_s=5)
    assert (out.ok, out.error_kind) == (False, "rejected"), out
    assert "would shadow a Python built-in or a provided name" in out.error_message
