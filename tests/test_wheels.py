"""Every workspace member builds a wheel that installs only under the `triplebus` namespace."""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MEMBERS = sorted(p.parent for p in ROOT.glob("*/pyproject.toml")) + sorted(
    p.parent for p in ROOT.glob("*/*/pyproject.toml")
)
BARE = {"agents", "services", "schemas", "runtime", "bench", "deploy", "tests"}


@pytest.mark.slow
def test_every_wheel_installs_only_under_triplebus(tmp_path: Path) -> None:
    uv = shutil.which("uv")
    if uv is None:
        pytest.fail("uv is not on PATH: the README's commands install it (`pip install uv`)")
    # --offline: the build backend (hatchling) is already in uv's cache, put there when
    # `uv run` installed the workspace; a test does not reach the package index.
    r = subprocess.run(
        [uv, "build", "--offline", "--all-packages", "--wheel", "--out-dir", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, (
        "uv build --offline failed (is hatchling missing from uv's cache? `uv sync` puts it "
        "there):\n" + r.stderr[-3000:]
    )
    wheels = sorted(tmp_path.glob("*.whl"))
    assert len(wheels) == len(MEMBERS), [w.name for w in wheels]  # one per workspace member
    for wheel in wheels:
        with zipfile.ZipFile(wheel) as zf:
            tops = {
                n.split("/")[0] for n in zf.namelist() if not n.split("/")[0].endswith(".dist-info")
            }
            names = zf.namelist()
        assert tops == {"triplebus"}, f"{wheel.name} installs {tops}"
        assert not tops & BARE
        # A namespace package: no wheel may own triplebus/__init__.py.
        assert "triplebus/__init__.py" not in names, wheel.name
        assert any(n.endswith(".py") for n in names), f"{wheel.name} holds no module"
