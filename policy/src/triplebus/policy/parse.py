"""`parse`: `ast.parse`, one call at a time in the process.

CPython 3.11 keeps the AST constructor's recursion depth in state the whole interpreter
shares, so two threads turning source into trees at once can trip its consistency check:
`SystemError: AST constructor recursion depth mismatch` (seen when re-grounding checked
programs on two sandbox threads; cpython gh-106905 is one of its causes). The roles and the
sim parse from several threads, so every parse of package code goes through this lock; a
program's tree takes well under a millisecond to build.
"""

from __future__ import annotations

import ast
import threading

__all__ = ["parse"]

_LOCK = threading.Lock()


def parse(source: str, filename: str = "<unknown>") -> ast.Module:
    """`ast.parse(source, filename)`, serialised across threads.

    Raises:
        SyntaxError: as `ast.parse` does (also ValueError for a NUL byte, RecursionError or
            MemoryError for a degenerate input).
    """
    with _LOCK:
        return ast.parse(source, filename=filename)
