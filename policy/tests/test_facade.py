"""The facades a policy program's namespace is built from, in-process: `np`, `math`, `print`
and the builtins subset (`triplebus.policy._facade`).

These objects are the language layer *without* the static check in front of it: everything
asserted here holds for a program that may name dunders. Where the facade alone does not hold
(the wrappers and the printer are ordinary Python functions, so `__wrapped__` and
`__closure__` reach what they hide; a view changes an array's dtype without making a new
array), a test says so; `services/sim/tests/test_language_layer.py`
shows what the layers behind it do about that.
"""

from __future__ import annotations

import builtins
import math
import sys
import types
from typing import Any

import numpy as np
import pytest
from triplebus.policy._facade import (
    ALLOWED_DTYPE_KINDS,
    Printer,
    make_math,
    make_numpy,
    safe_builtins,
)
from triplebus.policy.names import (
    MATH_MEMBERS,
    NUMPY_MEMBERS,
    NUMPY_SUBMODULE_MEMBERS,
    NUMPY_TYPES,
    SAFE_BUILTIN_NAMES,
)

REFUSED_DTYPE = "are not available in policy code"


def members(ns: types.SimpleNamespace) -> set[str]:
    """What a program can reach on a facade by plain attribute access (its `__name__` aside)."""
    return set(vars(ns)) - {"__name__"}


@pytest.fixture
def fnp() -> types.SimpleNamespace:
    return make_numpy()


# --- what is there, and nothing else ----------------------------------------------------------


def test_numpy_facade_has_exactly_the_allowed_members(fnp: types.SimpleNamespace) -> None:
    assert members(fnp) == NUMPY_MEMBERS | set(NUMPY_SUBMODULE_MEMBERS)
    for sub, names in NUMPY_SUBMODULE_MEMBERS.items():
        assert members(getattr(fnp, sub)) == names, sub
    assert isinstance(fnp, types.SimpleNamespace) and fnp is not np
    assert fnp.__name__ == "np" and fnp.linalg.__name__ == "np.linalg"


@pytest.mark.parametrize(
    "name",
    ["load", "save", "frombuffer", "fromstring", "fromfile", "memmap", "lib", "ctypeslib",
     "dtype", "void", "object_", "bytes_", "str_", "core", "testing", "set_printoptions",
     "seterr", "from_dlpack", "asanyarray", "ascontiguousarray", "__builtins__", "_core"],
)  # fmt: skip
def test_numpy_facade_lacks_everything_else(fnp: types.SimpleNamespace, name: str) -> None:
    assert not hasattr(fnp, name)


def test_numpy_submodules_lack_their_other_members(fnp: types.SimpleNamespace) -> None:
    for name in ("lapack_lite", "matrix_power", "LinAlgError", "_umath_linalg"):
        assert not hasattr(fnp.linalg, name)
    for name in ("default_rng", "bit_generator", "Generator", "RandomState", "mtrand"):
        assert not hasattr(fnp.random, name)


def test_numpy_constants_and_types_are_plain_values(fnp: types.SimpleNamespace) -> None:
    assert (fnp.pi, fnp.e, fnp.inf) == (math.pi, math.e, math.inf)
    assert math.isnan(fnp.nan)
    assert all(type(getattr(fnp, c)) is float for c in ("pi", "e", "inf", "nan"))
    for name in NUMPY_TYPES:
        # numpy reads the facade's type as its own dtype, and every real scalar is one of it
        kind = getattr(fnp, name)
        assert issubclass(kind, getattr(np, name)) and np.dtype(kind) == np.dtype(name)
        assert isinstance(getattr(np, name)(1), kind)
    assert fnp.float64(2) == 2.0
    # called on a list it hands out an array that refuses non-numeric dtypes
    made = fnp.float64([1.0, 2.0])
    assert type(made).__name__ == "array"
    with pytest.raises(TypeError, match="dtype object"):
        list(map(made.astype, ["O"]))


