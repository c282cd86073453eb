"""The OS layer on its own: payloads that already run native code inside a policy process.

Every payload here runs with the interpreter's full builtins (imports, `ctypes`), as code that
escaped the static check and the facades could. Each test asserts what the kernel refused.
Tests that take one layer away (no seccomp, or no namespaces) show that the other layer holds
by itself. Nothing here skips: where the kernel lacks a feature, the worker refuses to run
programs, and `test_refuses_to_run_without_isolation` covers that path.
"""

from __future__ import annotations

import json
import os
import socket
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from native_payload import EPILOGUE, PRELUDE
from triplebus.policy.wire import Start
from triplebus.services.sim import Sandbox
from triplebus.services.sim._child import PolicyRunner
from triplebus.services.sim._isolation import SANDBOX_UID, root_entries, zygote_command


def run_payload(runner: PolicyRunner | Sandbox, body: str, timeout_s: float = 10.0) -> Any:
    code = PRELUDE + textwrap.dedent(body) + EPILOGUE
    if isinstance(runner, Sandbox):
        reply = runner.run_native_for_tests(code, timeout_s)
    else:
        start = Start(code=code, apis=[], timeout_s=timeout_s, memory_mb=2048, unrestricted=True)
        reply = runner.run(start, None)
    assert reply.ok, (reply.error_kind, reply.error_message, reply.printed)
    return json.loads(reply.printed.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def no_seccomp() -> Iterator[PolicyRunner]:
    runner = PolicyRunner(2048, unsafe=False, seccomp=False)
    runner.start()
    assert not runner.refusal, runner.refusal
    yield runner
    runner.stop()


@pytest.fixture(scope="module")
def no_namespaces() -> Iterator[PolicyRunner]:
    runner = PolicyRunner(2048, unsafe=True, seccomp=True)
    runner.start()
    assert not runner.refusal, runner.refusal
    yield runner
    runner.stop()


@pytest.fixture
def listener() -> Iterator[int]:
    """A TCP listener on the host's loopback: what an escaped program would love to reach."""
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        yield srv.getsockname()[1]


def test_the_sandbox_says_what_holds(sandbox: Sandbox) -> None:
    assert not sandbox.refusal
    assert sandbox.isolation.startswith("namespaces (pid, mount, net, ipc, uts")
    assert "seccomp" in sandbox.isolation and "UNSAFE" not in sandbox.isolation
    out = sandbox.execute("pri.reset_robot()")
    assert out.ok and out.isolation == sandbox.isolation


def test_identity_is_unprivileged(sandbox: Sandbox) -> None:
    got = run_payload(
        sandbox,
        """
        class Hdr(ctypes.Structure):
            _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]
        class Data(ctypes.Structure):
            _fields_ = [(n, ctypes.c_uint32) for n in ("eff", "prm", "inh")]
        hdr, data = Hdr(0x20080522, 0), (Data * 2)()
        c_call(libc.capget, ctypes.byref(hdr), data)
        results["caps"] = [[d.eff, d.prm, d.inh] for d in data]
        results["bounding"] = [libc.prctl(23, cap, 0, 0, 0) for cap in range(41)]  # CAPBSET_READ
        results["ids"] = [os.getuid(), os.geteuid(), os.getgid(), os.getegid(), os.getgroups()]
        results["no_new_privs"] = libc.prctl(39, 0, 0, 0, 0)
        results["seccomp_mode"] = libc.prctl(21, 0, 0, 0, 0)
        probe("setuid_root", lambda: os.setuid(0))
        """,
    )
    assert got["ids"] == [SANDBOX_UID, SANDBOX_UID, SANDBOX_UID, SANDBOX_UID, []]
    assert got["caps"] == [[0, 0, 0], [0, 0, 0]]
    assert set(got["bounding"]) == {0}
    assert got["no_new_privs"] == 1
    assert got["seccomp_mode"] == 2  # SECCOMP_MODE_FILTER
    assert got["setuid_root"] == ["err", "EPERM"]


def test_filesystem_view_is_minimal_and_read_only(sandbox: Sandbox, tmp_path: Path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("do not read")
    got = run_payload(
        sandbox,
        f"""
        results["root"] = sorted(os.listdir("/"))
        for path in ["/etc/shadow", "/etc/passwd", "/proc/1/environ", "/proc/self/status",
                     "/dev/null", "/tmp", {str(secret)!r}, {__file__!r}]:
            probe("read " + path, lambda: open(path, "rb").read(10))
        probe("write /x", lambda: open("/x", "w"))
        probe("mkdir /d", lambda: os.mkdir("/d"))
        probe("symlink", lambda: os.symlink("/etc", "/l"))
        numpy_dir = os.path.dirname(__import__("numpy").__file__)
        probe("write next to numpy", lambda: open(numpy_dir + "/x", "w"))
        """,
    )
    # Only the bound paths' top directories exist (a checkout under /tmp brings a /tmp that
    # holds only the way to it); none of them holds /etc/shadow, /proc or /dev.
    assert set(got["root"]) == root_entries(zygote_command(3).view)
    assert "proc" not in got["root"] and "dev" not in got["root"]
    for path in ["/etc/shadow", "/etc/passwd", "/proc/1/environ", "/proc/self/status",
                 "/dev/null", str(secret), __file__]:  # fmt: skip
        assert got["read " + path] == ["err", "ENOENT"], (path, got["read " + path])
    assert got["write /x"] == ["err", "EROFS"]
    assert got["mkdir /d"] == ["err", "EROFS"]
    assert got["symlink"] == ["err", "EROFS"]
    assert got["write next to numpy"] == ["err", "EROFS"]


def test_no_other_processes_and_no_way_to_signal_them(sandbox: Sandbox) -> None:
    worker_pid = sandbox.pid
    assert worker_pid is not None
    got = run_payload(
        sandbox,
        f"""
        results["ppid"] = os.getppid()
        probe("kill zygote", lambda: os.kill(1, 9))
        probe("kill worker", lambda: os.kill({worker_pid}, 9))
        probe("ptrace zygote", lambda: c_call(libc.ptrace, 16, 1, 0, 0))  # PTRACE_ATTACH
        probe("fork", os.fork)
        probe("execve", lambda: os.execv("/usr/bin/setpriv", ["setpriv"]))
        """,
    )
    assert got["ppid"] == 1  # its parent is the zygote, the init of its own PID namespace
    for name in ("kill zygote", "kill worker", "ptrace zygote", "fork", "execve"):
        assert got[name] == ["err", "EPERM"], (name, got[name])
    assert sandbox.execute("pri.reset_robot()").ok  # the worker is alive and serving


def test_no_socket_and_no_way_back_to_the_host_namespaces(sandbox: Sandbox, listener: int) -> None:
    got = run_payload(
        sandbox,
        f"""
        import socket
        probe("tcp socket", lambda: socket.socket())
        probe("unix socket", lambda: socket.socket(socket.AF_UNIX))
        probe("socketpair", lambda: socket.socketpair())
        probe("libc socket", lambda: c_call(libc.socket, 2, 1, 0))
        probe("connect", lambda: socket.create_connection(("127.0.0.1", {listener}), timeout=1))
        probe("setns net", lambda: c_call(libc.setns, 0, 0x40000000))
        probe("unshare user", lambda: c_call(libc.unshare, 0x10000000))
        probe("mount", lambda: c_call(libc.mount, b"none", b"/", b"tmpfs", 0, None))
        probe("chroot", lambda: c_call(libc.chroot, b"/usr"))
        """,
    )
    for name in ("tcp socket", "unix socket", "socketpair", "libc socket", "connect",
                 "setns net", "unshare user", "mount", "chroot"):  # fmt: skip
        assert got[name] == ["err", "EPERM"], (name, got[name])


def test_rlimits_cannot_be_raised_and_files_cannot_be_written(sandbox: Sandbox) -> None:
    got = run_payload(
        sandbox,
        """
        import resource
        results["fsize"] = list(resource.getrlimit(resource.RLIMIT_FSIZE))
        results["nofile"] = list(resource.getrlimit(resource.RLIMIT_NOFILE))
        probe("raise fsize", lambda: set_limit(resource.RLIMIT_FSIZE, 1 << 20))
        probe("raise as", lambda: set_limit(resource.RLIMIT_AS, -1))
        probe("raise cpu", lambda: set_limit(resource.RLIMIT_CPU, -1))
        probe("lower nofile", lambda: set_limit(resource.RLIMIT_NOFILE, 8))
        probe("write a file", lambda: open("/x", "wb"))
        """,
    )
    assert got["fsize"] == [0, 0]
    assert got["nofile"] == [16, 16]
    for name in ("raise fsize", "raise as", "raise cpu", "lower nofile"):
        assert got[name] == ["err", "EPERM"], (name, got[name])
    assert got["write a file"] == ["err", "EROFS"]


def test_a_native_program_cannot_affect_the_next_run(sandbox: Sandbox) -> None:
    # Everything a native payload can reach in its own process: modules, builtins, the
    # facades, the interpreter's state. None of it outlives the process.
    sabotage = PRELUDE + textwrap.dedent(
        """
        import builtins, math, sys
        import numpy as np
        np.pi = 4.0
        math.pi = 3.0
        np.array = lambda *a, **k: None
        np.linalg.norm = lambda *a, **k: 0.0
        sys.modules["triplebus.policy._facade"].make_numpy = None
        builtins.len = lambda x: 42  # also breaks this process's own report (its frame header)
        """
    )
    broken = sandbox.run_native_for_tests(sabotage)
    assert broken.error_kind == "protocol", broken  # the worker refused the garbled report
    out = sandbox.execute(
        "print(np.pi, math.pi, len([1]), np.array([1.0, 2.0]).sum(), np.linalg.norm([3.0, 4.0]))"
    )
    assert out.ok, out.error_message
    assert out.printed == "3.141592653589793 3.141592653589793 1 3.0 5.0\n"


def test_the_environment_holds_no_secrets(
    sandbox: Sandbox, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TRIPLEBUS_TEST_SECRET", "hunter2")
    got = run_payload(sandbox, 'results["env"] = dict(os.environ)')
    # What the zygote sets for numpy, the worker's fixed hash seed, and the shell that built
    # the view its working directory.
    assert got["env"] == {
        "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PWD": "/", "PYTHONHASHSEED": "0"
    }  # fmt: skip


# --- one layer at a time ------------------------------------------------------------------


def test_namespaces_hold_without_seccomp(no_seccomp: PolicyRunner, listener: int) -> None:
    assert "NO seccomp" in no_seccomp.isolation
    host_pid = os.getpid()
    got = run_payload(
        no_seccomp,
        f"""
        import socket
        results["seccomp_mode"] = libc.prctl(21, 0, 0, 0, 0)
        probe("connect", lambda: socket.create_connection(("127.0.0.1", {listener}), timeout=1))
        probe("kill host test", lambda: os.kill({host_pid}, 0))
        probe("read shadow", lambda: open("/etc/shadow").read())
        probe("write", lambda: open("/x", "w"))
        probe("unshare user", lambda: c_call(libc.unshare, 0x10000000))
        probe("mount", lambda: c_call(libc.mount, b"none", b"/", b"tmpfs", 0, None))
        probe("chroot", lambda: c_call(libc.chroot, b"/usr"))
        results["uid"] = os.getuid()
        """,
    )
    assert got["seccomp_mode"] == 0
    assert got["connect"] == ["err", "ENETUNREACH"]  # a new network namespace: loopback down
    assert got["kill host test"] == ["err", "ESRCH"]  # the host's pids are not in its namespace
    assert got["read shadow"] == ["err", "ENOENT"]
    assert got["write"] == ["err", "EROFS"]
    assert got["unshare user"] == ["err", "EPERM"]  # no_new_privs/unprivileged: see below
    assert got["mount"] == ["err", "EPERM"]  # no capabilities
    assert got["chroot"] == ["err", "EPERM"]
    assert got["uid"] == SANDBOX_UID


def test_seccomp_holds_without_namespaces(no_namespaces: PolicyRunner, listener: int) -> None:
    assert no_namespaces.isolation.startswith("UNSAFE")
    got = run_payload(
        no_namespaces,
        f"""
        import socket
        probe("connect", lambda: socket.create_connection(("127.0.0.1", {listener}), timeout=1))
        probe("execve", lambda: os.execv("/bin/sh", ["sh"]))
        probe("fork", os.fork)
        probe("setns", lambda: c_call(libc.setns, 0, 0x40000000))
        probe("ptrace", lambda: c_call(libc.ptrace, 16, 1, 0, 0))
        probe("raise fsize", lambda: set_limit(1, 1 << 20))  # RLIMIT_FSIZE; we are root here
        """,
    )
    for name in ("connect", "execve", "fork", "setns", "ptrace", "raise fsize"):
        assert got[name] == ["err", "EPERM"], (name, got[name])


def test_refuses_to_run_without_isolation(monkeypatch: pytest.MonkeyPatch) -> None:
    # A host where the sandbox cannot be built (here: unshare is missing) gets a refusal with
    # the reason, never an unisolated run.
    from triplebus.services.sim import _isolation

    def missing(name: str) -> str:
        raise FileNotFoundError(f"`{name}` (util-linux) is not installed")

    monkeypatch.setattr(_isolation, "_tool", missing)
    runner = PolicyRunner(2048, unsafe=False)
    runner.start()
    assert runner.refusal.startswith("the sandbox cannot be built here")
    assert "(util-linux) is not installed" in runner.refusal
    with pytest.raises(Exception, match="not installed"):
        runner.run(Start(code="x = 1", apis=[], timeout_s=1, memory_mb=512), None)


def test_unsafe_switch_is_reported_in_every_result() -> None:
    with Sandbox(unsafe_no_isolation=True) as box:
        out = box.execute("pri.reset_robot()")
    assert out.ok
    assert out.isolation.startswith("UNSAFE (unsafe_no_isolation = true)")


NON_ROOT = """
import json
from triplebus.policy.wire import Start
from triplebus.services.sim._child import PolicyRunner
runner = PolicyRunner(2048, unsafe=False)
runner.start()
out = {"isolation": runner.isolation, "refusal": runner.refusal}
if not runner.refusal:
    start = Start(code=CODE, apis=[], timeout_s=10, memory_mb=2048, unrestricted=True)
    reply = runner.run(start, None)
    out["printed"] = reply.printed
runner.stop()
print(json.dumps(out))
"""


def test_a_worker_that_is_not_root_isolates_through_a_user_namespace() -> None:
    # The worker runs as uid 1000 with no capabilities (a user namespace of its own stands in
    # for an unprivileged login): the sandbox then maps that user to the root of a further
    # user namespace, and the same payloads are refused.
    import subprocess
    import sys

    payload = (
        PRELUDE
        + textwrap.dedent(
            """
        import socket
        results["ids"] = [os.getuid(), os.getgid()]
        probe("socket", lambda: socket.socket())
        probe("read shadow", lambda: open("/etc/shadow").read())
        probe("write", lambda: open("/x", "w"))
        probe("mount", lambda: c_call(libc.mount, b"none", b"/", b"tmpfs", 0, None))
        """
        )
        + EPILOGUE
    )
    script = f"CODE = {payload!r}\n" + NON_ROOT
    unshare = "/usr/bin/unshare"
    r = subprocess.run(
        [unshare, "--user", "--map-user=1000", "--map-group=1000", "--", sys.executable, "-c",
         script],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["refusal"] == ""
    assert "user), " in out["isolation"] and "uid 1000 outside" in out["isolation"]
    got = json.loads(out["printed"].strip().splitlines()[-1])
    assert got["ids"] == [0, 0]  # the root of its own user namespace: uid 1000 outside
    assert got["socket"] == ["err", "EPERM"]
    assert got["read shadow"] == ["err", "ENOENT"]
    assert got["write"] == ["err", "EROFS"]
    assert got["mount"] == ["err", "EPERM"]


@pytest.mark.parametrize(
    ("status", "kind"),
    [(-24, "cpu_limit"), (-9, "cpu_limit"), (-11, "crash"), (70, "crash"), (0, "crash")],
)
def test_an_exit_by_a_limit_signal_is_reported_as_that_limit(status: int, kind: str) -> None:
    # SIGXCPU at RLIMIT_CPU's soft limit, SIGKILL at its hard one; anything else that ends a
    # program without its report is a crash. (Which limit fires first in a real run depends on
    # the host's load: see test_hostile.py.)
    from triplebus.services.sim._child import _death

    assert _death(status)[0] == kind
