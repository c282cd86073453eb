"""What a policy program's namespace holds: facades of numpy and math, and a builtins subset.

A program never sees a real module. `np` is a fresh object whose members are the allowed
numpy functions (`triplebus.policy.names`), each checked on the way out: an array of an
object, void, string-of-bytes or datetime dtype is refused, and so are the constructor
arguments that reinterpret memory (`buffer=`, `strides=`, `offset=`). The arrays handed out
are of the subclass `array`, which refuses those dtypes for every array derived from it.
`np.ndarray` works with `isinstance` but cannot be called. `math` is a fresh object with the
allowed math functions. `print` keeps a bounded amount of text in a closure the program
cannot reach.

This is the language layer, one of several: the policy process runs in its own namespaces
under seccomp, new for every program, so what a program does to these objects dies with it.
"""

from __future__ import annotations

import builtins
import functools
import math
import sys
import types
from collections.abc import Callable
from typing import Any

import numpy as np
from triplebus.policy.names import (
    MATH_MEMBERS,
    NUMPY_MEMBERS,
    NUMPY_SUBMODULE_MEMBERS,
    NUMPY_TYPES,
    SAFE_BUILTIN_NAMES,
)

__all__ = [
    "ALLOWED_DTYPE_KINDS",
    "Printer",
    "array",
    "make_math",
    "make_numpy",
    "policy_array",
    "safe_builtins",
]

ALLOWED_DTYPE_KINDS = frozenset("biufcU")
"""numpy dtype kinds a program may hold: booleans, integers, floats, complex, text."""

_MEMORY_KEYWORDS = frozenset({"buffer", "strides", "offset"})
_CONSTANTS = {"pi": np.pi, "e": np.e, "inf": np.inf, "nan": np.nan}


class array(np.ndarray):  # lower case: its repr then reads as numpy's own, "array([...])"
    """The arrays a program holds: numpy arrays that cannot take a non-numeric dtype.

    numpy calls `__array_finalize__` for every array made from one of these (a method's
    result, an operator's, `astype`, a slice), so an object array cannot come out of one,
    however the method was reached (as a value, through `map`, with `*args`, or by numpy
    promoting a too-large int to object).
    """

    def __array_finalize__(self, obj: Any) -> None:
        if self.dtype.kind not in ALLOWED_DTYPE_KINDS:
            raise TypeError(
                f"arrays of dtype {self.dtype} are not available in policy code; "
                "use numbers (dtype=float or int)"
            )


def policy_array(value: Any) -> Any:
    """`value` with every numpy array in it (top level or in a tuple/list) as an `array`."""
    if type(value) is np.ndarray:
        _refuse_dtype(value)
        return value.view(array)
    if isinstance(value, tuple | list) and any(type(v) is np.ndarray for v in value):
        items = [policy_array(v) for v in value]
        if hasattr(value, "_fields"):  # a named tuple (np.linalg.svd's SVDResult, ...)
            return type(value)(*items)
        return type(value)(items)
    return value


def _refuse_dtype(value: Any) -> None:
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in ALLOWED_DTYPE_KINDS:
            raise TypeError(
                f"arrays of dtype {value.dtype} are not available in policy code; "
                "use numbers (dtype=float or int)"
            )
    elif isinstance(value, tuple | list):
        for item in value:
            if isinstance(item, np.ndarray):
                _refuse_dtype(item)


