"""Fail-closed static check of robot policy code (pure stdlib).

Policy code comes from an LLM (or a user) and runs next to the simulator, so before it is
compiled it must pass an *allow-list* check of its syntax tree: every node type, every bare
name that is read, every attribute and every module member used has to be explicitly allowed.
Anything unknown is refused. The sim executor, the library and the supervisor use the same
check (the latter two for learned APIs), so a program accepted in one place is accepted in all.

What is allowed:
- statements: assignment (also augmented/annotated), expressions, `if`, `for`, `while`,
  `break`, `continue`, `pass`, `return`, `def` (no decorators), `assert`, `raise`,
  `try`/`except <named exception>`, `del name`, `global`/`nonlocal`;
  `import numpy as np` and `import math` (no-ops: both are already provided);
- expressions: literals, containers, comprehensions, `lambda`, arithmetic, comparisons,
  conditional expressions, f-strings, subscripts, slices, walrus;
- calls of the robot object (`pri.<api>` for the given API names), of allowed `np`/`math`
  members and of a small builtin subset.

What is refused (examples): other imports, names or attributes starting with an underscore
(dunder escapes), `exec`/`eval`/`compile`/`open`/`getattr`/`type`/`globals`/..., classes,
`with`, generators, `async`, bare `except`, catching `BaseException`, dangerous numpy members
(`np.load`, `np.ctypeslib`, `.ctypes`, `.tofile`, ...), `str.format` (attribute traversal).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from dataclasses import dataclass

from triplebus.policy.names import (
    ALLOWED_MODULE_IMPORTS,
    MATH_MEMBERS,
    NUMPY_DTYPES,
    NUMPY_MEMBERS,
    NUMPY_SUBMODULE_MEMBERS,
    SAFE_BUILTIN_NAMES,
    SAFE_EXCEPTION_NAMES,
    strip_allowed_imports,
)
from triplebus.policy.parse import parse
from triplebus.schemas.errors import TriplebusError

__all__ = [
    "ALLOWED_MODULE_IMPORTS",
    "SAFE_BUILTIN_NAMES",
    "SAFE_EXCEPTION_NAMES",
    "CodeCheckError",
    "Violation",
    "assert_safe",
    "check_api_source",
    "check_code",
    "strip_allowed_imports",
]

# Attribute names refused on *any* object (values, arrays, lists, strings): these reach files,
# raw memory, or attribute traversal through format strings.
_FORBIDDEN_ATTRIBUTES: frozenset[str] = frozenset(
    {
        "format", "format_map", "ctypes", "tofile", "dump", "dumps", "load", "loads",
        "save", "savez", "fromfile", "memmap", "lib", "ctypeslib", "f2py", "distutils",
        "testing", "os", "sys", "gi_frame", "gi_code", "f_globals", "f_locals", "f_back",
        "tb_frame", "cr_frame", "mro", "func_globals", "system", "popen", "open",
        "setflags", "getfield", "setfield", "view", "data", "base", "resize", "flags",
        "frombuffer", "fromstring", "from_dlpack", "itemset", "newbyteorder", "tobytes",
        "tostring",
    }
)  # fmt: skip
# Bare names refused even if a namespace happened to provide them.
_FORBIDDEN_NAMES: frozenset[str] = frozenset(
    {
        "exec", "eval", "compile", "open", "getattr", "setattr", "delattr", "hasattr",
        "globals", "vars", "locals", "type", "object", "super", "breakpoint", "input",
        "help", "memoryview", "classmethod", "staticmethod", "property", "dir", "id",
        "exit", "quit", "BaseException", "SystemExit", "KeyboardInterrupt",
        "GeneratorExit", "bytearray", "bytes", "callable", "issubclass", "license",
        "credits", "copyright",
    }
)  # fmt: skip

# Array methods whose next positional argument is a dtype: how many come before it.
_DTYPE_SECOND: dict[str, int] = {
    "sum": 1, "prod": 1, "cumsum": 1, "cumprod": 1, "mean": 1, "std": 1, "var": 1,
    "trace": 3, "nansum": 1, "nanprod": 1, "nanmean": 1, "nancumsum": 1, "nancumprod": 1,
}  # fmt: skip

# Keywords of numpy constructors that reinterpret raw memory.
_FORBIDDEN_KEYWORDS: frozenset[str] = frozenset({"buffer", "strides", "offset"})


def _is_plain_dtype(node: ast.expr) -> bool:
    if isinstance(node, ast.Name):
        return node.id in NUMPY_DTYPES
    if isinstance(node, ast.Constant):
        return isinstance(node.value, str) and node.value in NUMPY_DTYPES
    return (
        isinstance(node, ast.Attribute)
        and isinstance(node.value, ast.Name)
        and node.value.id == "np"
        and node.attr in NUMPY_DTYPES
    )


_ALLOWED_NODES: tuple[type[ast.AST], ...] = (
    ast.Module, ast.Expr, ast.Assign, ast.AugAssign, ast.AnnAssign, ast.For, ast.While,
    ast.If, ast.Break, ast.Continue, ast.Pass, ast.Return, ast.FunctionDef, ast.Lambda,
    ast.arguments, ast.arg, ast.keyword, ast.Assert, ast.Raise, ast.Try, ast.ExceptHandler,
    ast.Delete, ast.Global, ast.Nonlocal, ast.Import, ast.alias,
    ast.ListComp, ast.SetComp, ast.DictComp, ast.GeneratorExp, ast.comprehension,
    ast.IfExp, ast.BoolOp, ast.BinOp, ast.UnaryOp, ast.Compare, ast.Call, ast.Name,
    ast.Constant, ast.Attribute, ast.Subscript, ast.Slice, ast.List, ast.Tuple, ast.Dict,
    ast.Set, ast.Starred, ast.JoinedStr, ast.FormattedValue, ast.NamedExpr,
    ast.Load, ast.Store, ast.Del,
    ast.And, ast.Or, ast.Add, ast.Sub, ast.Mult, ast.Div, ast.FloorDiv, ast.Mod, ast.Pow,
    ast.MatMult, ast.USub, ast.UAdd, ast.Not, ast.Invert, ast.Eq, ast.NotEq, ast.Lt,
    ast.LtE, ast.Gt, ast.GtE, ast.Is, ast.IsNot, ast.In, ast.NotIn, ast.BitAnd,
    ast.BitOr, ast.BitXor, ast.LShift, ast.RShift,
)  # fmt: skip

_MAX_SOURCE_CHARS = 100_000


@dataclass(frozen=True, slots=True)
class Violation:
    """One reason a program was refused, with its (1-based) source line."""

    line: int
    col: int
    message: str

    def __str__(self) -> str:
        return f"line {self.line}: {self.message}"


class CodeCheckError(TriplebusError):
    """Policy code was refused by the static check; `violations` says where and why."""

    def __init__(self, violations: list[Violation]) -> None:
        self.violations = violations
        first = violations[0]
        more = f" (and {len(violations) - 1} more)" if len(violations) > 1 else ""
        super().__init__(
            f"code refused at line {first.line}: {first.message}{more}. Policy code may only "
            "call the robot API on `pri`, numpy as `np`, `math` and simple builtins"
        )
        self.line = first.line


class _Checker(ast.NodeVisitor):
    def __init__(self, robot: str, api_names: frozenset[str], extra_names: frozenset[str]):
        self.robot = robot
        self.api_names = api_names
        self.extra_names = extra_names
        self.violations: list[Violation] = []

    def _bad(self, node: ast.AST, message: str) -> None:
        self.violations.append(
            Violation(getattr(node, "lineno", 0), getattr(node, "col_offset", 0), message)
        )

    def generic_visit(self, node: ast.AST) -> None:
        if not isinstance(node, _ALLOWED_NODES):
            self._bad(node, f"{type(node).__name__} is not allowed in policy code")
            return
        super().generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            bound = alias.asname or alias.name
            expected = ALLOWED_MODULE_IMPORTS.get(alias.name)
            if expected is None or bound != expected:
                self._bad(
                    node,
                    f"import of {alias.name!r} is not allowed (only `import numpy as np` and "
                    "`import math`, which are already provided)",
                )

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
        if node.decorator_list:
            self._bad(node, "decorators are not allowed")
        if node.returns is not None:
            self._bad(node, "return annotations are not allowed")
        self._check_binding(node, node.name)
        for a in [*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs]:
            if a.annotation is not None:
                self._bad(a, "argument annotations are not allowed")
            self._check_binding(a, a.arg)
        for extra in (node.args.vararg, node.args.kwarg):
            if extra is not None:
                self._check_binding(extra, extra.arg)
        for default in [*node.args.defaults, *node.args.kw_defaults]:
            if default is not None:
                self.visit(default)
        for stmt in node.body:
            self.visit(stmt)

    def visit_Lambda(self, node: ast.Lambda) -> None:
        for a in [*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs]:
            self._check_binding(a, a.arg)
        for default in [*node.args.defaults, *node.args.kw_defaults]:
            if default is not None:
                self.visit(default)
        self.visit(node.body)

    def visit_ExceptHandler(self, node: ast.ExceptHandler) -> None:
        if node.type is None:
            self._bad(node, "a bare `except:` is not allowed; name the exception")
        else:
            types = node.type.elts if isinstance(node.type, ast.Tuple) else [node.type]
            for t in types:
                if not (isinstance(t, ast.Name) and t.id in SAFE_EXCEPTION_NAMES):
                    self._bad(
                        t,
                        "only these exceptions may be caught: "
                        + ", ".join(sorted(SAFE_EXCEPTION_NAMES)),
                    )
        if node.name is not None:
            self._check_binding(node, node.name)
        for stmt in node.body:
            self.visit(stmt)

    def visit_Delete(self, node: ast.Delete) -> None:
        for target in node.targets:
            if not isinstance(target, ast.Name | ast.Subscript):
                self._bad(target, "only `del name` or `del x[i]` is allowed")
        self.generic_visit(node)

    def visit_Global(self, node: ast.Global) -> None:
        for name in node.names:
            self._check_binding(node, name)

    def visit_Nonlocal(self, node: ast.Nonlocal) -> None:
        for name in node.names:
            self._check_binding(node, name)

    def _check_binding(self, node: ast.AST, name: str) -> None:
        if name.startswith("__") or (name.startswith("_") and name != "_"):
            self._bad(node, f"names starting with an underscore are not allowed: {name!r}")
        elif name in _FORBIDDEN_NAMES:
            self._bad(node, f"the name {name!r} is reserved")
        elif name == self.robot:
            self._bad(node, f"the robot object {self.robot!r} cannot be rebound")

    def visit_Name(self, node: ast.Name) -> None:
        if isinstance(node.ctx, ast.Store | ast.Del):
            self._check_binding(node, node.id)
            return
        if node.id.startswith("__") or (node.id.startswith("_") and node.id != "_"):
            self._bad(node, f"names starting with an underscore are not allowed: {node.id!r}")
        elif node.id in _FORBIDDEN_NAMES:
            self._bad(node, f"{node.id!r} is not available in policy code")
        elif node.id == self.robot and not self._parent_is_attribute(node):
            self._bad(node, f"{self.robot!r} may only be used as `{self.robot}.<api>(...)`")

    def _parent_is_attribute(self, node: ast.AST) -> bool:
        return getattr(node, "_tb_parent_attr", False) is True

    def visit_Attribute(self, node: ast.Attribute) -> None:
        attr = node.attr
        if isinstance(node.ctx, ast.Store | ast.Del):
            # Programs have no objects of their own (no classes), so an attribute store could
            # only change a module, `pri`, `print` or a numpy array's internals.
            self._bad(node, f"assigning or deleting attributes is not allowed: .{attr}")
            return
        if attr.startswith("_"):
            self._bad(node, f"attributes starting with an underscore are not allowed: {attr!r}")
            return
        base = node.value
        if isinstance(base, ast.Name):
            if base.id == self.robot:
                if attr not in self.api_names:
                    self._bad(
                        node,
                        f"unknown robot API {self.robot}.{attr}; available: "
                        + ", ".join(sorted(self.api_names)),
                    )
                return
            if base.id == "np":
                if attr in NUMPY_SUBMODULE_MEMBERS:
                    # a submodule is only usable as `np.linalg.<member>`, never as a value
                    if not self._parent_is_attribute(node):
                        self._bad(node, f"np.{attr} may only be used as np.{attr}.<function>")
                elif attr not in NUMPY_MEMBERS:
                    self._bad(node, f"np.{attr} is not available in policy code")
                return
            if base.id == "math":
                if attr not in MATH_MEMBERS:
                    self._bad(node, f"math.{attr} is not available in policy code")
                return
        if (
            isinstance(base, ast.Attribute)
            and isinstance(base.value, ast.Name)
            and base.value.id == "np"
            and base.attr in NUMPY_SUBMODULE_MEMBERS
        ):
            if attr not in NUMPY_SUBMODULE_MEMBERS[base.attr]:
                self._bad(node, f"np.{base.attr}.{attr} is not available in policy code")
            return
        if attr in _FORBIDDEN_ATTRIBUTES:
            self._bad(node, f"the attribute .{attr} is not available in policy code")
            return
        self.visit(base)

    def visit_Subscript(self, node: ast.Subscript) -> None:
        key = node.slice
        if isinstance(key, ast.Constant) and isinstance(key.value, str) and key.value[:1] == "_":
            self._bad(
                node, f"subscripts naming private or dunder keys are not allowed: {key.value!r}"
            )
            return
        self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        if (
            isinstance(func, ast.Attribute)
            and isinstance(func.value, ast.Name)
            and func.value.id == "np"
            and func.attr == "ndarray"
        ):
            self._bad(node, "np.ndarray(...) cannot be called; build arrays with np.array")
        if (
            isinstance(func, ast.Attribute)
            and func.attr in _DTYPE_SECOND
            and len(node.args) > _DTYPE_SECOND[func.attr]
        ):
            # `a.cumsum(0, 'O')`: array methods take a dtype positionally, and they are the
            # numpy calls the facade cannot wrap; pass options by keyword (dtype= is checked).
            self._bad(node, f".{func.attr} takes at most {_DTYPE_SECOND[func.attr]} positional "
                      "argument(s) here; pass the others by keyword")  # fmt: skip
        if (
            isinstance(func, ast.Attribute)
            and func.attr == "astype"
            and (len(node.args) != 1 or node.keywords or not _is_plain_dtype(node.args[0]))
        ):
            self._bad(node, ".astype takes one numeric dtype, e.g. .astype(float)")
        for kw in node.keywords:
            if kw.arg == "dtype" and not _is_plain_dtype(kw.value):
                self._bad(kw.value, "dtype= must name a numeric dtype, e.g. dtype=float")
            elif kw.arg in _FORBIDDEN_KEYWORDS:
                self._bad(kw.value, f"the argument {kw.arg}= is not available in policy code")
        self.generic_visit(node)

    def visit_Constant(self, node: ast.Constant) -> None:
        if isinstance(node.value, bytes):
            self._bad(node, "bytes literals are not allowed")


def _mark_robot_attribute_bases(tree: ast.AST) -> None:
    # `pri` alone is refused, `pri.grab` is fine: mark the Name nodes that are attribute bases.
    # Likewise `np.linalg` is only allowed as the base of `np.linalg.norm`.
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name | ast.Attribute):
            setattr(node.value, "_tb_parent_attr", True)  # noqa: B010 - ad-hoc AST mark


def check_code(
    source: str,
    *,
    api_names: Iterable[str],
    robot: str = "pri",
    extra_names: Iterable[str] = (),
    filename: str = "<policy>",
) -> list[Violation]:
    """Check policy code against the allow-list.

    Args:
        source: Python source of the policy.
        api_names: method names callable on the robot object (built-in and learned APIs).
        robot: name of the robot object in the namespace.
        extra_names: further bare names the namespace provides (e.g. learned API functions).
        filename: used in syntax error messages.

    Returns:
        The violations found, empty when the code is accepted. A syntax error is reported as
        one violation at its line.
    """
    if len(source) > _MAX_SOURCE_CHARS:
        return [Violation(1, 0, f"source longer than {_MAX_SOURCE_CHARS} characters")]
    try:
        tree = parse(source, filename=filename)
    except SyntaxError as exc:
        return [Violation(exc.lineno or 1, (exc.offset or 1) - 1, f"syntax error: {exc.msg}")]
    except (ValueError, RecursionError, MemoryError) as exc:
        return [Violation(1, 0, f"cannot parse: {type(exc).__name__}")]
    _mark_robot_attribute_bases(tree)
    checker = _Checker(robot, frozenset(api_names), frozenset(extra_names))
    try:
        checker.visit(tree)
    except RecursionError:
        return [Violation(1, 0, "code nested too deeply")]
    return sorted(checker.violations, key=lambda v: (v.line, v.col))


def assert_safe(source: str, *, api_names: Iterable[str], robot: str = "pri") -> None:
    """Raise `CodeCheckError` unless `check_code` accepts the source."""
    violations = check_code(source, api_names=api_names, robot=robot)
    if violations:
        raise CodeCheckError(violations)


def check_api_source(
    name: str, source: str, *, api_names: Iterable[str], robot: str = "pri"
) -> list[Violation]:
    """Check a learned API: exactly one top-level `def <name>(...)` built from allowed calls.

    `api_names` are the APIs the new one may call; `name` itself is added so the function may
    recurse through the robot object if it wants to.
    """
    names = {*api_names, name}
    violations = check_code(source, api_names=names, robot=robot, filename=f"<api:{name}>")
    if violations:
        return violations
    tree = parse(source)
    body = [
        s
        for s in tree.body
        if not (isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant))
        and not isinstance(s, ast.Import)
    ]
    if len(body) != 1 or not isinstance(body[0], ast.FunctionDef) or body[0].name != name:
        return [Violation(1, 0, f"a learned API must be exactly one `def {name}(...)`")]
    return []
