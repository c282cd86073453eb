"""`python -m triplebus.services.library library …` end to end (hash embedder: no model load)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest
from triplebus.runtime import ConfigError, load_config
from triplebus.services.library import LibraryConfig
from triplebus.services.library.cli import register


def _cli(data_dir: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "triplebus.services.library", "library",
         "--data-dir", str(data_dir), "--embedder", "hash", *args],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip


def test_list_search_show_history_reset(tmp_path: Path) -> None:
    search = _cli(tmp_path, "search", "stack blue_block on green_block", "-k", "1")
    assert search.returncode == 0, search.stderr
    assert search.stdout.split()[1] == "seed-stack-on-block"
    listed = _cli(tmp_path, "list")
    assert listed.returncode == 0 and "seed-put-in-mug" in listed.stdout
    assert "34 demonstrations, 8 APIs, version 1" in listed.stdout
    show = _cli(tmp_path, "show", "seed-put-in-mug")
    assert "pri.grab('blue_block')" in show.stdout
    api = _cli(tmp_path, "show", "api:get_obj_mass")
    assert api.returncode == 0 and "built-in" in api.stdout
    reset = _cli(tmp_path, "reset", "--no-seed")
    assert reset.returncode == 0 and "reset to version 2: 0 demonstrations, 8 APIs" in reset.stdout
    history = _cli(tmp_path, "history")
    assert history.stdout.splitlines()[0].startswith("v2")
    missing = _cli(tmp_path, "show", "seed-put-in-mug")
    assert missing.returncode == 1 and "no demonstration" in missing.stderr


def test_register_adds_the_library_command() -> None:
    parser = argparse.ArgumentParser(prog="triplebus")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["library", "--data-dir", "x", "search", "open the gripper"])
    assert args.library_cmd == "search" and args.query == ["open the gripper"]
    assert callable(args.func)


def test_config_refuses_unknown_fields_and_bad_values(tmp_path: Path) -> None:
    good = tmp_path / "good.toml"
    good.write_text('data_dir = "d"\nthreshold = 0.85\n[node]\nrole = "library"\nns = "lab"\n')
    cfg = load_config(LibraryConfig, good)
    assert cfg.db_path == Path("d/library.sqlite") and cfg.node.role == "library"
    bad = tmp_path / "bad.toml"
    bad.write_text("treshold = 0.8\n")
    with pytest.raises(ConfigError, match="treshold"):
        load_config(LibraryConfig, bad)
    with pytest.raises(ConfigError, match="threshold"):
        load_config(LibraryConfig, None, ["threshold=1.5"])