def test_named_tuples_of_arrays_keep_their_type(fnp: types.SimpleNamespace) -> None:
    svd = fnp.linalg.svd(fnp.eye(2))
    assert type(svd).__name__ == "SVDResult" and type(svd.U).__name__ == "array"
    assert type(fnp.linalg.eig(fnp.eye(2))).__name__ == "EigResult"


def test_numpy_functions_are_wrappers_that_still_compute(fnp: types.SimpleNamespace) -> None:
    assert fnp.zeros is not np.zeros and fnp.zeros.__name__ == "zeros"
    assert fnp.linalg.norm([3.0, 4.0]) == 5.0
    assert fnp.array([1, 2, 3]).sum() == 6
    assert fnp.array(["text"]).dtype.kind == "U"  # text is allowed (kind U), bytes are not
    assert np.array_equal(fnp.where([True, False], 1.0, 2.0), [1.0, 2.0])
    assert fnp.add is not np.add and not hasattr(fnp.add, "at")  # ufunc methods are not there
    fnp.random.seed(0)
    assert 0.0 <= fnp.random.rand() < 1.0


def test_math_facade_has_exactly_the_allowed_members() -> None:
    m = make_math()
    assert members(m) == MATH_MEMBERS
    assert m.__name__ == "math" and m is not math
    for name in ("factorial", "comb", "perm", "gcd", "lgamma", "__loader__", "__spec__"):
        assert not hasattr(m, name)
    assert m.sqrt is math.sqrt and m.pi == math.pi


def test_safe_builtins_are_exactly_the_allowed_names() -> None:
    printer = Printer(100)
    b = safe_builtins(printer)
    assert set(b) == SAFE_BUILTIN_NAMES | {"__import__"}
    assert b["print"] is printer.print
    for name in ("open", "exec", "eval", "compile", "getattr", "setattr", "type", "object",
                 "globals", "vars", "id", "memoryview", "bytearray", "bytes", "input",
                 "breakpoint", "SystemExit", "BaseException", "KeyboardInterrupt", "ImportError",
                 "OSError", "__build_class__", "__loader__", "__spec__"):  # fmt: skip
        assert name not in b, name


def test_safe_builtins_are_the_interpreters_own_functions() -> None:
    # They are the real builtin functions, not copies: `len.__self__` is the real `builtins`
    # module, with `open`, `exec` and the real `__import__`. Only the static check (which
    # refuses `__self__`) and the OS layer stand between a program and that module.
    b = safe_builtins(Printer(10))
    assert b["len"] is builtins.len
    assert b["len"].__self__ is builtins
    assert b["len"].__self__.__import__ is builtins.__import__


def test_the_restricted_importer_knows_only_loaded_numpy_and_hands_out_nothing() -> None:
    # It exists for numpy's C code, which imports its own helpers lazily and then reads
    # sys.modules itself: a module handed back would be a real one.
    imp = safe_builtins(Printer(10))["__import__"]
    assert "numpy.linalg" in sys.modules
    assert imp("numpy.linalg") is None
    assert imp("numpy.linalg", fromlist=["norm"]) is None
    for name in ("numpy", "os", "sys", "builtins", "ctypes", "importlib", "triplebus", "numpyx"):
        with pytest.raises(ImportError, match=f"import of '{name}' is not available"):
            imp(name)
    with pytest.raises(ImportError, match="not available"):
        imp("numpy.linalg", level=1)
    unloaded = "numpy.never_loaded_submodule"
    assert unloaded not in sys.modules
    with pytest.raises(ImportError, match="not available"):
        imp(unloaded, fromlist=["x"])
    assert unloaded not in sys.modules  # it loads nothing


