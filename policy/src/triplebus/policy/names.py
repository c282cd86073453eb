"""What policy code may name: builtins, exceptions, `np` and `math` members, imports.

The static check refuses every other name, and the policy process builds exactly these and
nothing else into a program's namespace, so the two layers enforce one list.
"""

from __future__ import annotations

import ast

__all__ = [
    "ALLOWED_MODULE_IMPORTS",
    "MATH_MEMBERS",
    "NUMPY_DTYPES",
    "NUMPY_MEMBERS",
    "NUMPY_SUBMODULE_MEMBERS",
    "NUMPY_TYPES",
    "SAFE_BUILTIN_NAMES",
    "SAFE_EXCEPTION_NAMES",
    "strip_allowed_imports",
]

SAFE_EXCEPTION_NAMES: frozenset[str] = frozenset(
    {
        "Exception", "ValueError", "TypeError", "KeyError", "IndexError", "RuntimeError",
        "ZeroDivisionError", "ArithmeticError", "LookupError", "AssertionError",
        "NotImplementedError", "StopIteration",
    }
)  # fmt: skip
"""Exceptions policy code may raise or catch (never BaseException: the sandbox's limits are
BaseExceptions precisely so that policy code cannot swallow them)."""

SAFE_BUILTIN_NAMES: frozenset[str] = frozenset(
    {
        "abs", "all", "any", "bool", "dict", "divmod", "enumerate", "filter", "float",
        "int", "isinstance", "len", "list", "map", "max", "min", "pow", "print", "range",
        "reversed", "round", "set", "sorted", "str", "sum", "tuple", "zip", "True", "False",
        "None", "frozenset", "chr", "ord", "hash", "iter", "next", "repr", "slice",
        "complex", "format",
    }
) | SAFE_EXCEPTION_NAMES  # fmt: skip
"""Builtins a policy may use; the executor provides exactly these (and nothing else)."""

ALLOWED_MODULE_IMPORTS: dict[str, str] = {"numpy": "np", "math": "math"}
"""Imports accepted as no-ops: module -> the name it must be bound to (already provided)."""

NUMPY_MEMBERS: frozenset[str] = frozenset(
    {
        "array", "asarray", "zeros", "ones", "full", "zeros_like", "ones_like", "full_like",
        "empty", "empty_like", "eye", "identity", "arange", "linspace", "concatenate",
        "stack", "vstack", "hstack", "column_stack", "append", "copy", "where", "clip",
        "abs", "absolute", "sqrt", "square", "power", "exp", "log", "log10", "log2", "sin",
        "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "hypot", "degrees",
        "radians", "deg2rad", "rad2deg", "pi", "e", "inf", "nan", "sign", "floor", "ceil",
        "round", "around", "rint", "trunc", "mean", "median", "sum", "prod", "cumsum",
        "min", "max", "amin", "amax", "minimum", "maximum", "argmin", "argmax", "argsort",
        "sort", "dot", "cross", "inner", "outer", "matmul", "add", "subtract", "multiply",
        "divide", "true_divide", "negative", "mod", "fmod", "isclose", "allclose",
        "array_equal", "isnan", "isfinite", "all", "any", "reshape", "ravel", "transpose",
        "squeeze", "expand_dims", "flip", "roll", "tile", "repeat", "unique", "diff",
        "std", "var", "float64", "float32", "int64", "int32", "ndarray", "count_nonzero",
        "nonzero", "interp", "atleast_1d",
    }
)  # fmt: skip
NUMPY_SUBMODULE_MEMBERS: dict[str, frozenset[str]] = {
    "linalg": frozenset({"norm", "inv", "det", "solve", "pinv", "eig", "svd"}),
    "random": frozenset(
        {"rand", "randn", "uniform", "normal", "randint", "choice", "seed", "random"}
    ),
}
MATH_MEMBERS: frozenset[str] = frozenset(
    {
        "pi", "e", "tau", "inf", "nan", "sqrt", "sin", "cos", "tan", "asin", "acos",
        "atan", "atan2", "hypot", "degrees", "radians", "floor", "ceil", "fabs", "exp",
        "log", "log10", "log2", "pow", "isclose", "copysign", "fmod", "trunc", "dist",
        "isfinite", "isnan", "prod", "fsum",
    }
)  # fmt: skip

NUMPY_TYPES: frozenset[str] = frozenset({"float64", "float32", "int64", "int32"})
"""`np` members that are scalar types (callable to convert a number, usable with isinstance)."""

NUMPY_DTYPES: frozenset[str] = frozenset(
    {
        "float", "int", "bool", "complex", "float64", "float32", "float16", "int64", "int32",
        "int16", "int8", "uint64", "uint32", "uint16", "uint8", "bool_", "complex128",
        "complex64", "f8", "f4", "f2", "i8", "i4", "i2", "i1", "u8", "u4", "u2", "u1", "d",
        "f", "i", "b", "?",
    }
)  # fmt: skip
"""Spellings of a dtype that policy code may write (`dtype=`, `.astype(...)`): numbers and
booleans only. Object, void, string and datetime dtypes are how numpy reaches raw memory."""


def strip_allowed_imports(tree: ast.Module) -> ast.Module:
    """Replace the allowed imports (no-ops: `np` and `math` are provided) by `pass`, keeping
    line numbers, for compilation. Here, beside the list of what may be imported, because the
    policy process needs it and may load nothing beyond the standard library and numpy."""
    for node in ast.walk(tree):
        for field in ("body", "orelse", "finalbody"):
            stmts = getattr(node, field, None)
            if isinstance(stmts, list):
                for i, stmt in enumerate(stmts):
                    if isinstance(stmt, ast.Import):
                        stmts[i] = ast.copy_location(ast.Pass(), stmt)
    return tree
