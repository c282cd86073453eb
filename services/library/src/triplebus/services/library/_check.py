"""Static checks of learned API source and demonstration code.

What the library accepts (DESIGN: a learned API is "a Python function built only from existing
APIs"):

- an API is exactly one top-level ``def <name>(...)`` whose name is a fresh identifier (no clash
  with a built-in or an already learned API), with no imports, nested functions or classes,
  ``global``/``nonlocal``, dunder names, or dangerous built-ins;
- every call in it resolves to an existing API (``pri.<api>`` for any, or the bare name of a
  learned one), a harmless Python built-in, a numpy function (``np.…``, minus file I/O), or a
  common method of a value (``pos.copy()``, ``d.items()``); anything else cannot be verified
  and is refused;
- it calls at least one existing API (otherwise it is not built from them) and not itself.

Demonstration code follows the same call rules at module level (it may use the API appended
with it). These checks are about provenance, not sandboxing: the simulator's executor is what
contains code at run time. The library adds `triplebus.policy.check`'s allow-list verdict
(the sandbox's own check) to these.
"""

from __future__ import annotations

import ast
import builtins
import keyword
from collections.abc import Collection
from dataclasses import dataclass, field

__all__ = ["CallReport", "check_api_source", "check_demo_code", "used_apis"]

_SAFE_BUILTINS = frozenset(
    {
        "abs", "all", "any", "bool", "dict", "enumerate", "filter", "float", "int", "isinstance",
        "len", "list", "map", "max", "min", "print", "range", "reversed", "round", "set",
        "sorted", "str", "sum", "tuple", "zip", "ValueError", "RuntimeError",
    }
)  # fmt: skip
_FORBIDDEN_NAMES = frozenset(
    {
        "eval", "exec", "compile", "open", "__import__", "getattr", "setattr", "delattr",
        "globals", "locals", "vars", "input", "breakpoint", "exit", "quit", "memoryview",
        "type", "object", "super", "help", "dir", "id", "classmethod", "staticmethod",
    }
)  # fmt: skip
_SAFE_METHODS = frozenset(
    {
        "copy", "append", "extend", "insert", "pop", "items", "keys", "values", "get", "index",
        "count", "sort", "tolist", "lower", "upper", "strip", "split", "join", "format",
        "startswith", "endswith", "replace", "astype", "flatten", "reshape", "dot", "sum",
        "mean", "min", "max", "argmin", "argmax", "item",
    }
)  # fmt: skip
_NUMPY_FORBIDDEN = frozenset(
    {
        "load", "save", "savez", "savez_compressed", "savetxt", "loadtxt", "genfromtxt",
        "fromfile", "tofile", "memmap", "ctypeslib", "lib", "f2py", "testing", "distutils",
        "DataSource", "fromregex",
    }
)  # fmt: skip
_NUMPY = ("np", "numpy")


@dataclass
class CallReport:
    """What a piece of code calls, and what is wrong with it."""

    problems: list[str] = field(default_factory=list)
    apis: list[str] = field(default_factory=list)
    """Existing APIs it calls, in order of first use."""


def _attr_chain(node: ast.expr) -> list[str] | None:
    parts: list[str] = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
        return parts[::-1]
    return None


