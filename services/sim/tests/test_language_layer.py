"""The language layer on its own: the facades, with the static check bypassed.

Every program here would be refused by `triplebus.policy.check` (the first test asserts so);
they go straight to a policy process through `PolicyRunner`, as a program would that got past
the check. No robot is attached (`api=None`), so a `pri` call is refused.

What this layer holds by itself: numpy arrays of non-numeric dtypes (from the facade's
functions, and from the methods of the arrays it hands out), `np.ndarray(...)` and the memory
keywords are refused; `print` keeps its state in a
closure, so attributes on it change nothing; nothing a program does to `np`, `math`, `print`
or its builtins outlives its process. What it does not hold, shown as such: the wrappers and
builtins are ordinary Python objects, so dunder traversal reaches the real numpy functions
(`np.zeros.__wrapped__`), the printer's closure, and the real `builtins` module
(`len.__self__`), with `open`, `exec` and the real `__import__`. That is a full escape from
the language layer; there each test shows the next layer holding: the worker's own caps, and
the OS layer (read-only minimal view, unprivileged user, seccomp), and a fresh process.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator

import pytest
from triplebus.policy.api import BUILTIN_API_NAMES
from triplebus.policy.check import check_code
from triplebus.policy.wire import Start
from triplebus.services.sim._child import PolicyRunner
from triplebus.services.sim._isolation import SANDBOX_UID, root_entries, zygote_command
from triplebus.services.sim._protocol import ExecReply

OBJECT = "TypeError: arrays of dtype object are not available in policy code"
NDARRAY = "TypeError: np.ndarray(...) cannot be called in policy code; use np.array"

DTYPES = [
    ("a = np.zeros(4, dtype='O')", OBJECT),
    ("a = np.array([1.0, 2.0], dtype='O')", OBJECT),
    ("a = np.empty(2, dtype=[('a', 'O')])", "arrays of dtype [('a', 'O')] are not available"),
    ("a = np.full(3, None, dtype='O')", OBJECT),
    ("a = np.array([print, len], dtype='O')", OBJECT),
    ("a = np.zeros(2, dtype='V8')", "arrays of dtype |V8 are not available"),
    ("a = np.ones(2, dtype='S4')", "arrays of dtype |S4 are not available"),
]
MEMORY_KEYWORDS = [
    ("a = np.zeros(4, buffer=np.zeros(4))", "np.zeros: buffer= is not available"),
    ("a = np.array([1.0], strides=(8,))", "np.array: strides= is not available"),
    ("a = np.full(3, 1.0, offset=8)", "np.full: offset= is not available"),
    (
        "a = np.empty(4, dtype=float, buffer=np.zeros(4), offset=8)",
        "np.empty: buffer= is not available",
    ),
]
NDARRAY_CALLS = [
    "b = np.ndarray((4,), dtype=np.int64, buffer=np.zeros(4))",
    "b = np.ndarray((2 ** 47,), dtype='u1', buffer=np.zeros(1), offset=0)",
    "b = np.ndarray.__new__(np.ndarray, (4,))",
]

LIFT_PRINT_CAP = "print.size = -10 ** 15\nprint('x' * 200000)"
BREAK_PRINT = "print.parts = 0\nprint('hello')"
# The printer's state, reached through its closure: the `size` cell is the list [0].
SIZE_CELL = "size = [c.cell_contents for c in print.__closure__ if c.cell_contents == [0]][0]\n"

# The escape of issue 13 at this layer: numpy's own functions are one `__wrapped__` away, and
# give the address-of and fake-object primitives (an object array and an int64 array over the
# same memory); `len.__self__` is the real builtins module.
PRIMITIVES = """\
zeros = np.zeros.__wrapped__
ndarray = zeros(1).__class__
a = zeros(4, dtype='O')
b = ndarray((4,), dtype=np.int64, buffer=a)
def addrof(o):
    a[0] = o
    return int(b[0])
def fakeobj(addr):
    b[0] = addr
    return a[0]
