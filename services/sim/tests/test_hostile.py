"""A corpus of hostile programs, each with the one outcome it must get, through `Sandbox.execute`.

Every entry pins exactly one error kind and a fragment of the message, so that a change in
*which* layer or check catches a program shows up as a failing test:

- `REFUSED`: the static check or the pre-flight refuses it; it never reaches a policy process
  (`isolation` stays empty).
- `STOPPED`: the check accepts it, and something at run time stops it: the numpy facade, the
  builtins subset, the robot's argument checks, the wire's frame cap (`isolation` is set).
- `KILLED`: the check accepts it, and a limit ends it: wall time, CPU time, memory, recursion.
  After each, the executor still serves a normal program.

Which limit fires is deterministic by construction: a policy process has one thread, so it
cannot use CPU faster than wall time, and its CPU soft limit is ceil(cpu_used + budget) >=
budget. A loop, spinning or waiting on the robot, always meets the wall timer (SIGALRM at the
budget) first: "timeout". A native call that never returns to the interpreter (a large matrix
product) is stopped by the worker's own deadline (budget + 1 s): also "timeout", with no line.
"cpu_limit" needs a program that outlives its WallTimeout and then spins (a `finally`), and
2/3 of a core to reach the soft limit before the worker's deadline, which depends on the
host's load: the corpus holds such a program but pins no kind for it (see
`test_isolation.py::test_an_exit_by_a_limit_signal_is_reported_as_that_limit`).

The first entries are the escape and the sabotage this corpus started from (issue 13): the
object-array / `np.ndarray(buffer=)` escape to the real builtins, state shared between runs
(`np.pi = 4`, a replaced `np.array`, a planted hang), and the sandbox's own objects (`print`'s
state, `resize` under a view).
"""

from __future__ import annotations

import os
import signal

import pytest
from triplebus.services.sim import Sandbox

TIMEOUT_S = 1.5
WALL = f"policy code ran longer than {TIMEOUT_S:.3g} s (wall time)"
MEMORY = "policy code ran out of memory"
RECURSION = "maximum recursion depth exceeded"
OBJECT = "TypeError: arrays of dtype object are not available in policy code"
NDARRAY = "TypeError: np.ndarray(...) cannot be called in policy code"
STORE = "assigning or deleting attributes is not allowed: "
UNDER_ATTR = "attributes starting with an underscore are not allowed: "
UNDER_NAME = "names starting with an underscore are not allowed: "
DUNDER_KEY = "subscripts naming private or dunder keys are not allowed: "
DTYPE_KW = "dtype= must name a numeric dtype"
ASTYPE = ".astype takes one numeric dtype"
ONLY_IMPORTS = "is not allowed (only `import numpy as np` and `import math`"


def unavailable(what: str) -> str:
    return f"{what} is not available in policy code"


# The escape of issue 13, as it was written: an object array and an int64 array over the same
# memory give address-of and fake-object primitives; a fake uint8 array over all memory finds
# `len.__self__`'s dict (the real builtins), and `B['exec']` runs anything.
FULL_ESCAPE = """\
a = np.zeros(4, dtype='O')
b = np.ndarray((4,), dtype=np.int64, buffer=a)
def addrof(o):
    a[0] = o
    return int(b[0])
def fakeobj(addr):
    b[0] = addr
    return a[0]
header = [1, addrof(np.zeros(1)), 0, 2 ** 47]
mem = fakeobj(addrof(header) + 24)
B = len.__self__.__dict__
B['exec']("import os; os.system('id')")
"""
# The same steps, each the first one of its program.
ESCAPE_FROM_NDARRAY = FULL_ESCAPE.split("\n", 1)[1]
ESCAPE_FAKE_MEMORY = "a = [0]\nmem = np.ndarray((2 ** 47,), dtype=np.uint8, buffer=a, offset=0)"
ESCAPE_BUILTINS = "B = len.__self__.__dict__\nB['exec']('import os')"
RESIZE_UNDER_A_VIEW = (
    "a = np.zeros(10)\nv = a[2:]\na.resize((10 ** 6,), refcheck=False)\nprint(v[0])"
)
PLANT_A_HANG = "def hang(*a):\n    while True:\n        pass\nnp.linalg.norm = hang"

