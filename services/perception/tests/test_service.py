"""Config, CLI registration and the bench's scene generator."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from triplebus.runtime import ConfigError, load_config
from triplebus.services.perception import PerceptionConfig
from triplebus.services.perception.cli import register, register_bench


def test_config_loads_and_rejects_unknown_fields(tmp_path: Path) -> None:
    good = tmp_path / "p.toml"
    good.write_text('[node]\nrole = "perception"\nns = "lab"\n[params]\ntable_z = 0.5\n')
    cfg = load_config(PerceptionConfig, good)
    assert cfg.node.ns == "lab" and cfg.params.table_z == 0.5
    bad = tmp_path / "bad.toml"
    bad.write_text('[node]\nrole = "perception"\n[params]\ntable_zz = 0.5\n')
    with pytest.raises(ConfigError, match="table_zz"):
        load_config(PerceptionConfig, bad)


def test_cli_registers_bench_and_perceive() -> None:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    register(sub)
    bench = sub.add_parser("bench").add_subparsers(dest="bench")
    register_bench(bench)
    args = parser.parse_args(["bench", "perception", "--scenes", "3", "--json", "--out", "d"])
    assert (args.scenes, args.json, args.out) == (3, True, "d")
    args = parser.parse_args(["perceive", "--render", "x.png"])
    assert args.render == "x.png"


def test_bench_runs_on_two_scenes(tmp_path: Path) -> None:
    from triplebus.services.perception._bench import run_bench

    fig = run_bench(scenes=2, width=320, height=240, out=tmp_path)
    assert fig["scenes"] == 2 and fig["objects"] >= 2
    assert fig["color_accuracy"] == 1.0 and fig["shape_accuracy"] == 1.0
    assert (tmp_path / "perception_frames.png").is_file()
