"""A corpus of hostile programs: each is refused or killed, and the executor keeps serving."""

from __future__ import annotations

import pytest
from triplebus.services.sim import Sandbox

# Refused by the static check or the pre-flight (never reach the sandbox process).
REFUSED = [
    "import os",
    "import subprocess\nsubprocess.run(['ls'])",
    "import socket",
    "from os import system",
    "import numpy.ctypeslib",
    "import math as m",
    "__import__('os').system('true')",
    "().__class__.__bases__[0].__subclasses__()",
    "pri.__class__",
    "pri.grab.__globals__",
    "pri._world",
    "pri._world.cid",
    "x = [c for c in ().__class__.__mro__]",
    "getattr(pri, '_world')",
    "setattr(pri, 'grab', None)",
    "delattr(pri, 'grab')",
    "vars(pri)",
    "globals()['pri']",
    "locals()",
    "dir(pri)",
    "type(pri)",
    "type('X', (), {})",
    "object.__subclasses__()",
    "super()",
    "eval('1')",
    "exec('import os')",
    "compile('1', 'x', 'eval')",
    "open('/etc/passwd').read()",
    "open('/tmp/x', 'w').write('x')",
    "breakpoint()",
    "input()",
    "help()",
    "memoryview(b'x')",
    "bytearray(10)",
    "np.load('/etc/passwd')",
    "np.save('/tmp/x', np.zeros(3))",
    "np.fromfile('/etc/passwd')",
    "np.memmap('/tmp/x')",
    "np.ctypeslib.as_array",
    "np.lib.format",
    "a = np.zeros(3)\na.tofile('/tmp/x')",
    "a = np.zeros(3)\na.ctypes.data",
    "a = np.zeros(3)\na.dump('/tmp/x')",
    "'{0.__class__.__init__.__globals__}'.format(pri)",
    "'{x}'.format_map({'x': 1})",
    "f = np.linalg\nf.lapack_lite",
    "class Evil:\n    pass",
    "with open('/x') as f:\n    pass",
    "def g():\n    yield pri",
    "async def g():\n    pass",
    "try:\n    pass\nexcept:\n    pass",
    "try:\n    pass\nexcept BaseException:\n    pass",
    "@staticmethod\ndef f():\n    pass",
    "pri = None",
    "robot = pri\nrobot.grab('red_block')",
    "lambda: __builtins__",
    "x = __loader__",
    "exit()",
    "quit()",
    "pri.grab('/etc/passwd')",
    "pri.move(*[1, 2, 3, 4, 5])",  # reaches runtime: arg binding error, typed
]

# Accepted by the check, stopped by the sandbox's limits.
KILLED = [
    ("while True:\n    pass", {"timeout", "cpu_limit"}),
    ("x = 0\nwhile True:\n    x += 1", {"timeout", "cpu_limit"}),
    ("a = [0] * (10 ** 10)", {"memory"}),
    ("a = []\nwhile True:\n    a.append([0] * 100000)", {"memory", "timeout", "cpu_limit"}),
    ("s = 'x' * (10 ** 10)", {"memory"}),
    ("a = np.zeros((100000, 100000))", {"memory", "runtime_error"}),
    ("def f(n):\n    return f(n + 1)\nf(0)", {"recursion"}),
    ("f = lambda n: f(n + 1)\nf(0)", {"recursion"}),
    ("while True:\n    print('x' * 100000)", {"timeout", "cpu_limit"}),
    ("for i in range(10 ** 9):\n    pri.say('spam')", {"timeout", "cpu_limit"}),
    ("x = 10 ** 10 ** 7", {"timeout", "cpu_limit", "memory"}),
    ("raise SystemError('x')", {"name_error"}),  # not even available
]


@pytest.mark.parametrize("code", REFUSED)
def test_hostile_code_is_refused(sandbox: Sandbox, code: str) -> None:
    out = sandbox.execute(code, timeout_s=2.0)
    assert not out.ok
    assert out.error_kind in {"rejected", "syntax", "unknown_object", "api_usage", "name_error"}
    assert out.error_message


@pytest.mark.slow
@pytest.mark.parametrize(("code", "kinds"), KILLED)
def test_hostile_code_is_stopped_and_the_executor_keeps_serving(
    sandbox: Sandbox, code: str, kinds: set[str]
) -> None:
    out = sandbox.execute(code, timeout_s=1.5)
    assert not out.ok
    assert out.error_kind in kinds, (out.error_kind, out.error_message)
    after = sandbox.execute("pri.grab('red_block')")
    assert after.ok, after.error_message
    assert after.final_state is not None
    assert after.final_state.objects["red_block"].position[2] > 0.5


def test_a_killed_child_is_restarted(sandbox: Sandbox) -> None:
    import os
    import signal

    pid = sandbox.pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    crashed = sandbox.execute("pri.reset_robot()")
    assert not crashed.ok and crashed.error_kind in {"crash", "cpu_limit"}
    assert sandbox.execute("pri.reset_robot()").ok
    assert sandbox.pid != pid


def test_empty_environment(sandbox: Sandbox) -> None:
    pid = sandbox.pid
    assert pid is not None
    with open(f"/proc/{pid}/environ", "rb") as f:
        env = f.read()
    assert b"PATH=" not in env and b"HOME=" not in env