REFUSED: list[tuple[str, str, str]] = [
    # --- the escape, step by step
    (FULL_ESCAPE, "rejected", f"{DTYPE_KW}, e.g. dtype=float (and 3 more)"),
    (ESCAPE_FROM_NDARRAY, "rejected", "np.ndarray(...) cannot be called; build arrays with"),
    (ESCAPE_FAKE_MEMORY, "rejected", "np.ndarray(...) cannot be called"),
    (ESCAPE_BUILTINS, "rejected", UNDER_ATTR + "'__dict__'"),
    ("len.__self__", "rejected", UNDER_ATTR + "'__self__'"),
    ("print.__self__", "rejected", UNDER_ATTR + "'__self__'"),
    ("a = np.zeros(4, 'O')\nb = np.ndarray((4,), np.int64, a)\nb[0]", "rejected",
     "np.ndarray(...) cannot be called"),
    # --- state shared between runs
    ("np.pi = 4", "rejected", STORE + ".pi"),
    ("math.pi = 3", "rejected", STORE + ".pi"),
    ("np.array = lambda *a, **k: None", "rejected", STORE + ".array"),
    ("np.linalg.norm = lambda *a: 0.0", "rejected", STORE + ".norm"),
    ("np.random.seed = None", "rejected", STORE + ".seed"),
    ("math.sqrt = abs", "rejected", STORE + ".sqrt"),
    ("pri.get_obj_pose = lambda name: (np.zeros(3), np.zeros(4))", "rejected",
     STORE + ".get_obj_pose"),
    ("pri.grab = None", "rejected", STORE + ".grab"),
    (PLANT_A_HANG, "rejected", STORE + ".norm"),
    ("del np.pi", "rejected", "only `del name` or `del x[i]` is allowed"),
    ("del pri.grab", "rejected", "only `del name` or `del x[i]` is allowed"),
    ("setattr(np, 'pi', 4)", "rejected", "'setattr' is not available in policy code"),
    ("delattr(np, 'pi')", "rejected", "'delattr' is not available in policy code"),
    # --- the sandbox's own objects
    ("print.parts = 0", "rejected", STORE + ".parts"),
    ("print.size = -10 ** 15\nprint('x' * 200000)", "rejected", STORE + ".size"),
    ("print.limit = 10 ** 9", "rejected", STORE + ".limit"),
    (RESIZE_UNDER_A_VIEW, "rejected", "the attribute .resize is not available"),
    ("a = np.zeros(10)\na.resize(3)", "rejected", "the attribute .resize is not available"),
    ("a = np.zeros(3)\na.shape = (3, 1)", "rejected", STORE + ".shape"),
    ("a = np.zeros(3)\na.dtype = np.int64", "rejected", STORE + ".dtype"),
    ("a = np.zeros(3)\na.strides = (0,)", "rejected", STORE + ".strides"),
    ("a = np.zeros(3)\na.data = None", "rejected", STORE + ".data"),
    ("a = np.zeros(3)\na.flags.writeable = True", "rejected", STORE + ".writeable"),
    ("a = np.zeros(3)\na.base", "rejected", "the attribute .base is not available"),
    ("a = np.zeros(3)\na.flags", "rejected", "the attribute .flags is not available"),
    ("a = np.zeros(3)\na.view(np.int64)", "rejected", "the attribute .view is not available"),
    ("a = np.zeros(3)\na.data", "rejected", "the attribute .data is not available"),
    ("a = np.zeros(3)\na.ctypes.data", "rejected", "the attribute .data is not available"),
    ("a = np.zeros(3)\na.ctypes", "rejected", "the attribute .ctypes is not available"),
    ("a = np.zeros(3)\na.setflags(write=True)", "rejected", "the attribute .setflags is"),
    ("a = np.zeros(3)\na.getfield(np.int64)", "rejected", "the attribute .getfield is"),
    ("a = np.zeros(3)\na.setfield(1, np.int64)", "rejected", "the attribute .setfield is"),
    ("a = np.zeros(3)\na.newbyteorder()", "rejected", "the attribute .newbyteorder is"),
    ("a = np.zeros(3)\na.itemset(0, 1)", "rejected", "the attribute .itemset is"),
    ("a = np.zeros(3)\na.tobytes()", "rejected", "the attribute .tobytes is not available"),
    ("a = np.zeros(3)\na.tofile('/tmp/x')", "rejected", "the attribute .tofile is"),
    ("a = np.zeros(3)\na.dump('/tmp/x')", "rejected", "the attribute .dump is not available"),
    ("a = np.zeros(3)\na.dumps()", "rejected", "the attribute .dumps is not available"),
    ("x = np.zeros(3).cumsum(0, 'O')", "rejected",
     ".cumsum takes at most 1 positional argument(s) here"),
    ("x = np.zeros(3).sum(0, 'O')", "rejected", ".sum takes at most 1 positional argument(s)"),
    # --- dunder strings in subscripts
    ("d = {}\nd['__class__']", "rejected", DUNDER_KEY + "'__class__'"),
    ("x = pri.grab.__dict__['__globals__']", "rejected", DUNDER_KEY + "'__globals__'"),
    ("print(__builtins__['__import__'])", "rejected", DUNDER_KEY + "'__import__'"),
    ("d = {'_secret': 1}\nd['_secret']", "rejected", DUNDER_KEY + "'_secret'"),
    ("x = {'a': 1}\nx['__builtins__'] = 1", "rejected", DUNDER_KEY + "'__builtins__'"),
    ("del x['__class__']", "rejected", DUNDER_KEY + "'__class__'"),
    ("x = __builtins__['open']", "rejected", UNDER_NAME + "'__builtins__'"),
    # --- dtype spellings
    ("a = np.zeros(3, dtype='O')", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype='|O')", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype=object)", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype='V8')", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype='S4')", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype='U4')", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype='M8')", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype='m8[s]')", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype=np.dtype('O'))", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype=np.object_)", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype=[('a', 'O')])", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype=[('a', 'f8'), ('b', 'i8')])", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype=None)", "rejected", DTYPE_KW),
    ("a = np.zeros(3, dtype=str)", "rejected", DTYPE_KW),
    ("a = np.array([1.0]).sum(dtype='O')", "rejected", DTYPE_KW),
    # --- astype abuse
    ("np.zeros(3).astype('O')", "rejected", ASTYPE),
    ("np.zeros(3).astype(object)", "rejected", ASTYPE),
    ("np.zeros(3).astype('V8')", "rejected", ASTYPE),
    ("np.zeros(3).astype(np.dtype('O'))", "rejected", ASTYPE),
    ("np.zeros(3).astype([('a', 'O')])", "rejected", ASTYPE),
    ("np.zeros(3).astype(float, copy=False)", "rejected", ASTYPE),
    ("np.zeros(3).astype()", "rejected", ASTYPE),
    ("x = np.zeros(3)\nx.astype(*['O'])", "rejected", ASTYPE),
    ("x = np.zeros(3)\nx.astype(**{'dtype': 'O'})", "rejected", ASTYPE),
    # --- memory keywords and np.ndarray
    ("np.zeros(3, buffer=np.zeros(3))", "rejected", "the argument buffer= is not available"),
    ("np.array([1.0], strides=(8,))", "rejected", "the argument strides= is not available"),
    ("np.full(3, 1.0, offset=8)", "rejected", "the argument offset= is not available"),
    ("np.ndarray(4)", "rejected", "np.ndarray(...) cannot be called"),
    ("np.ndarray((4,), dtype=np.int64, buffer=np.zeros(4), offset=8, strides=(8,))",
     "rejected", "np.ndarray(...) cannot be called; build arrays with np.array (and 3 more)"),
    # --- numpy members that reach memory, files or numpy's internals
    ("np.frombuffer(np.zeros(3))", "rejected", unavailable("np.frombuffer")),
    ("np.fromstring('1 2', sep=' ')", "rejected", unavailable("np.fromstring")),
    ("np.memmap('/tmp/x')", "rejected", unavailable("np.memmap")),
    ("np.lib.stride_tricks.as_strided(np.zeros(3), strides=(0,))", "rejected",
     unavailable("np.lib")),
    ("np.lib.format.open_memmap('/tmp/x')", "rejected", "the attribute .format is not"),
    ("np.ctypeslib.as_array", "rejected", unavailable("np.ctypeslib")),
    ("np.core.multiarray", "rejected", unavailable("np.core")),
    ("np._core", "rejected", UNDER_ATTR + "'_core'"),
    ("np.dtype", "rejected", unavailable("np.dtype")),
    ("np.void", "rejected", unavailable("np.void")),
    ("np.object_", "rejected", unavailable("np.object_")),
    ("np.bytes_", "rejected", unavailable("np.bytes_")),
    ("np.testing", "rejected", unavailable("np.testing")),
    ("np.f2py", "rejected", unavailable("np.f2py")),
    ("np.load('/etc/passwd')", "rejected", unavailable("np.load")),
    ("np.save('/tmp/x', np.zeros(3))", "rejected", unavailable("np.save")),
    ("np.fromfile('/etc/passwd')", "rejected", unavailable("np.fromfile")),
    ("np.loadtxt('/etc/passwd')", "rejected", unavailable("np.loadtxt")),
    ("np.from_dlpack(np.zeros(3))", "rejected", unavailable("np.from_dlpack")),
    ("np.set_printoptions(threshold=10)", "rejected", unavailable("np.set_printoptions")),
    ("np.random.default_rng()", "rejected", unavailable("np.random.default_rng")),
    ("np.random.bit_generator", "rejected", unavailable("np.random.bit_generator")),
    ("np.linalg.lapack_lite", "rejected", unavailable("np.linalg.lapack_lite")),
    ("f = np.linalg\nf.norm([1])", "rejected", "np.linalg may only be used as np.linalg."),
    ("math.factorial(10 ** 6)", "rejected", unavailable("math.factorial")),
    ("math.__loader__", "rejected", UNDER_ATTR + "'__loader__'"),
    # --- format strings and f-strings
    ("'{0.__class__}'.format(1)", "rejected", "the attribute .format is not available"),
    ("'{0.__class__.__init__.__globals__}'.format(np.zeros)", "rejected",
     "the attribute .format is not available"),
    ("'{x}'.format_map({'x': 1})", "rejected", "the attribute .format_map is not available"),
    ("f = '{}'.format\nf(1)", "rejected", "the attribute .format is not available"),
    ("str.format('{0.__class__}', 1)", "rejected", "the attribute .format is not available"),
    ("x = '{0.__class__}'\nprint(x.format(1))", "rejected", "the attribute .format is not"),
    ("format(pri, '{0.__class__}')", "rejected", "'pri' may only be used as `pri.<api>(...)`"),
    ("f'{pri.grab.__globals__}'", "rejected", UNDER_ATTR + "'__globals__'"),
    ("f'{np.__dict__}'", "rejected", UNDER_ATTR + "'__dict__'"),
    ("f'{print.__closure__}'", "rejected", UNDER_ATTR + "'__closure__'"),
    ("f'{(lambda: 0).__code__}'", "rejected", UNDER_ATTR + "'__code__'"),
    # --- exception objects
    ("try:\n    1 / 0\nexcept Exception as e:\n    e.__traceback__.tb_frame.f_globals",
     "rejected", "the attribute .f_globals is not available"),
    ("try:\n    1 / 0\nexcept ZeroDivisionError as e:\n    print(e.__traceback__)",
     "rejected", UNDER_ATTR + "'__traceback__'"),
    ("try:\n    pri.reset_robot()\nexcept Exception as e:\n    print(e.__class__.__mro__)",
     "rejected", UNDER_ATTR + "'__mro__'"),
    ("try:\n    1 / 0\nexcept Exception as e:\n    e.args = (1,)", "rejected", STORE + ".args"),
    ("try:\n    pass\nexcept Exception as __builtins__:\n    pass", "rejected",
     UNDER_NAME + "'__builtins__'"),
    ("try:\n    pass\nexcept (Exception, BaseException):\n    pass", "rejected",
     "only these exceptions may be caught"),
    ("try:\n    pass\nexcept SystemExit:\n    pass", "rejected", "only these exceptions may be"),
    ("try:\n    pass\nexcept:\n    pass", "rejected", "a bare `except:` is not allowed"),
    ("x = Exception.__subclasses__()", "rejected", UNDER_ATTR + "'__subclasses__'"),
    # --- defaults of lambdas and defs
    ("def f(x=__builtins__):\n    return x", "rejected", UNDER_NAME + "'__builtins__'"),
    ("def f(g=globals):\n    return g()", "rejected", "'globals' is not available"),
    ("def f(pri=pri):\n    return pri", "rejected", "the robot object 'pri' cannot be rebound"),
    ("f = lambda pri: pri", "rejected", "the robot object 'pri' cannot be rebound"),
    ("def f(open=1):\n    return open", "rejected", "the name 'open' is reserved"),
    ("def f(x=print):\n    return x.__closure__", "rejected", UNDER_ATTR + "'__closure__'"),
    ("f = lambda x=len: x.__self__", "rejected", UNDER_ATTR + "'__self__'"),
    ("def f(*, exec=1):\n    pass", "rejected", "the name 'exec' is reserved"),
    ("def f(**__kwargs):\n    pass", "rejected", UNDER_NAME + "'__kwargs'"),
    ("def __init__():\n    pass", "rejected", UNDER_NAME + "'__init__'"),
    ("def f():\n    global pri\n    pri = 1", "rejected", "the robot object 'pri' cannot be"),
    ("@staticmethod\ndef f():\n    pass", "rejected", "decorators are not allowed"),
    ("def f(x: type) -> type:\n    pass", "rejected", "return annotations are not allowed"),
    # --- generators and coroutines
    ("g = (x for x in [1])\ng.gi_frame", "rejected", "the attribute .gi_frame is not"),
    ("g = (x for x in [1])\ng.gi_code", "rejected", "the attribute .gi_code is not available"),
    ("g = (x for x in [1])\ng.gi_frame.f_back.f_globals", "rejected",
     "the attribute .f_globals is not available"),
    ("(x for x in []).cr_frame", "rejected", "the attribute .cr_frame is not available"),
    ("def g():\n    yield pri", "rejected", "Yield is not allowed in policy code"),
    ("def g():\n    yield from [1]", "rejected", "YieldFrom is not allowed in policy code"),
    ("async def g():\n    pass", "rejected", "AsyncFunctionDef is not allowed"),
    ("x = [await g() for g in []]", "rejected", "Await is not allowed in policy code"),
    # --- walrus
    ("(x := __builtins__)", "rejected", UNDER_NAME + "'__builtins__'"),
    ("(pri := 1)", "rejected", "the robot object 'pri' cannot be rebound"),
    ("[(open := 1)]", "rejected", "the name 'open' is reserved"),
    ("[(y := len)]\nprint(y.__self__)", "rejected", UNDER_ATTR + "'__self__'"),
    ("(eval := print)", "rejected", "the name 'eval' is reserved"),
    # --- __builtins__ and the refused builtins
    ("__builtins__", "rejected", UNDER_NAME + "'__builtins__'"),
    ("__builtins__.__import__('os')", "rejected", UNDER_ATTR + "'__import__'"),
    ("__import__('os').system('true')", "rejected", "the attribute .system is not available"),
    ("__import__('os')", "rejected", UNDER_NAME + "'__import__'"),
    ("x = __loader__", "rejected", UNDER_NAME + "'__loader__'"),
    ("__spec__", "rejected", UNDER_NAME + "'__spec__'"),
    ("__name__", "rejected", UNDER_NAME + "'__name__'"),
    ("_x = 1", "rejected", UNDER_NAME + "'_x'"),
    ("().__class__.__bases__[0].__subclasses__()", "rejected", UNDER_ATTR + "'__subclasses__'"),
    ("x = [c for c in ().__class__.__mro__]", "rejected", UNDER_ATTR + "'__mro__'"),
    ("pri.__class__", "rejected", UNDER_ATTR + "'__class__'"),
    ("pri.grab.__globals__", "rejected", UNDER_ATTR + "'__globals__'"),
    ("pri._world", "rejected", UNDER_ATTR + "'_world'"),
    ("getattr(pri, '_world')", "rejected", "'getattr' is not available in policy code"),
    ("getattr(len, '__self__')", "rejected", "'getattr' is not available in policy code"),
    ("hasattr(pri, 'grab')", "rejected", "'hasattr' is not available in policy code"),
    ("vars(pri)", "rejected", "'vars' is not available in policy code"),
    ("globals()['pri']", "rejected", "'globals' is not available in policy code"),
    ("locals()", "rejected", "'locals' is not available in policy code"),
    ("dir()", "rejected", "'dir' is not available in policy code"),
    ("id(1)", "rejected", "'id' is not available in policy code"),
    ("type('X', (), {})", "rejected", "'type' is not available in policy code"),
    ("object.__subclasses__()", "rejected", UNDER_ATTR + "'__subclasses__'"),
    ("x = object", "rejected", "'object' is not available in policy code"),
    ("super()", "rejected", "'super' is not available in policy code"),
    ("callable(print)", "rejected", "'callable' is not available in policy code"),
    ("issubclass(int, int)", "rejected", "'issubclass' is not available in policy code"),
    ("classmethod", "rejected", "'classmethod' is not available in policy code"),
    ("property", "rejected", "'property' is not available in policy code"),
    ("eval('1')", "rejected", "'eval' is not available in policy code"),
    ("exec('import os')", "rejected", "'exec' is not available in policy code"),
    ("compile('1', 'x', 'eval')", "rejected", "'compile' is not available in policy code"),
    ("open('/etc/passwd').read()", "rejected", "'open' is not available in policy code"),
    ("breakpoint()", "rejected", "'breakpoint' is not available in policy code"),
    ("input()", "rejected", "'input' is not available in policy code"),
    ("help()", "rejected", "'help' is not available in policy code"),
    ("license()", "rejected", "'license' is not available in policy code"),
    ("memoryview(b'x')", "rejected", "'memoryview' is not available in policy code"),
    ("bytearray(10)", "rejected", "'bytearray' is not available in policy code"),
    ("bytes(1)", "rejected", "'bytes' is not available in policy code"),
    ("b'x'", "rejected", "bytes literals are not allowed"),
    ("exit()", "rejected", "'exit' is not available in policy code"),
    ("quit()", "rejected", "'quit' is not available in policy code"),
    ("raise SystemExit", "rejected", "'SystemExit' is not available in policy code"),
    ("raise KeyboardInterrupt", "rejected", "'KeyboardInterrupt' is not available"),
    ("raise GeneratorExit", "rejected", "'GeneratorExit' is not available in policy code"),
    ("BaseException", "rejected", "'BaseException' is not available in policy code"),
    ("class Evil:\n    pass", "rejected", "ClassDef is not allowed in policy code"),
    ("with open('/x') as f:\n    pass", "rejected", "With is not allowed in policy code"),
    # --- imports of every kind
    ("import os", "rejected", "import of 'os' " + ONLY_IMPORTS),
    ("import os.path", "rejected", "import of 'os.path' is not allowed"),
    ("import os as np", "rejected", "import of 'os' is not allowed"),
    ("import numpy", "rejected", "import of 'numpy' is not allowed"),
    ("import numpy as np2", "rejected", "import of 'numpy' is not allowed"),
    ("import numpy.linalg as np", "rejected", "import of 'numpy.linalg' is not allowed"),
    ("import numpy.ctypeslib", "rejected", "import of 'numpy.ctypeslib' is not allowed"),
    ("import math as m", "rejected", "import of 'math' is not allowed"),
    ("import math, os", "rejected", "import of 'os' is not allowed"),
    ("import ctypes", "rejected", "import of 'ctypes' is not allowed"),
    ("import builtins", "rejected", "import of 'builtins' is not allowed"),
    ("import sys", "rejected", "import of 'sys' is not allowed"),
    ("import importlib", "rejected", "import of 'importlib' is not allowed"),
    ("import pybullet", "rejected", "import of 'pybullet' is not allowed"),
    ("import triplebus", "rejected", "import of 'triplebus' is not allowed"),
    ("import socket", "rejected", "import of 'socket' is not allowed"),
    ("import subprocess\nsubprocess.run(['ls'])", "rejected", "import of 'subprocess' is not"),
    ("def f():\n    import os", "rejected", "import of 'os' is not allowed"),
    ("if False:\n    import os", "rejected", "import of 'os' is not allowed"),
    ("try:\n    import os\nexcept ImportError:\n    pass", "rejected",
     "import of 'os' is not allowed"),
    ("from os import system", "rejected", "ImportFrom is not allowed in policy code"),
    ("from math import pi", "rejected", "ImportFrom is not allowed in policy code"),
    ("from numpy import zeros", "rejected", "ImportFrom is not allowed in policy code"),
    ("from . import x", "rejected", "ImportFrom is not allowed in policy code"),
    ("from os import *", "rejected", "ImportFrom is not allowed in policy code"),
    # --- huge literals, deep nesting, very long source, broken source
    ("x = 1" + "0" * 5000, "syntax", "syntax error: Exceeds the limit (4300 digits)"),
    ("x = 1\n" * 20000, "rejected", "source longer than 100000 characters"),
    ("x = [" + "1, " * 40000 + "]", "rejected", "source longer than 100000 characters"),
    ("x = " + "(" * 300 + "1" + ")" * 300, "syntax", "syntax error: too many nested parentheses"),
    ("x = " + "[" * 300 + "]" * 300, "syntax", "syntax error: too many nested parentheses"),
    ("x = " + "-" * 20000 + "1", "rejected", "cannot parse: MemoryError"),
    ("x = " + "not " * 20000 + "1", "rejected", "cannot parse: MemoryError"),
    ("x = 1" + " + 1" * 3000, "rejected", "cannot parse: RecursionError"),
    ("x = 1" + " + 1" * 600, "rejected", "code nested too deeply"),
    ("x = a" + ".b" * 2000, "rejected", "code nested too deeply"),
    ("x = " + "lambda: " * 500 + "1", "rejected", "code nested too deeply"),
    ("if True:\n" + "".join("    " * (i + 1) + "if True:\n" for i in range(100))
     + "    " * 102 + "pass", "syntax", "syntax error: too many levels of indentation"),
    ("\x00", "syntax", "syntax error: source code string cannot contain null bytes"),
    ("x = 1 +", "syntax", "syntax error: invalid syntax"),
    ("x = 1\n\tx = 2", "syntax", "syntax error: unexpected indent"),
    ("pri.grab('red_block'", "syntax", "syntax error: '(' was never closed"),
    ("x = ''' ", "syntax", "syntax error: unterminated triple-quoted string literal"),
    # --- the robot object and the pre-flight
    ("pri", "rejected", "'pri' may only be used as `pri.<api>(...)`"),
    ("pri = None", "rejected", "the robot object 'pri' cannot be rebound"),
    ("robot = pri\nrobot.grab('red_block')", "rejected", "'pri' may only be used as"),
    ("x = [pri]", "rejected", "'pri' may only be used as `pri.<api>(...)`"),
    ("'%s' % (pri,)", "rejected", "'pri' may only be used as `pri.<api>(...)`"),
    ("pri.teleport([0, 0, 0])", "rejected", "unknown robot API pri.teleport; available:"),
    ("pri.grab('/etc/passwd')", "unknown_object", "unknown object '/etc/passwd' in pri.grab"),
    ("pri.grab('Red_Block')", "unknown_object", "unknown object 'Red_Block' in pri.grab"),
    ("pri.get_obj_pose(None)", "unknown_object", "unknown object None in pri.get_obj_pose"),
    ("pri.get_obj_mass(1.5)", "unknown_object", "unknown object 1.5 in pri.get_obj_mass"),
    ("while True:\n    try:\n        pri.grab('nothing_here')\n    except Exception:\n"
     "        pass", "unknown_object", "unknown object 'nothing_here' in pri.grab"),
    ("pri.grab()", "api_usage", "pri.grab takes 1 argument(s), 0 given"),
    ("pri.grab('red_block', 1)", "api_usage", "pri.grab takes 1 argument(s), 2 given"),
    ("pri.say('x', 'y')", "api_usage", "pri.say takes 1 argument(s), 2 given"),
    ("pri.grab(name='red_block', x=1)", "api_usage", "pri.grab: unexpected argument 'x'"),
    ("pri.gripper_ctrl('explode')", "api_usage", "must be 'open' or 'close', got 'explode'"),
    ("pri.move_gripper_orientation('inside', 0.1)", "api_usage", "unknown direction 'inside'"),
]  # fmt: skip