# --- dtypes on the way out ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "shown"),
    [
        (lambda f: f.zeros(4, dtype="O"), "object"),
        (lambda f: f.zeros(4, "O"), "object"),
        (lambda f: f.zeros(4, dtype=object), "object"),
        (lambda f: f.empty(4, dtype=object), "object"),
        (lambda f: f.empty((2,), [("a", "O")]), "[('a', 'O')]"),
        (lambda f: f.full(3, None), "object"),
        (lambda f: f.full(3, 1.0, dtype="O"), "object"),
        (lambda f: f.array([None]), "object"),
        (lambda f: f.array([print]), "object"),
        (lambda f: f.array([1.0], "O"), "object"),
        (lambda f: f.asarray([{}]), "object"),
        (lambda f: f.zeros(2, "V8"), "|V8"),
        (lambda f: f.zeros(2, "S4"), "|S4"),
        (lambda f: f.zeros(2, [("a", "f8"), ("b", "i8")]), "[('a', '<f8'), ('b', '<i8')]"),
        (lambda f: f.zeros(2, "M8[s]"), "datetime64[s]"),
        (lambda f: f.zeros(2, "m8[s]"), "timedelta64[s]"),
        (lambda f: f.arange(0, 3, 1, "O"), "object"),
        (lambda f: f.eye(2, 2, 0, "O"), "object"),
        (lambda f: f.zeros_like(np.zeros(2), dtype="O"), "object"),
        (lambda f: f.full_like(np.zeros(3), 0, "O"), "object"),
        (lambda f: f.where([True], None, 1), "object"),
        (lambda f: f.copy(np.array([1, 2], dtype=object)), "object"),
        (lambda f: f.concatenate([np.zeros(1), np.array([None])]), "object"),
    ],
)
def test_refuses_arrays_of_non_numeric_dtypes(
    fnp: types.SimpleNamespace, call: Any, shown: str
) -> None:
    with pytest.raises(TypeError, match=REFUSED_DTYPE) as info:
        call(fnp)
    assert f"arrays of dtype {shown} " in str(info.value)


def test_refuses_tuples_and_lists_that_hold_such_arrays(fnp: types.SimpleNamespace) -> None:
    objects = np.array([1, 2, 1], dtype=object)  # made outside: a program cannot
    with pytest.raises(TypeError, match=REFUSED_DTYPE):
        fnp.unique(objects, return_counts=True)  # (object array, int array)
    with pytest.raises(TypeError, match=REFUSED_DTYPE):
        fnp.unique(objects)
    values, counts = fnp.unique(np.array([1, 2, 1]), return_counts=True)
    assert values.tolist() == [1, 2] and counts.tolist() == [2, 1]


def test_every_allowed_kind_passes(fnp: types.SimpleNamespace) -> None:
    for value in (True, 1, np.uint8(1), 1.5, 1j, "text"):
        assert fnp.array([value]).dtype.kind in ALLOWED_DTYPE_KINDS
    assert set(ALLOWED_DTYPE_KINDS) == set("biufcU")


@pytest.mark.parametrize(
    ("derive", "shown"),
    [
        (lambda a: a.astype("O"), "object"),
        (lambda a: a.astype(object), "object"),
        (lambda a: a.astype([("a", "O")]), "[('a', 'O')]"),
        (lambda a: a.astype("V8"), "|V8"),
        (lambda a: a.astype("S4"), "|S4"),
        (lambda a: a.astype("M8[s]"), "datetime64[s]"),
        (lambda a: a.cumsum(dtype="O"), "object"),
        (lambda a: a.sum(dtype="O"), "object"),
        (lambda a: a[1:].astype("O"), "object"),
        (lambda a: (a * 2).reshape(3, 1).T.astype("O"), "object"),
        (lambda a: list(map(a.astype, ["O"])), "object"),
    ],
)
def test_arrays_handed_out_refuse_non_numeric_dtypes_when_derived(
    fnp: types.SimpleNamespace, derive: Any, shown: str
) -> None:
    # Array methods are not facade functions: the arrays themselves refuse (a subclass whose
    # __array_finalize__ checks every array made from one of them).
    with pytest.raises(TypeError, match=REFUSED_DTYPE) as info:
        derive(fnp.zeros(3))
    assert f"arrays of dtype {shown} " in str(info.value)


