from __future__ import annotations

import argparse

import pytest
from triplebus.cli import build_parser, main


def _all_parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):  # type: ignore[no-untyped-def]
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _all_parsers(sub, (*path, name))


def test_every_subcommand_has_help(capsys: pytest.CaptureFixture[str]) -> None:
    parsers = list(_all_parsers(build_parser()))
    names = {" ".join(p) for p, _ in parsers}
    assert {"router", "peers", "bench", "bench bus"} <= names
    for path, _ in parsers:
        with pytest.raises(SystemExit) as exit_:
            main([*path, "--help"])
        assert exit_.value.code == 0
        out = capsys.readouterr().out
        assert out.startswith("usage: triplebus"), path


def test_unknown_subcommand_fails_cleanly(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["teleport"])
    assert exit_.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_a_typed_error_is_one_line_and_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["up", "/nonexistent/up.toml"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("triplebus up: ConfigError: ") and "/nonexistent/up.toml" in err
    assert "Traceback" not in err and err.count("\n") == 1
