"""The tree stays lint-clean and mypy-strict clean (typed package code, docs/ARCHITECTURE.md)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from workspace import top_packages

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = top_packages()  # every distribution's package, from the manifests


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
