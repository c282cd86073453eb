"""`triplebus.policy.parse`: one `ast.parse` at a time, whichever threads ask."""

from __future__ import annotations

import ast
import threading
from typing import Any

import pytest
from triplebus.policy import parse as parse_module


def test_parses_never_overlap_across_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    inside, most = 0, 0
    lock = threading.Lock()
    entered = threading.Event()
    real = ast.parse

    def watched(source: str, filename: str = "<unknown>", **kw: Any) -> ast.Module:
        nonlocal inside, most
        with lock:
            inside += 1
            most = max(most, inside)
        entered.set()
        # Give every other thread the chance to enter too (a bounded wait, not a sleep that
        # the test depends on: overlapping would only be more likely the longer it waits).
        threading.Event().wait(0.01)
        with lock:
            inside -= 1
        return real(source, filename=filename)

    monkeypatch.setattr(parse_module.ast, "parse", watched)
    trees: list[ast.Module] = []
    threads = [
        threading.Thread(target=lambda: trees.append(parse_module.parse("pri.grab('a')")))
        for _ in range(8)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert entered.is_set() and len(trees) == 8 and most == 1
    assert isinstance(trees[0].body[0], ast.Expr)