class _Visitor(ast.NodeVisitor):
    def __init__(self, known: Collection[str], learned: Collection[str], self_name: str) -> None:
        self.known = set(known)
        self.learned = set(learned)
        self.self_name = self_name
        self.report = CallReport()
        self.top_def: ast.FunctionDef | None = None

    def _bad(self, node: ast.AST, text: str) -> None:
        self.report.problems.append(f"line {getattr(node, 'lineno', '?')}: {text}")

    def _use(self, api: str) -> None:
        if api not in self.report.apis:
            self.report.apis.append(api)

    def visit_Import(self, node: ast.Import) -> None:
        self._bad(node, "imports are not allowed (np and pri are provided)")

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        self._bad(node, "imports are not allowed (np and pri are provided)")

    def visit_Global(self, node: ast.Global) -> None:
        self._bad(node, "`global` is not allowed")

    def visit_Nonlocal(self, node: ast.Nonlocal) -> None:
        self._bad(node, "`nonlocal` is not allowed")

    def visit_ClassDef(self, node: ast.ClassDef) -> None:
        self._bad(node, "classes are not allowed")

    def visit_AsyncFunctionDef(self, node: ast.AsyncFunctionDef) -> None:
        self._bad(node, "async functions are not allowed")

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
        if node is not self.top_def:
            self._bad(node, f"nested or extra function {node.name!r} is not allowed")
            return
        if node.decorator_list:
            self._bad(node, "decorators are not allowed")
        self.generic_visit(node)

    def visit_Name(self, node: ast.Name) -> None:
        if node.id.startswith("__"):
            self._bad(node, f"dunder name {node.id!r} is not allowed")
        elif node.id in _FORBIDDEN_NAMES:
            self._bad(node, f"built-in {node.id!r} is not allowed")

    def visit_Attribute(self, node: ast.Attribute) -> None:
        if node.attr.startswith("_"):
            self._bad(node, f"private attribute {node.attr!r} is not allowed")
        self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> None:
        self._check_callee(node)
        self.generic_visit(node)

    def _check_callee(self, node: ast.Call) -> None:
        func = node.func
        if isinstance(func, ast.Name):
            name = func.id
            if name == self.self_name:
                self._bad(node, f"{name!r} calls itself")
            elif name in self.learned:
                self._use(name)
            elif name in _SAFE_BUILTINS:
                pass
            elif name in _FORBIDDEN_NAMES:
                pass  # reported by visit_Name
            elif name == "pri" or name in _NUMPY:
                self._bad(node, f"{name!r} is not callable")
            else:
                self._bad(node, f"call of unknown function {name!r}")
            return
        chain = _attr_chain(func)
        if chain is None:
            # e.g. f()(), xs[0](): the callee is computed, so we cannot say what runs.
            self._bad(node, "call of a computed callee cannot be verified")
            return
        head, rest = chain[0], chain[1:]
        if head == "pri":
            api = ".".join(rest)
            if api == self.self_name:
                self._bad(node, f"{api!r} calls itself")
            elif api in self.known:
                self._use(api)
            else:
                self._bad(node, f"pri.{api} is not an existing API")
        elif head in _NUMPY:
            if any(p in _NUMPY_FORBIDDEN for p in rest):
                self._bad(node, f"{'.'.join(chain)} (file or low-level access) is not allowed")
        elif chain[-1] in _SAFE_METHODS:
            pass
        else:
            self._bad(node, f"call of {'.'.join(chain)}() cannot be verified")


def _parse(source: str) -> tuple[ast.Module | None, list[str]]:
    try:
        return ast.parse(source), []
    except SyntaxError as exc:
        return None, [f"line {exc.lineno}: syntax error: {exc.msg}"]


def check_api_source(
    name: str, source: str, builtin_names: Collection[str], learned_names: Collection[str]
) -> CallReport:
    """Check that `source` is one safe `def name(...)` built only from existing APIs.

    Args:
        name: the API's declared name.
        source: its Python source.
        builtin_names: names of the simulator's built-in APIs.
        learned_names: names of APIs already learned (excluding `name` itself).

    Returns:
        The report; `problems` is empty when the API is acceptable.
    """
    report = CallReport()
    if not name.isidentifier() or keyword.iskeyword(name):
        report.problems.append(f"{name!r} is not a valid Python identifier")
    if name in builtin_names:
        report.problems.append(f"{name!r} is a built-in API and cannot be redefined")
    if hasattr(builtins, name) or name in _NUMPY or name == "pri":
        report.problems.append(f"{name!r} would shadow a Python built-in or a provided name")
    tree, syntax = _parse(source)
    if tree is None:
        report.problems += syntax
        return report
    defs = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
    others = [n for n in tree.body if not isinstance(n, ast.FunctionDef)]
    if len(defs) != 1 or others:
        report.problems.append(
            f"expected exactly one top-level def and nothing else, found {len(defs)} def(s) "
            f"and {len(others)} other statement(s)"
        )
    if defs and defs[0].name != name:
        report.problems.append(f"the def is named {defs[0].name!r}, the API {name!r}")
    visitor = _Visitor([*builtin_names, *learned_names], learned_names, name)
    visitor.top_def = defs[0] if defs else None
    visitor.visit(tree)
    report.problems += visitor.report.problems
    report.apis = visitor.report.apis
    if not report.apis:
        report.problems.append("it calls no existing API, so it is not built from them")
    return report


def check_demo_code(
    code: str, api_names: Collection[str], learned_names: Collection[str]
) -> CallReport:
    """Check that demonstration `code` calls only the given APIs (and harmless Python).

    Args:
        code: module-level policy code.
        api_names: every API it may call as `pri.<api>`.
        learned_names: APIs it may also call by bare name.

    Returns:
        The report; `problems` is empty when the code is acceptable.
    """
    tree, syntax = _parse(code)
    if tree is None:
        return CallReport(problems=syntax)
    visitor = _Visitor(api_names, learned_names, self_name="")
    visitor.visit(tree)
    if not visitor.report.apis:
        visitor.report.problems.append("it calls no API")
    return visitor.report


def used_apis(code: str, api_names: Collection[str], learned_names: Collection[str]) -> list[str]:
    """The APIs `code` calls, in order of first use (empty if it does not parse)."""
    return check_demo_code(code, api_names, learned_names).apis