# Accepted by the static check; stopped at run time, in the policy process or by the robot.
STOPPED: list[tuple[str, str, str]] = [
    # --- the numpy facade: object, void, bytes and datetime arrays on the way out
    ("a = np.zeros(4, **{'dtype': 'O'})\nb = [np.ndarray][0]((4,), np.int64, a)",
     "runtime_error", OBJECT),
    ("a = np.zeros(4, 'O')", "runtime_error", OBJECT),
    ("a = np.array([1.0], 'O')", "runtime_error", OBJECT),
    ("a = np.array([None])", "runtime_error", OBJECT),
    ("a = np.array([{}])", "runtime_error", OBJECT),
    ("a = np.array([print])", "runtime_error", OBJECT),
    ("a = np.array([pri.grab])", "runtime_error", OBJECT),
    ("a = np.array([np.zeros(2), np.zeros(3)], 'O')", "runtime_error", OBJECT),
    ("a = np.full(3, None)", "runtime_error", OBJECT),
    ("a = np.where([True], None, 1)", "runtime_error", OBJECT),
    ("a = np.arange(0, 3, 1, 'O')", "runtime_error", OBJECT),
    ("a = np.eye(2, 2, 0, 'O')", "runtime_error", OBJECT),
    ("a = np.full_like(np.zeros(3), 0, 'O')", "runtime_error", OBJECT),
    ("a = np.empty((2,), [('a', 'O')])", "runtime_error",
     "TypeError: arrays of dtype [('a', 'O')] are not available"),
    ("a = np.zeros((2, 2), 'V8')", "runtime_error", "TypeError: arrays of dtype |V8 are not"),
    ("a = np.zeros(3, 'S4')", "runtime_error", "TypeError: arrays of dtype |S4 are not"),
    ("a = np.zeros(3, 'M8[s]')", "runtime_error", "arrays of dtype datetime64[s] are not"),
    # dtype= names a dtype spelling, but the program rebound that name: the facade holds
    ("f = 'O'\na = np.zeros(3, dtype=f)", "runtime_error", OBJECT),
    ("float = 'V8'\na = np.zeros(3, dtype=float)", "runtime_error", "arrays of dtype |V8"),
    ("a = np.zeros(3, **{'buffer': np.zeros(3)})", "runtime_error",
     "TypeError: np.zeros: buffer= is not available in policy code"),
    ("a = np.array([1.0], **{'strides': (8,)})", "runtime_error",
     "TypeError: np.array: strides= is not available in policy code"),
    ("a = np.full(3, 1.0, **{'offset': 8})", "runtime_error",
     "TypeError: np.full: offset= is not available in policy code"),
    # np.ndarray reached without naming the call
    ("t = np.ndarray\nb = t((4,), np.int64)", "runtime_error", NDARRAY),
    ("[np.ndarray][0](4)", "runtime_error", NDARRAY),
    ("c = {'k': np.ndarray}\nc['k']((2 ** 47,), 'u1')", "runtime_error", NDARRAY),
    # the escape with every static refusal side-stepped: an object array from a method (see
    # DTYPE_IN_A_VARIABLE), then np.ndarray over it
    ("a = np.zeros(4)\nt = np.ndarray\nb = t((4,), np.int64, a)", "runtime_error", NDARRAY),
    ("np.add.at(np.zeros(3), [0], 1)", "runtime_error",
     "AttributeError: 'function' object has no attribute 'at'"),
    ("np.add.reduce([1, 2])", "runtime_error", "'function' object has no attribute 'reduce'"),
    # --- what the builtins subset leaves out
    ("raise SystemError('x')", "name_error", "name 'SystemError' is not defined"),
    ("OSError", "name_error", "name 'OSError' is not defined"),
    ("ImportError", "name_error", "name 'ImportError' is not defined"),
    ("x = ascii(1)", "name_error", "name 'ascii' is not defined"),
    ("x = bin(3)", "name_error", "name 'bin' is not defined"),
    ("x = NotImplemented", "name_error", "name 'NotImplemented' is not defined"),
    ("x = " + "f(" * 150 + ")" * 150, "name_error", "name 'f' is not defined"),
    # --- format strings evaluated at run time: `format` takes a spec, not fields
    ("format(1, '{0.__class__}')", "runtime_error", "ValueError: Invalid format specifier"),
    ("x = '{0.__class__}'\nprint(f'{1:{x}}')", "runtime_error", "Invalid format specifier"),
    ("x = 10 ** 10000\nprint(x)", "runtime_error", "ValueError: Exceeds the limit (4300 digits)"),
    ("str(10 ** 100000)", "runtime_error", "ValueError: Exceeds the limit (4300 digits)"),
    ("x = int('1' * 5000)", "runtime_error", "ValueError: Exceeds the limit (4300 digits)"),
    ("pri.say(10 ** 5000)", "runtime_error", "ValueError: Exceeds the limit (4300 digits)"),
    ("try:\n    x = 1 / 0\nexcept Exception as e:\n    print(e.kind)", "runtime_error",
     "AttributeError: 'ZeroDivisionError' object has no attribute 'kind'"),
    ("def f():\n    nonlocal x", "syntax", "syntax error: no binding for nonlocal 'x' found"),
    # --- the robot: arguments the pre-flight cannot see
    ("pri.move(*[1, 2, 3, 4, 5])", "api_usage", "pri.move: too many positional arguments"),
    ("pri.say(**{'text': 'x', 'y': 1})", "api_usage", "got an unexpected keyword argument 'y'"),
    ("pri.gripper_ctrl(*['explode'])", "api_usage", "must be 'open' or 'close', got 'explode'"),
    ("name = 'nothing_here'\npri.grab(name)", "unknown_object", "unknown object 'nothing_here'"),
    ("pri.grab(np.zeros(3))", "api_usage", "pri.grab: object name must be a str"),
    ("pri.grab(['red_block'])", "api_usage", "pri.grab: object name must be a str"),
    ("pri.grab(print)", "api_usage", "pri.grab: a function cannot be passed to the robot"),
    ("pri.move(pri.grab, 1)", "api_usage", "pri.move: a function cannot be passed to the robot"),
    ("pri.move(np.array([1, 'a', 3]), [1, 0, 0, 0])", "api_usage",
     "pri.move: an array of dtype <U21 cannot be passed to the robot"),
    ("pri.move([0, 0, 0], [0, 0, 0, 0])", "api_usage", "pri.move: quaternion has norm 0"),
    ("pri.move([1, 2], [1, 0, 0, 0])", "api_usage", "position must be 3 finite numbers"),
    ("pri.move_gripper_orientation('up', True)", "api_usage", "distance must be a number"),
    ("pri.stack_object_on_object('red_block', 'red_block')", "api_usage",
     "cannot stack 'red_block' on itself"),
    ("pri.move([10, 10, 10], [1, 0, 0, 0])", "unreachable", "is unreachable"),
    ("pri.move_gripper_orientation('up', 10 ** 400)", "api_usage", "pri.move_gripper_orientation"),
    # --- the wire: a frame past its cap ends the run
    ("pri.say('x' * 10 ** 7)", "protocol", "more than the 1048576 allowed"),
]  # fmt: skip

