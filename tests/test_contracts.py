"""The package contracts: the robot API written down once, no reach into another
distribution's private modules, and every package's public surface as it says it is."""

from __future__ import annotations
import __future__

import ast
import importlib
import importlib.metadata
import inspect
import sys
import types

import pytest
from workspace import ROOT, distributions, top_packages


def test_every_api_the_sim_implements_has_exactly_one_entry_in_the_table() -> None:
    """The robot API is written down once (`triplebus.policy.api`): the sim implements exactly
    its entries, with the parameters the prompts show, and the prompts and the library list
    those very entries."""
    from triplebus.llm.prompting import render_apis
    from triplebus.policy.api import API_PARAMS, API_TABLE, ENCAPSULATED_API_NAMES, builtin_api_defs
    from triplebus.services.library import load_seed
    from triplebus.services.sim import RobotAPI

    public = {n for n, v in vars(RobotAPI).items() if callable(v) and not n.startswith("_")}
    public.discard("log_call")  # the worker's, not the robot's
    assert public == set(API_TABLE)
    for name in API_TABLE:
        params = tuple(inspect.signature(getattr(RobotAPI, name)).parameters)[1:]
        assert params == API_PARAMS[name], name
    table = {a.name: a for a in builtin_api_defs()}
    listed = render_apis([])
    for a in table.values():
        entry = f"- pri.{a.signature}\n  {a.doc}"
        assert (entry in listed) == (a.name not in ENCAPSULATED_API_NAMES), a.name
    assert all(table[a.name] == a for a in load_seed().apis)


def _owner(module: str, packages: dict[str, str]) -> str | None:
    best = None
    for pkg, dist in packages.items():
        if (module == pkg or module.startswith(pkg + ".")) and (
            best is None or len(pkg) > len(best[0])
        ):
            best = (pkg, dist)
    return best[1] if best else None


def test_no_distribution_imports_another_ones_private_modules_or_an_undeclared_one() -> None:
    dists = distributions()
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
    assert not problems, "\n".join(sorted(set(problems)))


@pytest.mark.parametrize("package", top_packages())
def test_every_public_name_of_a_package_is_exported_and_every_export_exists(package: str) -> None:
    """What a package's `__init__` holds is what its `__all__` says: no implementation details
    or helper imports leak out as public names, and nothing listed is missing."""
    module = importlib.import_module(package)
    exported = list(getattr(module, "__all__", []))
    public = {
        name
        for name, value in vars(module).items()
        if not name.startswith("_")
        and not isinstance(value, __future__._Feature)
        and (not isinstance(value, types.ModuleType) or name in exported)
    }
    assert len(exported) == len(set(exported)), "an export is listed twice"
    assert public - set(exported) == set(), "public but not exported"
    # what is listed resolves, including the names a package loads on first access
    assert [name for name in exported if not hasattr(module, name)] == []


def test_every_third_party_import_is_declared_by_its_distribution() -> None:
    """A package installed on its own must find what it imports: `mcap` for the replay
    backend, `openai` for the openai one, and so on."""
    owners = importlib.metadata.packages_distributions()
    problems = []
    for dist, (src, deps) in distributions().items():
        declared = {d.lower().replace("_", "-") for d in deps}
        for file in src.rglob("*.py"):
            for node in ast.walk(ast.parse(file.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    tops = [node.module.split(".")[0]]
                elif isinstance(node, ast.Import):
                    tops = [a.name.split(".")[0] for a in node.names]
                else:
                    continue
                for top in tops:
                    if top in sys.stdlib_module_names or top in ("triplebus", "__future__"):
                        continue
                    candidates = {d.lower().replace("_", "-") for d in owners.get(top, [top])}
                    if not candidates & declared:
                        problems.append(
                            f"{file.relative_to(ROOT)}:{node.lineno} imports {top} "
                            f"({'/'.join(sorted(candidates))}), undeclared by {dist}"
                        )
    assert not problems, "\n".join(sorted(set(problems)))
