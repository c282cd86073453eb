"""The planner's four answers, each as the text a model would write."""

from __future__ import annotations

import json

from triplebus.planner._scene import MassSelector, Scene
from triplebus.planner._solve import solve as _solve
from triplebus.planner._summarize import critique as _critique
from triplebus.planner._summarize import summarize as _summarize
from triplebus.planner._tasks import Action, Report, SenseMass, parse_instruction
from triplebus.schemas import CritiqueRequest, SimplifyRequest, SolveRequest, SummarizeRequest

__all__ = ["PlannerRequest", "answer"]

PlannerRequest = SimplifyRequest | SolveRequest | SummarizeRequest | CritiqueRequest
"""The requests the planner answers, one per role."""


def answer(request: PlannerRequest) -> str:
    """The planner's answer to one role request, as the text a model would write."""
    match request:
        case SimplifyRequest():
            return _simplify(request)
        case SolveRequest():
            thought, code, _ = _solve(request)
            return f"{thought}\n```python\n{code}\n```"
        case SummarizeRequest():
            return json.dumps(_summarize(request))
        case CritiqueRequest():
            return json.dumps(_critique(request))
    raise TypeError(f"the planner answers {PlannerRequest}, not {type(request).__name__}")


def _simplify(req: SimplifyRequest) -> str:
    scene = Scene.from_observation(req.scene)
    p = parse_instruction(req.instruction, scene)
    tasks: list[str] = []
    sensed: set[tuple[str, ...]] = set()
    for a in p.actions:
        # Name the sensing step explicitly, so any solver knows masses must be measured.
        for sel in _selectors(a):
            if sel.names not in sensed:
                sensed.add(sel.names)
                tasks.append(SenseMass(sel.names).text())
        tasks.append(a.text())
    cannot = ""
    if not tasks:
        why = "; ".join(p.reasons) or "no known action in the instruction"
        cannot = f"cannot do this: {why}"
        tasks = [Report(cannot).text()]
    elif p.unresolved:
        # Doing only part of what was asked would be a guess at the user's intent.
        why = "; ".join(p.reasons)
        cannot = f"cannot do all of this: {why}"
    return json.dumps({"tasks": tasks, "unresolved": p.unresolved, "cannot": cannot})


def _selectors(a: Action) -> list[MassSelector]:
    refs = [getattr(a, f, None) for f in ("obj", "base", "ref", "a", "b")]
    return [r for r in refs if isinstance(r, MassSelector)]