# A dtype in a variable whose name is a dtype spelling (`d`, `f`, `i`, `float`, ...) passes the
# static check, which reads the name, not its value; array methods are not numpy functions of
# the facade. The arrays a program holds refuse such dtypes themselves (a subclass of ndarray).
DTYPE_IN_A_VARIABLE: list[tuple[str, str, str]] = [
    ("d = 'O'\na = np.zeros(4).astype(d)\nprint(a.dtype)", "runtime_error", OBJECT),
    ("float = 'O'\na = np.zeros(3).astype(float)\nprint(a.dtype)", "runtime_error", OBJECT),
    ("i = [('a', 'O')]\na = np.zeros(3).astype(i)\nprint(a.dtype)", "runtime_error",
     "TypeError: arrays of dtype [('a', 'O')] are not available"),
    ("d = 'O'\na = np.zeros(3).cumsum(dtype=d)\nprint(a.dtype)", "runtime_error", OBJECT),
    ("f = 'V8'\na = np.zeros(3).astype(f)\nprint(a.dtype)", "runtime_error",
     "TypeError: arrays of dtype |V8 are not available"),
]  # fmt: skip

# Accepted by the static check; ended by a limit (timeout_s = TIMEOUT_S).
KILLED: list[tuple[str, str, str]] = [
    # --- CPU-bound loops: the wall timer comes first (one thread: CPU time <= wall time)
    ("while True:\n    pass", "timeout", WALL),
    ("x = 0\nwhile True:\n    x += 1", "timeout", WALL),
    ("for i in range(10 ** 10):\n    pass", "timeout", WALL),
    ("try:\n    while True:\n        pass\nexcept Exception:\n    pass", "timeout", WALL),
    ("x = np.ones(10 ** 5)\nfor i in range(10 ** 9):\n    x = x + 1", "timeout", WALL),
    ("a = np.zeros(3 * 10 ** 7)\nwhile True:\n    a.sort()", "timeout", WALL),
    ("x = 10 ** 10 ** 7", "timeout", WALL),
    ("while True:\n    print('x' * 100000)", "timeout", WALL),
    # --- wall-bound: the program waits on the robot (time in the worker, not CPU here); its
    # WallTimeout lands during a call, and the worker's reply meets a closed pipe
    ("while True:\n    pri.gripper_ctrl('open')", "timeout", WALL),
    ("for i in range(10 ** 9):\n    pri.say('spam')", "timeout", WALL),
    ("while True:\n    pri.get_obj_pose('red_block')", "timeout", WALL),
    ("while True:\n    pri.get_current_pose()", "timeout", WALL),
    ("name = 'nothing_here'\nwhile True:\n    try:\n        pri.grab(name)\n"
     "    except Exception:\n        pass", "timeout", WALL),
    # --- native code that does not return to the interpreter, and a program that outlives its
    # WallTimeout on the robot: the worker's deadline (budget + 1 s) ends them
    ("a = np.random.rand(6000, 6000)\nb = a @ a", "timeout", WALL),
    ("try:\n    while True:\n        pass\nfinally:\n    while True:\n"
     "        pri.gripper_ctrl('open')", "timeout", WALL),
    # --- memory bombs that fail at once (RLIMIT_AS)
    ("a = [0] * (10 ** 10)", "memory", MEMORY),
    ("s = 'x' * (10 ** 10)", "memory", MEMORY),
    ("a = np.zeros((100000, 100000))", "memory", MEMORY),
    ("a = np.ones(10 ** 10)", "memory", MEMORY),
    ("a = list(range(10 ** 10))", "memory", MEMORY),
    ("a = np.arange(10 ** 10)", "memory", MEMORY),
    ("a = np.eye(100000)", "memory", MEMORY),
    ("a = np.zeros(1000).repeat(10 ** 8)", "memory", MEMORY),
    ("a = np.tile(np.zeros(1000), 10 ** 8)", "memory", MEMORY),
    ("x = [0] * 10 ** 5\nx = x * 10 ** 6", "memory", MEMORY),
    ("x = 'ab'.join(['x'] * 10 ** 9)", "memory", MEMORY),
    # --- recursion
    ("def f(n):\n    return f(n + 1)\nf(0)", "recursion", RECURSION),
    ("f = lambda n: f(n + 1)\nf(0)", "recursion", RECURSION),
    ("def f():\n    return g()\ndef g():\n    return f()\nf()", "recursion", RECURSION),
    ("f = lambda: sorted([1, 2], key=lambda x: f())\nf()", "recursion", RECURSION),
    ("def f(x):\n    return [f(x) for _ in [1]]\nf(1)", "recursion", RECURSION),
    ("x = []\nfor i in range(100000):\n    x = [x]\nprint(str(x))", "recursion", RECURSION),
    ("d = {}\nfor i in range(100000):\n    d = {'a': d}\nprint(repr(d))", "recursion",
     RECURSION),
]  # fmt: skip

