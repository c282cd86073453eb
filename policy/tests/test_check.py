"""The fail-closed policy code check."""

from __future__ import annotations

import ast

import pytest
from triplebus.policy.check import (
    CodeCheckError,
    assert_safe,
    check_api_source,
    check_code,
    strip_allowed_imports,
)

APIS = {"grab", "move", "get_obj_pose", "gripper_ctrl", "get_current_pose", "reset_robot"}

ACCEPTED = [
    "pri.grab('red_block')\npri.reset_robot()",
    "p, q = pri.get_obj_pose('red_block')\npri.move(p + np.array([0, 0, 0.1]), q)",
    "import numpy as np\nimport math\nx = math.sqrt(2) + np.linalg.norm(np.array([1, 2]))",
    "d = {k: v for k, v in [('a', 1)]}\ns = sorted(d.items(), key=lambda kv: kv[1])[-1][0]",
    "def f(n):\n    return 0 if n == 0 else f(n - 1)\nfor _ in range(3):\n    f(2)",
    "try:\n    x = 1 / 0\nexcept ZeroDivisionError:\n    x = 0",
    "pos = pri.get_current_pose()[0]\npos[2] += 0.1\nprint(f'{pos[2]:.2f}')",
    "i = 0\nwhile i < 3:\n    i += 1\n    if i == 2:\n        break",
]

REFUSED = [
    ("import os", "import"),
    ("from os import system", "ImportFrom"),
    ("import numpy", "import"),
    ("().__class__.__bases__[0].__subclasses__()", "underscore"),
    ("x = __builtins__", "underscore"),
    ("getattr(pri, 'grab')", "getattr"),
    ("eval('1+1')", "eval"),
    ("exec('x=1')", "exec"),
    ("open('/etc/passwd')", "open"),
    ("type(1)", "type"),
    ("globals()", "globals"),
    ("pri._world", "underscore"),
    ("pri.teleport([0, 0, 0])", "unknown robot API"),
    ("np.load('x.npy')", "np.load"),
    ("np.ctypeslib", "np.ctypeslib"),
    ("a = np.zeros(3)\na.ctypes", ".ctypes"),
    ("a = np.zeros(3)\na.tofile('/tmp/x')", ".tofile"),
    ("'{0.__class__}'.format(1)", ".format"),
    ("class A:\n    pass", "ClassDef"),
    ("with x:\n    pass", "With"),
    ("def g():\n    yield 1", "Yield"),
    ("async def g():\n    pass", "AsyncFunctionDef"),
    ("try:\n    pass\nexcept:\n    pass", "bare"),
    ("try:\n    pass\nexcept BaseException:\n    pass", "only these exceptions"),
    ("pri = 1", "rebound"),
    ("robot = pri", "may only be used"),
    ("f = np.linalg", "may only be used"),
    ("b'\\x00'", "bytes"),
    ("@decorator\ndef f():\n    pass", "decorators"),
    ("def f(x: int):\n    pass", "annotations"),
    ("x = (", "syntax error"),
]


@pytest.mark.parametrize("source", ACCEPTED)
def test_accepts_ordinary_policy_code(source: str) -> None:
    assert check_code(source, api_names=APIS) == []


@pytest.mark.parametrize(("source", "why"), REFUSED)
def test_refuses_with_a_reason_and_a_line(source: str, why: str) -> None:
    violations = check_code(source, api_names=APIS)
    assert violations, source
    assert any(why in v.message for v in violations), violations
    assert all(v.line >= 1 for v in violations)


def test_reports_the_offending_line() -> None:
    (v,) = check_code("x = 1\ny = 2\nz = eval('3')", api_names=APIS)
    assert v.line == 3


def test_assert_safe_raises_a_typed_error() -> None:
    with pytest.raises(CodeCheckError) as info:
        assert_safe("import socket", api_names=APIS)
    assert info.value.line == 1
    assert "import of 'socket'" in str(info.value)


def test_learned_api_must_be_one_function_of_that_name() -> None:
    good = "def lift(name):\n    pri.grab(name)\n    pri.reset_robot()\n"
    assert check_api_source("lift", good, api_names=APIS) == []
    assert check_api_source("other", good, api_names=APIS)
    assert check_api_source("lift", good + "x = 1\n", api_names=APIS)
    assert check_api_source("lift", "def lift():\n    import os\n", api_names=APIS)


def test_learned_api_may_call_itself_through_the_robot() -> None:
    src = "def twice(n):\n    if n:\n        pri.twice(n - 1)\n"
    assert check_api_source("twice", src, api_names=APIS) == []


def test_strip_allowed_imports_keeps_lines() -> None:
    tree = strip_allowed_imports(ast.parse("import numpy as np\nx = 1\nimport math\n"))
    assert [type(s).__name__ for s in tree.body] == ["Pass", "Assign", "Pass"]
    assert [s.lineno for s in tree.body] == [1, 2, 3]


def test_huge_source_is_refused() -> None:
    assert check_code("x = 1\n" * 30_000, api_names=APIS)