def test_arrays_handed_out_are_numpy_arrays_that_compute(fnp: types.SimpleNamespace) -> None:
    a = fnp.arange(3.0)
    assert isinstance(a, np.ndarray) and isinstance(a, fnp.ndarray) and type(a) is not np.ndarray
    assert repr(a) == "array([0., 1., 2.])"
    assert type(a + 1) is type(a) and (a + 1).tolist() == [1.0, 2.0, 3.0]
    assert a.astype(int).tolist() == [0, 1, 2] and a.astype("U3").dtype.kind == "U"
    values, counts = fnp.unique(np.array([1, 2, 1]), return_counts=True)
    assert type(values) is type(a) and type(counts) is type(a)  # inside tuples too


def test_the_dtype_guard_runs_when_an_array_is_made_not_when_it_is_reinterpreted(
    fnp: types.SimpleNamespace,
) -> None:
    # `.view(dtype)` and `a.dtype = ...` change an existing array's dtype: no new array is
    # finalized, so byte and datetime views of a program's own numbers get through this layer
    # (the static check refuses `.view` and attribute stores). numpy itself refuses any view
    # to or from object dtypes, so no reference can be forged this way.
    a = fnp.zeros(3)
    assert a.view("V8").dtype.kind == "V"
    assert a.view("M8[s]").dtype.kind == "M"
    for dtype in ("O", [("a", "O")]):
        with pytest.raises(TypeError, match="Cannot change data-type for array of references"):
            a.view(dtype)
    b = fnp.zeros(3)
    b.dtype = "S8"
    assert b.dtype.kind == "S"
    with pytest.raises(TypeError, match="Cannot change data-type for array of references"):
        fnp.zeros(3).dtype = "O"


@pytest.mark.parametrize("keyword", ["buffer", "strides", "offset"])
@pytest.mark.parametrize("name", ["zeros", "array", "full", "empty", "asarray"])
def test_refuses_memory_keywords(fnp: types.SimpleNamespace, name: str, keyword: str) -> None:
    with pytest.raises(TypeError, match=f"np.{name}: {keyword}= is not available"):
        getattr(fnp, name)(3, **{keyword: np.zeros(3)})


def test_the_wrappers_expose_the_real_function(fnp: types.SimpleNamespace) -> None:
    # functools.wraps sets `__wrapped__`, and the wrapper's closure holds the numpy function:
    # a program that could name dunders would call numpy unchecked. The static check refuses
    # dunder attributes; this documents what the facade on its own leaves open.
    assert fnp.zeros.__wrapped__ is np.zeros
    assert fnp.zeros.__closure__ is not None
    assert any(c.cell_contents is np.zeros for c in fnp.zeros.__closure__)
    assert fnp.zeros.__wrapped__(2, dtype="O").dtype == object


# --- np.ndarray -------------------------------------------------------------------------------


def test_ndarray_works_with_isinstance(fnp: types.SimpleNamespace) -> None:
    assert isinstance(np.zeros(3), fnp.ndarray)
    assert isinstance(fnp.zeros(3), fnp.ndarray)
    assert isinstance(fnp.array([[1, 2]]), fnp.ndarray)
    for other in ([1.0], (1.0,), 1.0, np.float64(1.0), None, "x"):
        assert not isinstance(other, fnp.ndarray), other
    assert fnp.ndarray is not np.ndarray


@pytest.mark.parametrize(
    ("args", "kwargs"),
    [
        ((4,), {}),
        (((4,), np.int64), {}),
        (((4,),), {"dtype": np.int64, "buffer": np.zeros(4, dtype=object)}),
        (((2**40,),), {"dtype": np.uint8, "buffer": np.zeros(4), "offset": 0, "strides": (1,)}),
    ],
)
def test_ndarray_cannot_be_called(
    fnp: types.SimpleNamespace, args: tuple[Any, ...], kwargs: dict[str, Any]
) -> None:
    with pytest.raises(TypeError, match=r"np.ndarray\(...\) cannot be called in policy code"):
        fnp.ndarray(*args, **kwargs)