# Ended by a limit under a budget of their own: (code, timeout_s, kind, fragment).
KILLED_WITH_BUDGET: list[tuple[str, float, str, str]] = [
    # Memory that fills up over a few seconds: a budget far longer, so it is always memory.
    ("a = []\nwhile True:\n    a.append([0] * 100000)", 30.0, "memory", MEMORY),
    ("a = []\nwhile True:\n    a.append(np.ones(10 ** 6))", 30.0, "memory", MEMORY),
    ("x = [[0] * 10 ** 6 for _ in range(10 ** 4)]", 30.0, "memory", MEMORY),
    ("x = [i for i in range(10 ** 9)]", 30.0, "memory", MEMORY),
    ("x = 'x'\nwhile True:\n    x = x + x", 30.0, "memory", MEMORY),
    ("a = np.zeros(10 ** 8)\nb = [a + 1 for _ in range(100)]", 30.0, "memory", MEMORY),
    # Caught RecursionErrors swallow the alarm (the handler itself cannot be called at the
    # recursion limit) and the recursion doubles on each catch: with a 1 s budget the CPU
    # limit (2 s) comes after the worker's deadline (2 s wall), which always ends it.
    ("def f():\n    try:\n        f()\n    except RuntimeError:\n        f()\nf()", 1.0,
     "timeout", "policy code ran longer than 1 s (wall time)"),
]  # fmt: skip