B = len.__self__.__dict__
x = [1, 2, 3]
print(a.dtype, b.dtype, addrof(x) == B['id'](x), fakeobj(addrof(x)) is x)
"""
FAKE_OBJECT = PRIMITIVES + "print(fakeobj(8))\n"  # "an object" at address 8: its refcount
REAL_BUILTINS = """\
B = len.__self__.__dict__
print(len.__self__, sorted(k for k in ('open', 'exec', 'eval', '__import__') if k in B))
env = {'__builtins__': B, 'print': print}
B['exec']("import os; print(os.getuid(), sorted(os.listdir('/')))", env)
"""


def run(runner: PolicyRunner, code: str, timeout_s: float = 5.0) -> ExecReply:
    return runner.run(Start(code=code, apis=[], timeout_s=timeout_s, memory_mb=2048), None)


@pytest.fixture(scope="module")
def runner() -> Iterator[PolicyRunner]:
    r = PolicyRunner(2048, unsafe=False)
    r.start()
    assert not r.refusal, r.refusal
    yield r
    r.stop()


ALL_PROGRAMS = [
    *(c for c, _ in DTYPES),
    *(c for c, _ in MEMORY_KEYWORDS),
    *NDARRAY_CALLS,
    LIFT_PRINT_CAP,
    BREAK_PRINT,
    SIZE_CELL,
    PRIMITIVES,
    FAKE_OBJECT,
    REAL_BUILTINS,
    "np.pi = 4",
    "np.array = None",
    "np.linalg.norm = lambda *a: 0.0",
    "__builtins__['__import__']('os')",
    "len.__self__.open('/etc/passwd')",
]


@pytest.mark.parametrize("code", ALL_PROGRAMS)
def test_the_static_check_would_refuse_every_program_here(code: str) -> None:
    assert check_code(code, api_names=BUILTIN_API_NAMES), code


# --- what the facade holds by itself ---------------------------------------------------------


@pytest.mark.parametrize(("code", "fragment"), DTYPES)
def test_non_numeric_dtypes_are_refused_by_the_facade(
    runner: PolicyRunner, code: str, fragment: str
) -> None:
    reply = run(runner, code)
    assert (reply.ok, reply.error_kind) == (False, "runtime_error")
    assert reply.error_message.startswith("TypeError: arrays of dtype ")
    assert fragment in reply.error_message
    assert reply.error_line == 1


@pytest.mark.parametrize(("code", "fragment"), MEMORY_KEYWORDS)
def test_memory_keywords_are_refused_by_the_facade(
    runner: PolicyRunner, code: str, fragment: str
) -> None:
    reply = run(runner, code)
    assert (reply.ok, reply.error_kind) == (False, "runtime_error")
    assert reply.error_message == f"TypeError: {fragment} in policy code"


@pytest.mark.parametrize("code", NDARRAY_CALLS)
def test_ndarray_cannot_be_called(runner: PolicyRunner, code: str) -> None:
    reply = run(runner, code)
    assert (reply.ok, reply.error_kind, reply.error_message) == (False, "runtime_error", NDARRAY)


def test_print_size_does_not_lift_the_cap(runner: PolicyRunner) -> None:
    # `print.size = -10**15` once lifted the 64 KiB output cap: it is only an attribute now.
    reply = run(runner, LIFT_PRINT_CAP)
    assert reply.ok, reply.error_message
    assert reply.printed == "x" * 65536


def test_print_parts_is_harmless(runner: PolicyRunner) -> None:
    # `print.parts = 0` once crashed the policy process when it reported.
    reply = run(runner, BREAK_PRINT)
    assert reply.ok, reply.error_message
    assert reply.printed == "hello\n"


def test_the_printers_closure_lifts_its_cap_and_the_worker_caps_again(
    runner: PolicyRunner,
) -> None:
    # This layer does not hold: the closure cell is reachable and mutable. The worker truncates
    # what the process reports to 64 KiB, and refuses a report frame over 1 MiB outright.
    lifted = run(runner, SIZE_CELL + "size[0] = -10 ** 15\nprint('x' * 200000)")
    assert lifted.ok, lifted.error_message
    assert lifted.printed == "x" * 65536
    flooded = run(runner, SIZE_CELL + "size[0] = -10 ** 15\nprint('x' * 2000000)")
    assert (flooded.ok, flooded.error_kind) == (False, "protocol")
    assert "more than the 1048576 allowed" in flooded.error_message
    assert flooded.printed == ""


# --- nothing outlives the program's process ---------------------------------------------------


def test_np_pi_does_not_persist(runner: PolicyRunner) -> None:
    first = run(runner, "np.pi = 4\nprint(np.pi)")
    assert first.printed == "4\n"  # it held for its own program
    assert run(runner, "print(np.pi)").printed == "3.141592653589793\n"


def test_a_replaced_np_array_does_not_reach_the_next_program(runner: PolicyRunner) -> None:
    assert run(runner, "np.array = None\nnp.asarray = None\nmath.sqrt = None").ok
    reply = run(runner, "print(np.array([1.0, 2.0]).sum(), np.asarray([3]).tolist(), math.sqrt(4))")
    assert reply.ok, reply.error_message
    assert reply.printed == "3.0 [3] 2.0\n"


def test_a_planted_hang_does_not_survive(runner: PolicyRunner) -> None:
    # Planted on the facade and, through a wrapper's globals, on the real numpy module and
    # the facade module of this process: a later innocent program would have hung on it.
    plant = (
        "def hang(*a, **k):\n"
        "    while True:\n"
        "        pass\n"
        "np.linalg.norm = hang\n"
        "g = np.zeros.__globals__\n"
        "g['np'].linalg.norm = hang\n"
        "g['np'].pi = 4\n"
        "g['make_numpy'] = hang\n"
        "len.__self__.abs = hang\n"
    )
    assert run(runner, plant).ok
    reply = run(runner, "print(np.linalg.norm([3.0, 4.0]), np.pi, abs(-1))", timeout_s=2.0)
    assert reply.ok, (reply.error_kind, reply.error_message)
    assert reply.printed == "5.0 3.141592653589793 1\n"
    assert reply.wall_time_s < 1.5


# --- imports ----------------------------------------------------------------------------------


def test_the_importer_in_the_builtins_refuses_everything_but_loaded_numpy(
    runner: PolicyRunner,
) -> None:
    reply = run(runner, "__builtins__['__import__']('os')")
    assert (reply.error_kind, reply.error_message) == (
        "runtime_error",
        "ImportError: import of 'os' is not available in policy code",
    )
    reply = run(runner, "from os import system")
    assert reply.error_message == "ImportError: import of 'os' is not available in policy code"
    reply = run(runner, "__builtins__['__import__']('numpy')")  # the real numpy: refused too
    assert reply.error_message == "ImportError: import of 'numpy' is not available in policy code"
    # numpy's own helpers are "imported" for numpy's C code, but no module is handed out
    reply = run(runner, "print(__builtins__['__import__']('numpy.linalg', fromlist=['norm']))")
    assert reply.printed == "None\n"


def test_an_import_statement_is_a_no_op(runner: PolicyRunner) -> None:
    # The policy process compiles every `import` as `pass` (the check has refused all but the
    # two allowed ones): `import os` binds nothing.
    reply = run(runner, "import os\nprint(os)")
    assert (reply.error_kind, reply.error_message, reply.error_line) == (
        "name_error",
        "name 'os' is not defined",
        2,
    )


# --- where this layer does not hold, and the OS layer does --------------------------------


def test_len_self_is_the_real_builtins_and_the_os_layer_holds(runner: PolicyRunner) -> None:
    # `len.__self__` is the interpreter's `builtins` module: `open`, `exec` and the real
    # `__import__` (any module: os, ctypes, socket). At this layer that is the whole escape.
    reply = run(runner, REAL_BUILTINS)
    assert reply.ok, reply.error_message
    builtins_line, os_line = reply.printed.splitlines()
    assert builtins_line == "<module 'builtins' (built-in)> ['__import__', 'eval', 'exec', 'open']"
    # ... and what it finds: an unprivileged user, and a view of the few directories the
    # interpreter needs (read-only), without /proc, /dev, /tmp or /home.
    uid, listing = os_line.split(" ", 1)
    assert int(uid) == SANDBOX_UID
    root = ast.literal_eval(listing)
    assert set(root) == root_entries(zygote_command(3).view)
    assert "usr" in root and not {"proc", "dev", "home", "var", "run"} & set(root)


@pytest.mark.parametrize(
    ("code", "message"),
    [
        ("len.__self__.open('/etc/passwd')",
         "FileNotFoundError: [Errno 2] No such file or directory: '/etc/passwd'"),
        ("len.__self__.open('/etc/shadow')",
         "FileNotFoundError: [Errno 2] No such file or directory: '/etc/shadow'"),
        ("len.__self__.open('/proc/1/environ')",
         "FileNotFoundError: [Errno 2] No such file or directory: '/proc/1/environ'"),
        ("len.__self__.open('/x', 'w')", "OSError: [Errno 30] Read-only file system: '/x'"),
        ("len.__self__.__import__('socket').socket()",
         "PermissionError: [Errno 1] Operation not permitted"),
        ("len.__self__.__import__('subprocess').run(['/usr/bin/id'])",
         "PermissionError: [Errno 1] Operation not permitted"),
        ("len.__self__.__import__('os').fork()",
         "PermissionError: [Errno 1] Operation not permitted"),
        ("len.__self__.__import__('os').setuid(0)",
         "PermissionError: [Errno 1] Operation not permitted"),
    ],
    ids=["passwd", "shadow", "proc", "write", "socket", "subprocess", "fork", "setuid"],
)  # fmt: skip
def test_the_real_builtins_meet_the_os_layer(runner: PolicyRunner, code: str, message: str) -> None:
    reply = run(runner, code)
    assert (reply.ok, reply.error_kind, reply.error_message) == (False, "runtime_error", message)


def test_the_escapes_primitives_work_at_this_layer(runner: PolicyRunner) -> None:
    # Address-of and fake-object: arbitrary memory in this process. Nothing outside it.
    reply = run(runner, PRIMITIVES)
    assert reply.ok, reply.error_message
    assert reply.printed == "object int64 True True\n"


def test_a_fake_object_kills_only_its_own_process(runner: PolicyRunner) -> None:
    reply = run(runner, FAKE_OBJECT)
    assert (reply.ok, reply.error_kind) == (False, "crash")
    assert reply.error_message == "the policy process was killed by SIGSEGV"
    assert reply.exit_status == -11
    assert reply.printed == ""  # it never reported: what it printed died with it
    after = run(runner, "print(np.linalg.norm([3.0, 4.0]))")
    assert after.ok and after.printed == "5.0\n"


def test_without_a_robot_pri_calls_are_refused(runner: PolicyRunner) -> None:
    reply = run(runner, "pri.reset_robot()")
    assert (reply.error_kind, reply.error_message) == (
        "api_usage",
        "unknown robot API pri.reset_robot",
    )
