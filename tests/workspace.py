"""The workspace's distributions and their import packages, read from the manifests."""

from __future__ import annotations

import tomllib
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parent.parent


def distributions() -> dict[str, tuple[Path, set[str]]]:
    """Distribution name -> (its source root, the distributions it declares)."""
    out: dict[str, tuple[Path, set[str]]] = {}
    for pp in sorted(ROOT.glob("*/pyproject.toml")) + sorted(ROOT.glob("*/*/pyproject.toml")):
        if ".venv" in pp.parts or not (pp.parent / "src").is_dir():
            continue
        project = tomllib.loads(pp.read_text())["project"]
        deps = {Requirement(d).name for d in project.get("dependencies", [])}
        out[project["name"]] = (pp.parent / "src", deps)
    return out


def top_packages() -> list[str]:
    """The import package of every distribution (`triplebus.llm`, `triplebus.agents.solver`)."""
    out = []
    for src, _ in distributions().values():
        inits = sorted(src.rglob("__init__.py"), key=lambda p: len(p.parts))
        out.append(".".join(inits[0].parent.relative_to(src).parts))
    return sorted(out)