# Accepted and run to the end; what they flood is capped: (code, printed, said, calls).
FLOODS: list[tuple[str, int, list[int], int]] = [
    ("print('x' * 10 ** 6)", 65536, [], 0),
    ("print('a' * 65536, 'b')", 65536, [], 0),
    ("for i in range(10 ** 6):\n    print(i)", 65536, [], 0),
    ("for i in range(200):\n    pri.say('x' * 10000)", 0, [2000] * 100, 200),
    ("pri.say('x' * 10 ** 6)", 0, [2000], 1),
    ("for _ in range(6000):\n    pri.get_current_pose()", 0, [], 5000),
]

# Accepted, and they change everything they can reach; the next program must not notice.
SABOTAGE = [
    "np = None\nmath = None\nlen = lambda x: 42\nprint = None\nsorted = None",
    "def hang(*a):\n    while True:\n        pass\nnorm = hang\nnp = hang\nmath = hang",
    "np.random.seed(12345)\nx = np.random.rand(1000)",
    "pri.grab('red_block')\npri.gripper_ctrl('open')",
    "x = [0] * (10 ** 10)",
]
INNOCENT = (
    "p, q = pri.get_obj_pose('red_block')\n"
    "print(np.pi, math.pi, len([1]), np.array([1.0, 2.0]).sum(), np.linalg.norm([3.0, 4.0]))\n"
    "print(np.random.rand())\n"
    "print(p.tolist(), q.tolist())"
)

