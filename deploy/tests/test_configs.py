"""Every shipped config file is valid for the process that reads it."""

from __future__ import annotations

from pathlib import Path

import pytest
from triplebus.agents.solver import SolverConfig
from triplebus.cli._deployment import DeploymentConfig, model_overrides
from triplebus.runtime import ConfigError, load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_deployment_and_role_configs_load() -> None:
    up = load_config(DeploymentConfig, CONFIGS / "up.toml")
    assert {p.role for p in up.processes} >= {"sim", "supervisor", "solver", "library", "recorder"}
    for name in ("solver-openai.toml", "solver-remote.toml"):
        cfg = load_config(SolverConfig, CONFIGS / name)
        assert cfg.model.backend == "openai"


@pytest.mark.parametrize("name", ["router.json5", "router-secure.json5"])
def test_router_configs_parse_as_zenoh_configs(name: str) -> None:
    import zenoh

    conf = zenoh.Config.from_file(str(CONFIGS / name))
    assert '"router"' in conf.get_json("mode")
    assert conf.get_json("scouting/multicast/enabled") == "false"


def test_backend_specs() -> None:
    assert model_overrides("rules") == ["model.backend=rules", "model.model=rules-v1"]
    assert (
        model_overrides("openai:qwen@http://127.0.0.1:8000/v1")[-1]
        == "model.base_url=http://127.0.0.1:8000/v1"
    )
    assert "model.replay_file=a.mcap" in model_overrides("replay:a.mcap")
    with pytest.raises(ConfigError, match="expected rules"):
        model_overrides("gpt4")