# --- fresh objects per program ------------------------------------------------------------------


def test_every_call_builds_fresh_facades() -> None:
    a, b = make_numpy(), make_numpy()
    assert a is not b and a.linalg is not b.linalg and a.random is not b.random
    assert a.zeros is not b.zeros and a.linalg.norm is not b.linalg.norm
    a.pi = 4
    a.array = None
    a.linalg.norm = lambda *args: 0.0
    del a.zeros
    c = make_numpy()
    assert (b.pi, c.pi) == (math.pi, math.pi)
    assert c.array([1.0]).tolist() == [1.0] and c.linalg.norm([3.0, 4.0]) == 5.0
    assert c.zeros(2).tolist() == [0.0, 0.0]
    assert np.pi == math.pi and np.array is not None  # the real module is untouched


def test_math_is_fresh_per_call() -> None:
    a, b = make_math(), make_math()
    assert a is not b
    a.pi = 3
    a.sqrt = abs
    assert make_math().pi == math.pi and make_math().sqrt(4.0) == 2.0 and math.pi != 3


def test_safe_builtins_are_a_fresh_dict() -> None:
    a, b = safe_builtins(Printer(10)), safe_builtins(Printer(10))
    assert a is not b
    a["len"] = lambda x: 42
    del a["print"]
    assert b["len"]([1]) == 1 and "print" in b
    assert safe_builtins(Printer(10))["len"] is builtins.len


# --- print ------------------------------------------------------------------------------------


def test_printer_behaves_like_print() -> None:
    p = Printer(1000)
    p.print("a", 1, 2.5, None)
    p.print("x", "y", sep="-", end="!")
    p.print()
    p.print(1, 2, sep=0, end=3)  # non-str separators are str()-ed, not refused
    p.print("ignored keywords", file=sys.stderr, flush=True)
    assert p.text() == "a 1 2.5 None\n" + "x-y!" + "\n" + "1023" + "ignored keywords\n"
    assert p.print("x") is None


def test_printer_keeps_at_most_its_limit() -> None:
    p = Printer(10)
    p.print("x" * 7)  # 8 with the newline
    p.print("y" * 100)
    p.print("z")
    assert p.text() == "x" * 7 + "\n" + "yy"
    assert len(p.text()) == 10


def test_printer_cap_is_exact_over_many_calls() -> None:
    p = Printer(65536)
    for i in range(100_000):
        p.print(i)
    assert len(p.text()) == 65536


def test_printer_state_is_not_in_attributes() -> None:
    # `print.parts = 0` once crashed the process and `print.size = -10**15` lifted the cap:
    # the state is in a closure now, so attributes on the function change nothing.
    p = Printer(16)
    fn: Any = p.print
    assert vars(fn) == {}
    fn.parts = 0
    fn.size = -(10**15)
    fn.limit = 10**9
    fn._parts = None
    fn("x" * 100)
    fn("more")
    assert p.text() == "x" * 16
    assert fn.__name__ == "print"


def test_printer_closure_is_reachable_through_dunders() -> None:
    # What the closure hides is only hidden from code that cannot name `__closure__`: the
    # static check refuses it; the sim worker truncates `printed` to 64 KiB again.
    p = Printer(16)
    fn: Any = p.print
    kinds = sorted(type(c.cell_contents).__name__ for c in fn.__closure__)
    assert kinds == ["int", "list", "list"]  # the limit, the parts, the size so far
    size = next(c.cell_contents for c in fn.__closure__ if c.cell_contents == [0])
    size[0] = -(10**15)
    fn("x" * 100)
    assert len(p.text()) == 101  # the cap is gone once the closure is reached


def test_printers_do_not_share_state() -> None:
    a, b = Printer(100), Printer(100)
    a.print("a")
    assert b.text() == "" and a.text() == "a\n"