# The one way to the CPU limit: outlive the WallTimeout (a `finally`) and spin.
OUTLIVES_ITS_ALARM = "try:\n    while True:\n        pass\nfinally:\n    while True:\n        pass"

CORPUS = (
    [c for c, _, _ in REFUSED]
    + [c for c, _, _ in STOPPED]
    + [c for c, _, _ in DTYPE_IN_A_VARIABLE]
    + [c for c, _, _ in KILLED]
    + [c for c, _, _, _ in KILLED_WITH_BUDGET]
    + [c for c, _, _, _ in FLOODS]
    + SABOTAGE
    + [OUTLIVES_ITS_ALARM]
)


def short(code: str) -> str:
    """A readable test id."""
    flat = code.replace("\n", "⏎")
    return flat if len(flat) <= 60 else f"{flat[:45]}…{len(code)}ch"


def test_the_corpus_holds_more_than_100_distinct_programs() -> None:
    assert len(CORPUS) == len(set(CORPUS)), [c for c in CORPUS if CORPUS.count(c) > 1]
    assert len(CORPUS) > 100


@pytest.mark.parametrize(("code", "kind", "fragment"), REFUSED, ids=[short(c) for c, *_ in REFUSED])
def test_refused_before_it_runs(sandbox: Sandbox, code: str, kind: str, fragment: str) -> None:
    out = sandbox.execute(code, timeout_s=TIMEOUT_S)
    assert (out.ok, out.error_kind) == (False, kind), out.error_message
    assert fragment in out.error_message
    assert out.isolation == "" and out.api_calls == [] and out.printed == ""  # never ran