def _checked(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(fn)
    def call(*args: Any, **kwargs: Any) -> Any:
        bad = _MEMORY_KEYWORDS.intersection(kwargs)
        if bad:
            raise TypeError(f"np.{name}: {sorted(bad)[0]}= is not available in policy code")
        out = fn(*args, **kwargs)
        _refuse_dtype(out)
        return policy_array(out)

    return call


class _NdarrayType(type):
    def __instancecheck__(cls, obj: object) -> bool:
        return isinstance(obj, np.ndarray)


class _Ndarray(metaclass=_NdarrayType):
    """`np.ndarray` for `isinstance(x, np.ndarray)`; calling it is refused (it takes a raw
    buffer, strides and an offset: the way to forge objects in memory)."""

    def __new__(cls, *args: Any, **kwargs: Any) -> _Ndarray:
        raise TypeError("np.ndarray(...) cannot be called in policy code; use np.array")


class _ScalarTypeMeta(type):
    def __instancecheck__(cls, obj: object) -> bool:
        return isinstance(obj, cls.__mro__[1])  # any real numpy scalar of that type


def _scalar_type(real: type) -> type:
    """`np.float64` and its kin for programs: numpy still reads them as their dtype (they
    subclass it) and `isinstance` sees every real scalar, but a call hands out `array`s:
    `np.float64([1.0, 2.0])` is an array, and would otherwise be a plain ndarray whose
    methods make object arrays."""

    def new(cls: type, *args: Any, **kwargs: Any) -> Any:
        return policy_array(real(*args, **kwargs))

    return _ScalarTypeMeta(real.__name__, (real,), {"__new__": new, "__doc__": real.__doc__})


def _namespace(name: str, members: dict[str, Any]) -> types.SimpleNamespace:
    ns = types.SimpleNamespace(**members)
    ns.__name__ = name  # shown in reprs and error messages
    return ns


def make_numpy() -> types.SimpleNamespace:
    """A fresh `np` for one program."""
    members: dict[str, Any] = {}
    for name in NUMPY_MEMBERS:
        if name in _CONSTANTS:
            members[name] = _CONSTANTS[name]
        elif name in NUMPY_TYPES:
            members[name] = _scalar_type(getattr(np, name))
        elif name == "ndarray":
            members[name] = _Ndarray
        else:
            members[name] = _checked(name, getattr(np, name))
    for sub, names in NUMPY_SUBMODULE_MEMBERS.items():
        module = getattr(np, sub)
        members[sub] = _namespace(
            f"np.{sub}", {n: _checked(f"{sub}.{n}", getattr(module, n)) for n in names}
        )
    return _namespace("np", members)


def make_math() -> types.SimpleNamespace:
    """A fresh `math` for one program (its members are immutable builtins and floats)."""
    return _namespace("math", {name: getattr(math, name) for name in MATH_MEMBERS})


class Printer:
    """Collects what a program prints, up to `limit` characters; the rest is dropped.

    The program gets `self.print`, a closure: without dunder access (which the static check
    refuses) it cannot reach the buffer or the limit; the worker caps the output again.
    """

    def __init__(self, limit: int) -> None:
        parts: list[str] = []
        size = [0]

        def print_(*args: Any, sep: Any = " ", end: Any = "\n", **_: Any) -> None:
            if size[0] >= limit:
                return
            text = str(sep).join(str(a) for a in args) + str(end)
            text = text[: limit - size[0]]
            parts.append(text)
            size[0] += len(text)

        print_.__name__ = "print"
        self.print = print_
        self._parts = parts

    def text(self) -> str:
        return "".join(self._parts)


def _loaded_numpy_module(
    name: str, globals: Any = None, locals: Any = None, fromlist: Any = (), level: int = 0
) -> Any:
    """`__import__` for numpy's C code only: it succeeds for numpy modules already loaded.

    numpy's C functions import helpers lazily (`ndarray.sum` fetches `numpy._core._methods`),
    and CPython looks `__import__` up in the builtins of the frame that is running: the
    program's. Without one those calls fail with KeyError; with the real one a program could
    import anything. This one loads nothing and knows only numpy. Program code cannot name
    it (the static check refuses dunder names and `import`).
    """
    # CPython's C-level import (PyImport_Import) calls this for its side effect only and then
    # reads sys.modules itself, so nothing needs to be handed back: a module given to the
    # caller would be a real one, which is what the facades exist to keep from programs.
    if level != 0 or not name.startswith("numpy.") or name not in sys.modules:
        raise ImportError(f"import of {name!r} is not available in policy code")
    return None


def safe_builtins(printer: Printer) -> dict[str, Any]:
    """Exactly the builtins a policy may use, with `print` bound to `printer`."""
    out = {n: getattr(builtins, n) for n in SAFE_BUILTIN_NAMES if n != "print"}
    out["print"] = printer.print
    out["__import__"] = _loaded_numpy_module
    return out
