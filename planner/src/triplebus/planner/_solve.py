"""The rules solver: minimal tasks -> LDIP policy code over the `pri` API.

Learned APIs are called like built-ins, as `pri.<name>(...)`. Conventions follow the LDIP
reference policies: pick-and-place is grab -> move above the
target (+0.10 m over a block, +0.15 m over a mug) with the target's quaternion -> open, and
the robot is reset once at the end when the episode ends with a manipulation; consecutive
gripper-relative moves chain from the previous target rather than re-reading the pose.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from triplebus.planner._lexicon import DIRECTIONS
from triplebus.planner._scene import MassSelector, Ref, Scene
from triplebus.planner._skills import direction_words, find_api
from triplebus.planner._tasks import (
    Action,
    Gripper,
    MoveRel,
    MoveToObj,
    Pick,
    PlaceMiddle,
    PlaceOn,
    PlaceRel,
    Report,
    Reset,
    SenseMass,
    parse_instruction,
)
from triplebus.schemas import ApiDef, SolveRequest

__all__ = ["generate", "solve"]

_VEC = DIRECTIONS  # the planner's canonical words, as the robot API defines them
_MANIPULATION = (Pick, PlaceOn, PlaceRel, PlaceMiddle)


def _num(v: float) -> str:
    if abs(v) < 1e-12:
        return "0"
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return s


def _vec(x: float, y: float, z: float) -> str:
    return f"np.array([{_num(x)}, {_num(y)}, {_num(z)}])"


def _ident(name: str) -> str:
    base = re.sub(r"_(?:block|mug|cube|object)$", "", name)
    base = re.sub(r"\W", "_", base) or "obj"
    return base if base[0].isalpha() else f"o_{base}"


@dataclass
class _Gen:
    scene: Scene
    apis: list[ApiDef]
    banned: set[str]
    rename: dict[str, str]
    lines: list[str] = field(default_factory=list)
    used_apis: list[str] = field(default_factory=list)
    target: str | None = None  # variable holding the last relative-move target
    quat: str | None = None
    n_targets: int = 0
    masses: str | None = None
    sensed: tuple[str, ...] = ()
    chosen: dict[MassSelector, str] = field(default_factory=dict)

    # -- object expressions ----------------------------------------------------------------

    def name(self, n: str) -> str:
        return self.rename.get(n, n)

    def expr(self, ref: Ref) -> str:
        if isinstance(ref, str):
            return repr(self.name(ref))
        if ref in self.chosen:
            return self.chosen[ref]
        names = tuple(self.name(n) for n in ref.names)
        if self.masses is None or not set(names) <= set(self.sensed):
            self.sense(names)
        var = f"{ref.extreme}_obj" if not self.chosen else f"{ref.extreme}_obj{len(self.chosen)}"
        order = "" if ref.extreme == "lightest" else ", reverse=True"
        self.lines.append(
            f"{var} = sorted({list(names)!r}, key=lambda n: {self.masses}[n]{order})[{ref.ordinal}]"
        )
        self.chosen[ref] = var
        return var

    def pose(self, ref: Ref) -> tuple[str, str]:
        """Emit a `get_obj_pose` and return the (pos, quat) variable names."""
        v = _ident(self.name(ref)) if isinstance(ref, str) else self.expr(ref)
        e = self.expr(ref)
        self.lines.append(f"{v}_pos, {v}_quat = pri.get_obj_pose({e})")
        return f"{v}_pos", f"{v}_quat"

    def sense(self, names: tuple[str, ...]) -> None:
        self.masses = "masses"
        self.sensed = names
        self.lines.append(f"masses = {{n: pri.get_obj_mass(n) for n in {list(names)!r}}}")

    # -- actions -----------------------------------------------------------------------------

    def emit(self, a: Action) -> None:
        match a:
            case Gripper(state=s):
                self.lines.append(f"pri.gripper_ctrl('{s}')")
            case Reset():
                self.lines.append("pri.reset_robot()")
                self.target = None
            case Report(why=why):
                self.lines.append(f"pri.say({why!r})")
            case SenseMass(names=names):
                self.sense(tuple(self.name(n) for n in names))
            case MoveRel(legs=legs):
                self.move_rel(legs)
            case MoveToObj(obj=o, direction=d, distance=dist):
                self.move_to_obj(o, d, dist)
            case Pick(obj=o):
                self.lines.append(f"pri.grab({self.expr(o)})")
                self.target = None
            case PlaceOn(obj=o, base=b, into=into):
                self.place_on(o, b, into)
            case PlaceRel(obj=o, ref=r, direction=d, distance=dist):
                self.place_rel(o, r, d, dist)
            case PlaceMiddle(obj=o, a=x, b=y):
                self.place_middle(o, x, y)

    def api_for(self, kind: str) -> ApiDef | None:
        api = find_api(kind, self.apis, self.banned)
        if api is not None and api.name not in self.used_apis:
            self.used_apis.append(api.name)
        return api

    def move_rel(self, legs: tuple[tuple[str, float], ...]) -> None:
        api = self.api_for("MoveRel") if len(legs) == 1 else None
        if api is not None:
            words = direction_words(api) or {}
            d, dist = legs[0]
            if d in words:
                self.lines.append(f"pri.{api.name}({words[d]!r}, {_num(dist)})")
                self.target = None
                return
        dx = sum(_VEC[d][0] * m for d, m in legs)
        dy = sum(_VEC[d][1] * m for d, m in legs)
        dz = sum(_VEC[d][2] * m for d, m in legs)
        if self.target is None:
            self.lines.append("current_pos, current_quat = pri.get_current_pose()")
            self.target, self.quat = "current_pos", "current_quat"
        self.n_targets += 1
        var = "target_pos" if self.n_targets == 1 else f"target_pos{self.n_targets}"
        self.lines.append(f"{var} = {self.target} + {_vec(dx, dy, dz)}")
        self.lines.append(f"pri.move({var}, {self.quat})")
        self.target = var

    def move_to_obj(self, o: Ref, d: str, dist: float) -> None:
        api = self.api_for("MoveToObj")
        words = direction_words(api) if api else None
        if api is not None and words and d in words:
            self.lines.append(f"pri.{api.name}({self.expr(o)}, {words[d]!r}, {_num(dist)})")
            self.target = None
            return
        pos, quat = self.pose(o)
        v = _VEC[d]
        self.n_targets += 1
        var = "target_pos" if self.n_targets == 1 else f"target_pos{self.n_targets}"
        self.lines.append(f"{var} = {pos} + {_vec(v[0] * dist, v[1] * dist, v[2] * dist)}")
        self.lines.append(f"pri.move({var}, {quat})")
        self.target, self.quat = var, quat

    def place_on(self, o: Ref, b: Ref, into: bool) -> None:
        self.target = None
        api = self.api_for("PlaceOn")
        if api is not None:
            self.lines.append(f"pri.{api.name}({self.expr(o)}, {self.expr(b)})")
            return
        self.lines.append(f"pri.grab({self.expr(o)})")
        pos, quat = self.pose(b)
        self.lines.append(f"target_pos = {pos} + {_vec(0, 0, 0.15 if into else 0.1)}")
        self.lines.append(f"pri.move(target_pos, {quat})")
        self.lines.append("pri.gripper_ctrl('open')")

    def place_rel(self, o: Ref, r: Ref, d: str, dist: float) -> None:
        self.target = None
        api = self.api_for("PlaceRel")
        words = direction_words(api) if api else None
        if api is not None and words and d in words:
            self.lines.append(
                f"pri.{api.name}({self.expr(o)}, {self.expr(r)}, {words[d]!r}, {_num(dist)})"
            )
            return
        self.lines.append(f"pri.grab({self.expr(o)})")
        pos, quat = self.pose(r)
        v = _VEC[d]
        self.lines.append(f"target_pos = {pos} + {_vec(v[0] * dist, v[1] * dist, 0.1)}")
        self.lines.append(f"pri.move(target_pos, {quat})")
        self.lines.append("pri.gripper_ctrl('open')")

    def place_middle(self, o: Ref, a: Ref, b: Ref) -> None:
        self.target = None
        api = self.api_for("PlaceMiddle")
        if api is not None:
            self.lines.append(f"pri.{api.name}({self.expr(o)}, {self.expr(a)}, {self.expr(b)})")
            return
        # Both ends are read before the grab, while nothing has been disturbed yet.
        pa, qa = self.pose(a)
        pb, _ = self.pose(b)
        self.lines.append(f"mid_pos = ({pa} + {pb}) / 2")
        self.lines.append("mid_pos[2] += 0.1")
        self.lines.append(f"pri.grab({self.expr(o)})")
        self.lines.append(f"pri.move(mid_pos, {qa})")
        self.lines.append("pri.gripper_ctrl('open')")


_UNKNOWN_NAME = re.compile(r"['\"](?P<bad>[\w\-]+)['\"]")


def _renames(feedback: str, scene: Scene) -> dict[str, str]:
    """From an "unknown object ... valid names are ..." error, map each bad name we used to a
    valid one sharing its colour/stem."""
    if not re.search(r"unknown|not found|no object|invalid|valid", feedback, re.I):
        return {}
    valid = [
        n
        for n in re.findall(r"[A-Za-z][\w]*", feedback.split("valid", 1)[-1])
        if "_" in n or re.search(r"\d", n)
    ]
    if not valid:
        return {}
    out: dict[str, str] = {}
    for m in _UNKNOWN_NAME.finditer(feedback.split("valid", 1)[0]):
        bad = m.group("bad")
        if bad in valid:
            continue
        stem = re.split(r"[_\W]", bad)[0]
        cands = [v for v in valid if v.split("_")[0] == stem] or [
            v for v in valid if stem and stem in v
        ]
        if len(cands) == 1:
            out[bad] = cands[0]
    return out


def solve(req: SolveRequest) -> tuple[str, str, str]:
    """Code for the request's minimal tasks.

    Returns:
        (thought, code, cannot): `cannot` is non-empty when some task was not understood;
        the code then only reports that with `pri.say`.
    """
    scene = Scene.from_observation(req.scene)
    actions: list[Action] = []
    problems: list[str] = []
    for task in req.tasks:
        p = parse_instruction(task, scene)
        actions.extend(p.actions)
        problems.extend(f"{u!r} ({r})" for u, r in zip(p.unresolved, p.reasons, strict=True))
    problems.extend(f"{u!r} (not resolved to an object in the scene)" for u in req.unresolved)
    if not req.tasks and req.cannot:
        # The simplifier found nothing that can be done: report its reason, do not move.
        return req.cannot, f"pri.say({req.cannot!r})", req.cannot
    if not req.tasks:
        problems.append("no minimal tasks were given")
    if problems:
        why = "cannot do this: I do not understand " + "; ".join(problems)
        return why, f"pri.say({why!r})", why

    banned: set[str] = set()
    rename: dict[str, str] = {}
    notes: list[str] = []
    if req.attempt > 1 and req.feedback:
        rename = _renames(req.feedback, scene)
        if rename:
            notes.append(
                "the previous attempt used unknown object names; renamed "
                + ", ".join(f"{a} -> {b}" for a, b in rename.items())
            )
        else:
            # Whatever failed, the safest change is to stop relying on learned APIs.
            banned = {a.name for a in req.apis if not a.builtin}
            if banned:
                notes.append("the previous attempt failed; using built-in APIs only")
    code, used = generate(actions, scene, list(req.apis), banned, rename)
    steps = "; ".join(a.text() for a in actions)
    thought = f"Plan: {steps}."
    if used:
        thought += f" Using learned APIs: {', '.join(used)}."
    if notes:
        thought += " " + " ".join(notes) + "."
    return thought, code, ""


def generate(
    actions: list[Action],
    scene: Scene,
    apis: list[ApiDef],
    banned: set[str] | None = None,
    rename: dict[str, str] | None = None,
) -> tuple[str, list[str]]:
    """Policy code for parsed actions, and the learned APIs it calls."""
    gen = _Gen(scene=scene, apis=apis, banned=banned or set(), rename=rename or {})
    for a in actions:
        gen.emit(a)
    if actions and isinstance(actions[-1], _MANIPULATION):
        gen.lines.append("pri.reset_robot()")
    return "\n".join(gen.lines), gen.used_apis