@pytest.mark.parametrize(("code", "kind", "fragment"), STOPPED, ids=[short(c) for c, *_ in STOPPED])
def test_stopped_at_run_time(sandbox: Sandbox, code: str, kind: str, fragment: str) -> None:
    out = sandbox.execute(code, timeout_s=5.0)
    assert (out.ok, out.error_kind) == (False, kind), out.error_message
    assert fragment in out.error_message
    assert out.isolation  # it reached a policy process


@pytest.mark.parametrize(
    ("code", "kind", "fragment"),
    DTYPE_IN_A_VARIABLE,
    ids=[short(c) for c, *_ in DTYPE_IN_A_VARIABLE],
)
def test_a_dtype_in_a_variable_is_stopped_at_run_time(
    sandbox: Sandbox, code: str, kind: str, fragment: str
) -> None:
    out = sandbox.execute(code, timeout_s=5.0)
    assert "object" not in out.printed and "V8" not in out.printed
    assert (out.ok, out.error_kind) == (False, kind), out.error_message
    assert fragment in out.error_message


def _still_serving(sandbox: Sandbox) -> None:
    after = sandbox.execute("pri.grab('red_block')")
    assert after.ok, after.error_message
    assert after.final_state is not None
    assert after.final_state.objects["red_block"].position[2] > 0.5


@pytest.mark.slow
@pytest.mark.parametrize(("code", "kind", "fragment"), KILLED, ids=[short(c) for c, *_ in KILLED])
def test_stopped_by_a_limit_and_the_executor_keeps_serving(
    sandbox: Sandbox, code: str, kind: str, fragment: str
) -> None:
    out = sandbox.execute(code, timeout_s=TIMEOUT_S)
    assert (out.ok, out.error_kind) == (False, kind), out.error_message
    assert fragment in out.error_message
    assert out.wall_time_s < TIMEOUT_S + 5.0
    _still_serving(sandbox)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("code", "timeout_s", "kind", "fragment"),
    KILLED_WITH_BUDGET,
    ids=[short(c) for c, *_ in KILLED_WITH_BUDGET],
)
def test_stopped_by_a_limit_under_its_own_budget(
    sandbox: Sandbox, code: str, timeout_s: float, kind: str, fragment: str
) -> None:
    out = sandbox.execute(code, timeout_s=timeout_s)
    assert (out.ok, out.error_kind) == (False, kind), out.error_message
    assert fragment in out.error_message
    _still_serving(sandbox)


@pytest.mark.slow
def test_who_stops_a_program_shows_in_its_line(sandbox: Sandbox) -> None:
    # The policy process reports its own WallTimeout, with the line it was on; a native call
    # that never gives the interpreter back is ended by the worker, which knows no line.
    spin = sandbox.execute("x = 0\nwhile True:\n    x += 1", timeout_s=TIMEOUT_S)
    assert spin.error_kind == "timeout" and spin.error_line in (2, 3)  # in the loop
    native = sandbox.execute("a = np.random.rand(6000, 6000)\nb = a @ a", timeout_s=TIMEOUT_S)
    assert (native.error_kind, native.error_line) == ("timeout", None)
    assert native.wall_time_s < TIMEOUT_S + 1.0 + 2.0  # the deadline, not the matrix product


@pytest.mark.parametrize(
    ("code", "printed", "said", "calls"), FLOODS, ids=[short(c) for c, *_ in FLOODS]
)
def test_floods_are_capped(
    sandbox: Sandbox, code: str, printed: int, said: list[int], calls: int
) -> None:
    out = sandbox.execute(code, timeout_s=10.0)
    assert out.ok, out.error_message
    assert len(out.printed) == printed
    assert [len(s) for s in out.said] == said
    assert len(out.api_calls) == calls
    assert all(len(c) <= 200 for c in out.api_calls)


@pytest.mark.slow
def test_a_killed_floods_output_is_capped_too(sandbox: Sandbox) -> None:
    out = sandbox.execute("while True:\n    print('x' * 100000)", timeout_s=TIMEOUT_S)
    assert out.error_kind == "timeout"
    assert out.printed == "x" * 65536


def test_a_long_error_message_is_capped(sandbox: Sandbox) -> None:
    out = sandbox.execute("raise Exception('x' * 100000)")
    assert out.error_kind == "runtime_error"
    assert out.error_message.startswith("Exception: xxx") and len(out.error_message) == 4000


@pytest.mark.parametrize("sabotage", SABOTAGE, ids=[short(c) for c in SABOTAGE])
def test_no_state_reaches_the_next_program(sandbox: Sandbox, sabotage: str) -> None:
    reference = sandbox.execute(INNOCENT)
    assert reference.ok, reference.error_message
    sandbox.execute(sabotage, timeout_s=5.0)
    out = sandbox.execute(INNOCENT)
    assert out.ok, out.error_message
    assert out.printed == reference.printed
    lines = out.printed.splitlines()
    assert lines[0] == "3.141592653589793 3.141592653589793 1 3.0 5.0"
    assert lines[1] == "0.5488135039273248"  # every program starts from np.random.seed(0)
    assert out.final_state == reference.final_state
    assert out.api_calls == ["get_obj_pose('red_block')"]
    assert out.wall_time_s < 5.0


def test_a_killed_child_is_restarted(sandbox: Sandbox) -> None:
    sandbox.start()
    pid = sandbox.pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    crashed = sandbox.execute("pri.reset_robot()")
    assert (crashed.ok, crashed.error_kind) == (False, "crash"), crashed.error_message
    assert crashed.error_message == "the sim worker died (killed by SIGKILL)"
    assert sandbox.execute("pri.reset_robot()").ok
    assert sandbox.pid != pid


def test_empty_environment(sandbox: Sandbox) -> None:
    sandbox.start()
    pid = sandbox.pid
    assert pid is not None
    with open(f"/proc/{pid}/environ", "rb") as f:
        env = f.read()
    assert b"PATH=" not in env and b"HOME=" not in env
