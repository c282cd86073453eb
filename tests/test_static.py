"""The tree stays lint-clean and mypy-strict clean (typed package code, docs/ARCHITECTURE.md)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = [
    "triplebus.schemas", "triplebus.runtime", "triplebus.policy", "triplebus.agents.simplifier",
    "triplebus.agents.solver", "triplebus.agents.summarizer", "triplebus.agents.supervisor",
    "triplebus.services.sim", "triplebus.services.perception", "triplebus.services.library",
    "triplebus.services.recorder", "triplebus.services.llm", "triplebus.bench", "triplebus.cli",
]  # fmt: skip


def test_ruff_is_clean() -> None:
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    r = subprocess.run([ruff, "check", "."], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-3000:]


@pytest.mark.slow
@pytest.mark.timeout(900)  # as long as the subprocess may take (a cold mypy cache is slow)
def test_mypy_strict_on_package_code() -> None:
    args = [sys.executable, "-m", "mypy"]
    for p in PACKAGES:
        args += ["-p", p]
    r = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:]
