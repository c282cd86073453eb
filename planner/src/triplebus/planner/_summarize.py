"""The rules summarizer (successful episode -> a learned API and a demonstration using it) and
the rules critic (static sanity check of such a proposal)."""

from __future__ import annotations

import ast
import re
from collections import Counter
from typing import Any

from triplebus.planner._scene import Obj, Scene
from triplebus.planner._skills import SKILLS, api_params, find_api
from triplebus.planner._solve import generate
from triplebus.planner._tasks import Action, parse_instruction
from triplebus.policy.parse import parse
from triplebus.schemas import CritiqueRequest, SummarizeRequest

__all__ = ["critique", "summarize"]

_NAME = re.compile(r"\b(?:[a-z]+_(?:block|mug|cup|cube)|block\d+|[a-z]+_mug)\b")


def _scene_from_names(*texts: str) -> Scene:
    """A scene that knows only object names (a summarize request carries no observation)."""
    names: list[str] = []
    for t in texts:
        for n in _NAME.findall(t):
            if n not in names:
                names.append(n)
    objs = [
        Obj(
            name=n,
            kind="mug" if re.search(r"mug|cup", n) else "block",
            color="",
            shape=None,
            position=(0.0, 0.0, 0.0),
        )
        for n in names
    ]
    return Scene(objects=objs)


def summarize(req: SummarizeRequest) -> dict[str, Any]:
    """A proposal as the summarizer's JSON object: `{"api": ..., "demo": ...}` or nulls with a
    reason."""
    scene = _scene_from_names(req.code, *req.tasks)
    actions: list[Action] = []
    for task in req.tasks:
        p = parse_instruction(task, scene)
        if p.unresolved:
            return {
                "api": None,
                "demo": None,
                "reason": f"cannot abstract: task {p.unresolved[0]!r} not understood",
            }
        actions.extend(p.actions)
    kinds = Counter(type(a).__name__ for a in actions if type(a).__name__ in SKILLS)
    if not kinds:
        return {
            "api": None,
            "demo": None,
            "reason": "no step worth a higher-level API (only single built-in calls)",
        }
    order = [type(a).__name__ for a in actions]
    for kind, _ in sorted(kinds.items(), key=lambda kv: (-kv[1], order.index(kv[0]))):
        if find_api(kind, list(req.apis), set()) is not None:
            continue
        skill = SKILLS[kind]
        if any(a.name == skill.name for a in req.apis):
            continue
        api = skill.api()
        code, used = generate(actions, scene, [*req.apis, api])
        if skill.name not in used:
            continue
        task = ", then ".join(req.tasks)
        thought = (
            f"The steps of kind {kind} repeat one pattern; {skill.signature()} does it "
            f"for any objects, so each such step becomes one call."
        )
        return {
            "api": {
                "name": api.name,
                "signature": api.signature,
                "doc": api.doc,
                "source": api.source,
            },
            "demo": {"task": task, "thought": thought, "code": code},
        }
    return {
        "api": None,
        "demo": None,
        "reason": "every pattern in this episode already has a learned API",
    }


def _strings(node: ast.AST) -> set[str]:
    return {
        n.value for n in ast.walk(node) if isinstance(n, ast.Constant) and isinstance(n.value, str)
    }


def critique(req: CritiqueRequest) -> dict[str, Any]:
    """`{"accept": bool, "reason": str}`: the API is a parameterised function, the demo calls
    it, and it is not the original code with its object names baked in."""
    api, demo = req.proposal.api, req.proposal.demo
    if api is None or demo is None:
        return {"accept": False, "reason": "the proposal has no API or no demonstration"}
    try:
        tree = parse(api.source)
    except SyntaxError as e:
        return {"accept": False, "reason": f"the API source does not parse: {e.msg}"}
    funcs = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
    if len(tree.body) != 1 or len(funcs) != 1 or funcs[0].name != api.name:
        return {"accept": False, "reason": f"the source must be exactly one `def {api.name}(...)`"}
    fn = funcs[0]
    params = api_params(api)
    if not params:
        return {"accept": False, "reason": "the API takes no parameters: it is not reusable"}
    used_params = {n.id for n in ast.walk(fn) if isinstance(n, ast.Name)} & set(params)
    if len(used_params) < len(params):
        missing = sorted(set(params) - used_params)
        return {"accept": False, "reason": f"parameters never used: {', '.join(missing)}"}
    if not any(
        isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "pri"
        for n in ast.walk(fn)
    ):
        return {"accept": False, "reason": "the API does not call any `pri` API"}
    try:
        original = parse(req.original_code)
    except SyntaxError:
        original = None
    baked = sorted(_strings(fn) & set(_NAME.findall(req.original_code))) if original else []
    if baked:
        return {
            "accept": False,
            "reason": f"object names from the original code are hard-coded: {baked}",
        }
    if not re.search(rf"\bpri\.{re.escape(api.name)}\s*\(", demo.code):
        return {"accept": False, "reason": f"the demonstration never calls pri.{api.name}"}
    if demo.code.strip() == req.original_code.strip():
        return {"accept": False, "reason": "the demonstration is the original code unchanged"}
    return {"accept": True, "reason": f"{api.signature} is parameterised and used by the demo"}
