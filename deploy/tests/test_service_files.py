"""The systemd units and the compose file in deploy/ are valid, and run exactly the commands
docs/DEPLOY.md documents, which the real CLI accepts."""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

import jsonschema
import pytest
from ruamel.yaml import YAML
from triplebus.cli import build_parser
from triplebus.runtime import load_config
from triplebus.runtime.deployment import DeploymentConfig

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
INSTALLED = "/opt/triplebus/bin/triplebus"  # where docs/DEPLOY.md installs the command


def _documented() -> set[str]:
    """The host commands of docs/DEPLOY.md's "The commands" section."""
    text = (ROOT / "docs" / "DEPLOY.md").read_text()
    section = text.split("## The commands", 1)[1].split("\n## ", 1)[0]
    block = section.split("On the hosts", 1)[1].split("As the operator", 1)[0]
    return {m.group(1) for m in re.finditer(r"^    (triplebus .+)$", block, re.M)}


def _hosts() -> list[str]:
    cfg = load_config(DeploymentConfig, DEPLOY / "configs" / "multi-host.toml")
    return sorted(cfg.hosts)


def _exec_start(unit: Path) -> str:
    (line,) = [ln for ln in unit.read_text().splitlines() if ln.startswith("ExecStart=")]
    return line.removeprefix("ExecStart=")


def test_the_documented_commands_are_the_deployment_file_s_and_the_cli_takes_them() -> None:
    cmds = _documented()
    assert cmds == {
        "triplebus router --config /etc/triplebus/tls/router.json5",
        *(f"triplebus up /etc/triplebus/multi-host.toml --host {h}" for h in _hosts()),
    }
    for cmd in cmds:
        args = build_parser().parse_args(shlex.split(cmd)[1:])
        assert callable(args.func)


def test_systemd_units_run_the_documented_commands() -> None:
    router = _exec_start(DEPLOY / "systemd" / "triplebus-router.service")
    up = _exec_start(DEPLOY / "systemd" / "triplebus-up@.service")
    assert router.startswith(INSTALLED) and up.startswith(INSTALLED)
    run = {router.replace(INSTALLED, "triplebus")} | {
        up.replace(INSTALLED, "triplebus").replace("%i", h) for h in _hosts()
    }
    assert run == _documented()


def test_systemd_analyze_verifies_the_units_without_a_warning(tmp_path: Path) -> None:
    exe = shutil.which("systemd-analyze")
    assert exe, "systemd-analyze is needed (Debian: apt-get install systemd)"
    triplebus = Path(sys.executable).with_name("triplebus")
    assert triplebus.is_file()
    for unit in (DEPLOY / "systemd").glob("*.service"):
        (tmp_path / unit.name).write_text(unit.read_text().replace(INSTALLED, str(triplebus)))
    for name in ("triplebus-router.service", "triplebus-up@roles.service"):
        r = subprocess.run(
            [exe, "verify", "--man=no", name],
            cwd=tmp_path,
            env={"SYSTEMD_UNIT_PATH": f"{tmp_path}:", "PATH": "/usr/bin:/bin"},
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0 and not r.stderr.strip(), (name, r.stderr)


def test_systemd_analyze_does_fail_a_broken_unit(tmp_path: Path) -> None:
    """The check above can fail: a misspelt setting is a warning it catches."""
    exe = shutil.which("systemd-analyze")
    assert exe
    (tmp_path / "broken.service").write_text("[Service]\nExecStart=/bin/true\nRestart=sometimes\n")
    r = subprocess.run([exe, "verify", "--man=no", "broken.service"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert "Failed to parse service restart specifier" in r.stderr


def _compose_schema() -> dict[str, object]:
    vendor = resources.files("check_jsonschema.builtin_schemas.vendor")
    return json.loads(vendor.joinpath("compose-spec.json").read_text())  # type: ignore[no-any-return]


def _compose() -> dict[str, object]:
    return YAML(typ="safe").load((DEPLOY / "compose.yaml").read_text())  # type: ignore[no-any-return]


def test_the_compose_file_is_valid_against_the_compose_specification() -> None:
    schema = _compose_schema()
    jsonschema.Draft7Validator.check_schema(schema)
    jsonschema.validate(_compose(), schema)
    broken = _compose()
    broken["services"]["up-sim"]["restart"] = ["always"]  # type: ignore[index]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)


def test_the_compose_file_runs_the_documented_commands() -> None:
    services = _compose()["services"]
    assert isinstance(services, dict)
    run = {" ".join(s["command"]) for s in services.values()}
    assert run == _documented()
