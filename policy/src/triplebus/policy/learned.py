"""What a learned API and its demonstration must be, for everyone who checks one.

The supervisor (before it verifies a proposal by re-execution), the library (before it
appends one) and the sim (before it runs one) all call these, so a skill accepted in one place
is accepted in all. Two kinds of rule, in one report:

- the sandbox's allow-list (`triplebus.policy.check`): what any policy code may name;
- provenance (DESIGN: a learned API is "a Python function built only from existing APIs"): an
  API is exactly one top-level `def <name>(...)` under a fresh identifier (not a primitive,
  not a Python built-in or a provided name), with no imports, nested functions or classes,
  `global`/`nonlocal`; every call in it goes to an existing API (`pri.<api>`, or the bare name
  of a learned one), an allowed builtin, an `np`/`math` member, or a method of a value; no
  call of a computed callee; it calls at least one existing API and not itself.

Demonstration code follows the same call rules at module level (it may use the API appended
with it).
"""

from __future__ import annotations

import ast
import builtins
import keyword
from collections.abc import Collection
from dataclasses import dataclass, field

from triplebus.policy import check
from triplebus.policy.api import BUILTIN_API_NAMES, ENCAPSULATED_API_NAMES
from triplebus.policy.names import SAFE_BUILTIN_NAMES
from triplebus.policy.parse import parse

__all__ = ["CallReport", "check_learned_api", "check_learned_demo", "used_apis"]

_NUMPY = ("np", "numpy", "math")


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
            elif name in SAFE_BUILTIN_NAMES:
                pass
            elif name == "pri" or name in _NUMPY:
                self._bad(node, f"{name!r} is not callable")
            else:
                self._bad(node, f"call of unknown function {name!r}")
            return
        chain = _attr_chain(func)
        if chain is None and isinstance(func, ast.Attribute):
            return  # a method of a computed value (`np.array(v).sum()`): not an API call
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
        # `np`/`math` members and methods of values: the allow-list says which may be used.


def _parse(source: str) -> tuple[ast.Module | None, list[str]]:
    try:
        return parse(source), []
    except SyntaxError as exc:
        return None, [f"line {exc.lineno}: syntax error: {exc.msg}"]


def check_learned_api(
    name: str, source: str, builtin_names: Collection[str], learned_names: Collection[str]
) -> CallReport:
    """Check that `source` is one safe `def name(...)` built only from existing APIs.

    Args:
        name: the API's declared name.
        source: its Python source.
        builtin_names: names of the built-in APIs it may call.
        learned_names: names of APIs already learned (excluding `name` itself).

    Returns:
        The report; `problems` (allow-list and provenance) is empty when it is acceptable.
    """
    report = CallReport()
    if not name.isidentifier() or keyword.iskeyword(name):
        report.problems.append(f"{name!r} is not a valid Python identifier")
    if name in BUILTIN_API_NAMES - ENCAPSULATED_API_NAMES:
        report.problems.append(f"{name!r} is a built-in API and cannot be redefined")
    if hasattr(builtins, name) or name in _NUMPY or name == "pri":
        report.problems.append(f"{name!r} would shadow a Python built-in or a provided name")
    allowed = check.check_api_source(name, source, api_names=[*builtin_names, *learned_names])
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
    report.problems += [str(v) for v in allowed if str(v) not in report.problems]
    return report


def check_learned_demo(
    code: str, api_names: Collection[str], learned_names: Collection[str]
) -> CallReport:
    """Check that demonstration `code` calls only the given APIs (and harmless Python).

    Args:
        code: module-level policy code.
        api_names: every API it may call as `pri.<api>`.
        learned_names: APIs it may also call by bare name.

    Returns:
        The report; `problems` (allow-list and provenance) is empty when it is acceptable.
    """
    allowed = check.check_code(code, api_names=api_names, extra_names=learned_names)
    tree, syntax = _parse(code)
    if tree is None:
        return CallReport(problems=syntax)
    visitor = _Visitor(api_names, learned_names, self_name="")
    visitor.visit(tree)
    if not visitor.report.apis:
        visitor.report.problems.append("it calls no API")
    visitor.report.problems += [str(v) for v in allowed]
    return visitor.report


def used_apis(code: str, api_names: Collection[str], learned_names: Collection[str]) -> list[str]:
    """The APIs `code` calls, in order of first use (empty if it does not parse)."""
    tree, _ = _parse(code)
    if tree is None:
        return []
    visitor = _Visitor(api_names, learned_names, self_name="")
    visitor.visit(tree)
    return visitor.report.apis
