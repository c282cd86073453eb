"""The package contracts: the robot API written down once, no reach into another
distribution's private modules, and every package's public surface as it says it is."""

from __future__ import annotations

import ast
import inspect
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_api_the_sim_implements_has_exactly_one_entry_in_the_table() -> None:
    """The robot API is written down once (`triplebus.policy.api`): the sim implements exactly
    its entries, with the parameters the prompts show, and the prompts and the library list
    those very entries."""
    from triplebus.policy.api import API_PARAMS, API_TABLE, builtin_api_defs
    from triplebus.runtime.llm import BUILTIN_APIS, ENCAPSULATED_APIS
    from triplebus.services.library import load_seed
    from triplebus.services.sim import RobotAPI

    public = {n for n, v in vars(RobotAPI).items() if callable(v) and not n.startswith("_")}
    public.discard("log_call")  # the worker's, not the robot's
    assert public == set(API_TABLE)
    for name in API_TABLE:
        params = tuple(inspect.signature(getattr(RobotAPI, name)).parameters)[1:]
        assert params == API_PARAMS[name], name
    table = {a.name: a for a in builtin_api_defs()}
    assert {a.name: a for a in (*BUILTIN_APIS, *ENCAPSULATED_APIS)} == table
    assert all(table[a.name] == a for a in load_seed().apis)


def _distributions() -> dict[str, tuple[Path, set[str]]]:
    """Distribution name -> (its source root, the distributions it declares)."""
    out: dict[str, tuple[Path, set[str]]] = {}
    for pp in sorted(ROOT.glob("*/pyproject.toml")) + sorted(ROOT.glob("*/*/pyproject.toml")):
        if ".venv" in pp.parts or not (pp.parent / "src").is_dir():
            continue
        project = tomllib.loads(pp.read_text())["project"]
        deps = {
            d.split("[")[0].split(">")[0].split("=")[0].strip()
            for d in project.get("dependencies", [])
        }
        out[project["name"]] = (pp.parent / "src", deps)
    return out


def _owner(module: str, packages: dict[str, str]) -> str | None:
    best = None
    for pkg, dist in packages.items():
        if (module == pkg or module.startswith(pkg + ".")) and (
            best is None or len(pkg) > len(best[0])
        ):
            best = (pkg, dist)
    return best[1] if best else None


def test_no_distribution_imports_another_ones_private_modules_or_an_undeclared_one() -> None:
    dists = _distributions()
    packages: dict[str, str] = {}  # import package -> distribution
    for dist, (src, _) in dists.items():
        for init in src.rglob("__init__.py"):
            pkg = ".".join(init.parent.relative_to(src).parts)
            if pkg.count(".") >= 1 and "tests" not in pkg:
                packages.setdefault(pkg, dist)
    problems = []
    for dist, (src, deps) in dists.items():
        for file in src.rglob("*.py"):
            for node in ast.walk(ast.parse(file.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
                elif isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                else:
                    continue
                for name in names:
                    owner = _owner(name, packages)
                    if owner is None or owner == dist:
                        continue
                    where = f"{file.relative_to(ROOT)}:{node.lineno} imports {name}"
                    if any(part.startswith("_") for part in name.split(".")):
                        problems.append(f"{where}, private to {owner}")
                    if owner not in deps:
                        problems.append(f"{where}, but {dist} does not declare {owner}")
    assert sorted(set(problems)) == []
