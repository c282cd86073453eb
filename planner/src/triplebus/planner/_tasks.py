"""Minimal tasks: their typed form, their templated text, and the compositional parser that
turns an instruction (or a task's own text) into them.

The same parser reads a user's instruction in the simplifier and a minimal task in the
solver, so the templated text of every task parses back to the same task.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from triplebus.planner._lexicon import (
    DISTANCE_RE,
    color_of_text,
    normalize,
    parse_distance,
)
from triplebus.planner._scene import MassSelector, Ref, Scene, Unresolved

__all__ = [
    "Action",
    "Gripper",
    "MoveRel",
    "MoveToObj",
    "Parse",
    "Pick",
    "PlaceMiddle",
    "PlaceOn",
    "PlaceRel",
    "Report",
    "Reset",
    "SenseMass",
    "fmt_m",
    "parse_instruction",
    "ref_text",
]


def fmt_m(d: float) -> str:
    """Metres with at least two decimals: 0.1 -> "0.10", 0.125 -> "0.125"."""
    s = f"{abs(d):.4f}".rstrip("0")
    whole, _, frac = s.partition(".")
    return f"{whole}.{frac.ljust(2, '0')}"


def ref_text(ref: Ref) -> str:
    """Task-text form of an object reference."""
    return ref.text() if isinstance(ref, MassSelector) else ref


_REL_WORDS = {
    "left": "to the left of",
    "right": "to the right of",
    "forward": "in front of",
    "backward": "behind",
    "up": "above",
    "down": "below",
}


@dataclass(frozen=True)
class Gripper:
    state: str  # "open" | "close"

    def text(self) -> str:
        return f"{self.state} the gripper"


@dataclass(frozen=True)
class Reset:
    def text(self) -> str:
        return "reset the robot"


@dataclass(frozen=True)
class MoveRel:
    """Move the flange relative to where it is: (direction, metres) legs done as one move."""

    legs: tuple[tuple[str, float], ...]

    def text(self) -> str:
        return "move the gripper " + " and ".join(f"{fmt_m(d)} m {w}" for w, d in self.legs)


@dataclass(frozen=True)
class MoveToObj:
    """Move the flange to an object's pose offset by `distance` in `direction`."""

    obj: Ref
    direction: str
    distance: float

    def text(self) -> str:
        return (
            f"move the gripper {fmt_m(self.distance)} m {_REL_WORDS[self.direction]} "
            f"{ref_text(self.obj)}"
        )


@dataclass(frozen=True)
class Pick:
    obj: Ref

    def text(self) -> str:
        return f"pick up {ref_text(self.obj)}"


@dataclass(frozen=True)
class PlaceOn:
    """Stack on a block or drop into a mug (`into` is True for a mug)."""

    obj: Ref
    base: Ref
    into: bool = False

    def text(self) -> str:
        if self.into:
            return f"put {ref_text(self.obj)} in {ref_text(self.base)}"
        return f"stack {ref_text(self.obj)} on {ref_text(self.base)}"


@dataclass(frozen=True)
class PlaceRel:
    obj: Ref
    ref: Ref
    direction: str  # left/right/forward/backward
    distance: float

    def text(self) -> str:
        return (
            f"place {ref_text(self.obj)} {fmt_m(self.distance)} m "
            f"{_REL_WORDS[self.direction]} {ref_text(self.ref)}"
        )


@dataclass(frozen=True)
class PlaceMiddle:
    obj: Ref
    a: Ref
    b: Ref

    def text(self) -> str:
        return (
            f"place {ref_text(self.obj)} in the middle of {ref_text(self.a)} and {ref_text(self.b)}"
        )


@dataclass(frozen=True)
class SenseMass:
    names: tuple[str, ...]

    def text(self) -> str:
        return f"sense the mass of {', '.join(self.names)}"


@dataclass(frozen=True)
class Report:
    why: str

    def text(self) -> str:
        return f"report: {self.why}"


Action = (
    Gripper
    | Reset
    | MoveRel
    | MoveToObj
    | Pick
    | PlaceOn
    | PlaceRel
    | PlaceMiddle
    | SenseMass
    | Report
)


@dataclass
class Parse:
    """Result of parsing: actions, and what could not be understood (verbatim)."""

    actions: list[Action] = field(default_factory=list)
    unresolved: list[str] = field(default_factory=list)
    reasons: list[str] = field(default_factory=list)


# --- clause splitting ------------------------------------------------------------------------

_VERBS = (
    "open|close|shut|release|unclamp|loosen|clamp|reset|return|go|move|shift|slide|lift|raise|"
    "lower|drop|pick|grab|grip|grasp|take|get|fetch|hold|seize|collect|place|put|position|set|"
    "stack|pile|lay|bring|transfer|deposit|insert|carry|relocate|stick|sense|weigh|measure|"
    "report|say|translate|push|elevate|descend|ascend|travel|locate|report|pull|stage"
)
_VERB_RE = re.compile(
    rf"^(?:please |kindly |now |also |just |first |then |to )*(?P<v>{_VERBS})"
    r"\b"
)
_SEPARATORS = re.compile(
    r"\s*(?:,\s*)?\b(?:and then|and finally|and lastly|and after that|and afterwards|"
    r"after that|afterwards|then|finally|lastly|subsequently|followed by|next)\b\s*,?\s*"
)
_FACING_YOU = re.compile(
    r"\b(?:i am|we are|i stand|standing|i sit|sitting)?\s*(?:facing|face) (?:you|me|towards you|"
    r"each other|the robot)\b|\bopposite (?:to )?you\b|\bacross (?:from|the table from) you\b"
)
_SAME_DIRECTION = re.compile(r"\bfacing the same (?:direction|way)\b")
_GRIPPER_NOUNS = re.compile(
    r"\b(?:gripper|claw|clamp|hand|fingers?|jaws?|end effector|effector|arm|robot|yourself|"
    r"tool|grippers)\b"
)
_HOME = re.compile(
    r"\bhome\b|\b(?:initial|start(?:ing)?|default|original|rest(?:ing)?|neutral|ready)\s+"
    r"(?:position|pose|state|location|configuration)\b"
)


_DESCRIPTIVE = re.compile(
    rf"{DISTANCE_RE.pattern}|\b(?:i am|we are|facing|position|spot|place|location|point|side|"
    r"order|turn|sequence|left|right|front|behind|above|below|same direction)\b"
)


def _split_clauses(text: str) -> list[str]:
    text = re.sub(r"\.\s+|\.$", " | ", text)
    text = _SEPARATORS.sub(" | ", text)
    # ", <verb>" and " and <verb>" start a new action; "the red and blue blocks" does not.
    text = re.sub(rf",\s*(?:and\s+)?(?=(?:please |to |then )?(?:{_VERBS})\b)", " | ", text)
    text = re.sub(rf"\s+and\s+(?=(?:please |to |then )?(?:{_VERBS})\b)", " | ", text)
    parts = [p.strip(" ,") for p in text.split("|")]
    parts = [
        re.sub(r"\s*\b(?:first|firstly|in the end|at last|at the end)\b\s*$", "", p) for p in parts
    ]
    parts = [
        re.sub(r"^(?:first(?:ly)?|please|kindly|now|to|and|also|so)\b\s*,?\s*", "", p).strip(" ,")
        for p in parts
        for _ in (0,)
    ]
    parts = [re.sub(r"^(?:first(?:ly)?|please|to)\b\s*", "", p).strip(" ,") for p in parts]
    # A clause without a verb either continues the previous action with its verb ("move 20 cm
    # left, then 15 cm up") or, before any action, describes the next one ("I am facing you,
    # move ..." / "the position is 15 cm to your left, please move there").
    out: list[str] = []
    pending = ""
    for p in parts:
        if not p:
            continue
        vm = _VERB_RE.match(p)
        if vm:
            out.append(f"{p} {pending}".strip() if pending else p)
            pending = ""
        elif out and (DISTANCE_RE.search(p) or _ONTO.search(p)):
            prev = _VERB_RE.match(out[-1])
            verb = prev.group("v") if prev else "move"
            out.append(f"{verb} {p}")
        elif not _DESCRIPTIVE.search(p):
            out.append(p)  # an unknown action of its own: reported as unresolved, not dropped
        elif out and not pending:
            out[-1] = f"{out[-1]} {p}"
        else:
            pending = f"{pending} {p}".strip()
    if pending:
        out.append(pending)
    return out


# --- the parser ------------------------------------------------------------------------------

_DIR_WORDS = {
    "left": "left",
    "right": "right",
    "front": "forward",
    "forward": "forward",
    "forwards": "forward",
    "ahead": "forward",
    "back": "backward",
    "backward": "backward",
    "backwards": "backward",
    "behind": "backward",
    "rear": "backward",
    "up": "up",
    "upward": "up",
    "upwards": "up",
    "above": "up",
    "over": "up",
    "top": "up",
    "higher": "up",
    "down": "down",
    "downward": "down",
    "downwards": "down",
    "below": "down",
    "under": "down",
    "beneath": "down",
    "underneath": "down",
    "bottom": "down",
    "lower": "down",
    "away": "forward",
    "toward": "backward",
    "towards": "backward",
    "upper": "up",
}
_DIR_AFTER = re.compile(
    r"^\s*(?:to |toward |towards |in |on |at |onto )?(?:the |your |my )?"
    r"(?P<dir>left|right|front|forwards?|ahead|backwards?|back|behind|rear|upwards?|up|above|"
    r"over|top|higher|downwards?|down|below|underneath|under|beneath|bottom|lower)\b"
    r"(?:\s+(?:hand )?side)?(?:\s*(?:of|to|from|with respect to|relative to))?\s*(?P<rest>.*)$"
)
_SWAP = {"left": "right", "right": "left", "forward": "backward", "backward": "forward"}


@dataclass
class _Ctx:
    scene: Scene
    facing_you: bool = False
    holding: Ref | None = None
    last_placed: Ref | None = None
    on_top: dict[str, Ref] = field(default_factory=dict)


def parse_instruction(text: str, scene: Scene) -> Parse:
    """Parse an instruction or minimal task into actions over the objects of `scene`."""
    raw = text
    text = normalize(text)
    out = Parse()
    ctx = _Ctx(scene=scene)
    if m := re.match(r"^(?:report|say)\s*[:,]?\s*(?P<why>.+)$", text):
        why = raw.split(":", 1)[1].strip() if ":" in raw else m.group("why")
        out.actions.append(Report(why))
        return out
    if _FACING_YOU.search(text) and not _SAME_DIRECTION.search(text):
        ctx.facing_you = True
    for clause in _split_clauses(text):
        body = _FACING_YOU.sub(" ", clause) if ctx.facing_you else clause
        body = re.sub(
            r"\bi am on your (?:left|right)(?: side)?\b|\bi am (?:behind|beside|next "
            r"to) you\b|\bfacing the same (?:direction|way)(?: as you)?\b",
            " ",
            body,
        )
        body = re.sub(r"\s+", " ", body).strip(" ,")
        body = re.sub(r"^(?:and|please|so|then)\b\s*", "", body)
        try:
            acts = _parse_clause(body, ctx)
        except _NotUnderstood as e:
            out.unresolved.append(clause)
            out.reasons.append(str(e))
            continue
        for a in acts:
            _merge(out.actions, a)
            _track(ctx, a)
    return out


class _NotUnderstood(Exception):
    pass


def _merge(actions: list[Action], a: Action) -> None:
    """A pick followed by placing the same object is one pick-and-place task."""
    if (
        isinstance(a, PlaceOn | PlaceRel | PlaceMiddle)
        and actions
        and isinstance(actions[-1], Pick)
        and actions[-1].obj == a.obj
    ):
        actions.pop()
    actions.append(a)


def _track(ctx: _Ctx, a: Action) -> None:
    scene = ctx.scene
    match a:
        case Pick(obj=o):
            ctx.holding = o
            scene.last.append(o)
        case PlaceOn(obj=o, base=b):
            ctx.holding = None
            ctx.last_placed = o
            if isinstance(b, str):
                ctx.on_top[b] = o
            scene.last.append(o)
        case PlaceRel(obj=o) | PlaceMiddle(obj=o):
            ctx.holding = None
            ctx.last_placed = o
            scene.last.append(o)
        case MoveToObj(obj=o):
            scene.last.append(o)
        case _:
            pass


def _resolve1(ctx: _Ctx, phrase: str, what: str) -> Ref:
    r = ctx.scene.resolve(phrase)
    if isinstance(r, Unresolved):
        raise _NotUnderstood(f"{what}: {r.reason}")
    return r.refs[0]


def _resolve_n(ctx: _Ctx, phrase: str, what: str) -> list[Ref]:
    r = ctx.scene.resolve_many(phrase)
    if isinstance(r, Unresolved):
        raise _NotUnderstood(f"{what}: {r.reason}")
    return list(r.refs)


def _top_of(ctx: _Ctx, base: Ref) -> Ref:
    seen: set[str] = set()
    while isinstance(base, str) and base in ctx.on_top and base not in seen:
        seen.add(base)
        base = ctx.on_top[base]
    return base


def _parse_clause(clause: str, ctx: _Ctx) -> list[Action]:
    m = _VERB_RE.match(clause)
    verb = m.group("v") if m else ""
    rest = clause[m.end() :].strip() if m else clause
    rest = (
        re.sub(
            r"^(?:up|down|over)\b\s*(?=(?:the|a|an|it|them|that|this|block|[a-z]+_)\b)", "", rest
        )
        if verb in {"pick", "put", "set", "take", "lay"}
        else rest
    )

    if verb in {"sense", "weigh", "measure"}:
        names = _resolve_n(
            ctx, re.sub(r"^(?:the )?(?:mass|weight)(?:es|s)? of ", "", rest), "objects to weigh"
        )
        return [SenseMass(tuple(n for n in names if isinstance(n, str)))]
    if verb in {"report", "say"}:
        return [Report(rest)]

    gripper_obj = bool(_GRIPPER_NOUNS.search(rest.split(" to ")[0])) or not rest
    # Open / close.
    if verb in {"open", "release", "unclamp", "loosen"} or (
        verb in {"drop"} and (gripper_obj or re.fullmatch(r"(?:it|them)(?: down)?", rest))
    ):
        return [Gripper("open")]
    if verb in {"close", "shut"} or (verb in {"clamp", "grip", "grasp"} and gripper_obj):
        return [Gripper("close")]
    if verb in {"reset"} or (
        _HOME.search(clause)
        and not DISTANCE_RE.search(clause)
        and not re.search(r"\b(?:block|cube|mug|cup)\b", clause)
    ):
        return [Reset()]

    has_object_phrase = not gripper_obj and bool(rest)
    move_verbs = {
        "move",
        "shift",
        "slide",
        "go",
        "lift",
        "raise",
        "lower",
        "position",
        "bring",
        "translate",
        "push",
        "elevate",
        "descend",
        "ascend",
        "travel",
        "pull",
        "carry",
        "relocate",
        "set",
        "place",
        "put",
        "stack",
        "pile",
        "lay",
        "drop",
        "transfer",
        "deposit",
        "insert",
        "stick",
        "take",
        "get",
        "stage",
    }
    pick_verbs = {
        "pick",
        "grab",
        "grip",
        "grasp",
        "take",
        "get",
        "fetch",
        "hold",
        "seize",
        "collect",
        "lift",
        "raise",
    }

    if verb in move_verbs or verb in pick_verbs or not verb:
        if gripper_obj or (
            verb
            in {
                "move",
                "go",
                "shift",
                "slide",
                "travel",
                "lift",
                "raise",
                "lower",
                "position",
                "translate",
                "elevate",
                "descend",
                "ascend",
            }
            and _starts_with_motion(rest)
        ):
            return _gripper_motion(verb, rest, ctx)
        try:
            placement = _placement(verb, rest, ctx)
        except _NotUnderstood:
            if verb not in pick_verbs or not has_object_phrase:
                raise
            placement = None
        if placement is not None:
            return placement
        if verb in pick_verbs and has_object_phrase:
            obj = _resolve1(ctx, rest, "the object to pick up")
            return [Pick(obj)]
    raise _NotUnderstood(f"no known action in {clause!r}")


def _starts_with_motion(rest: str) -> bool:
    """ "move 15 cm to your left", "go up 10 cm": the clause names no object to move."""
    return bool(
        re.match(
            rf"^(?:{DISTANCE_RE.pattern}|to (?:the |your |my )?(?:left|right)|"
            r"(?:up|down|forward|backward|ahead|back|upwards|downwards)\b|"
            r"to (?:the |a |this |that )?(?:position|point|place|location)|"
            r"there|here)",
            rest,
        )
    )


def _gripper_motion(verb: str, rest: str, ctx: _Ctx) -> list[Action]:
    dists = list(DISTANCE_RE.finditer(rest))
    if not dists:
        raise _NotUnderstood(f"no distance given for the gripper motion {rest!r}")
    legs: list[tuple[str, float]] = []
    target: tuple[Ref, str, float] | None = None
    for i, dm in enumerate(dists):
        d = parse_distance(dm)
        seg_end = dists[i + 1].start() if i + 1 < len(dists) else len(rest)
        seg = rest[dm.end() : seg_end]
        seg = re.sub(r"^\s*(?:and|,)\s*", "", seg)
        before = rest[: dm.start()]
        converted = False
        # "towards me" / "away from me" only have a direction when the speaker faces the robot.
        if ctx.facing_you and re.match(r"^\s*(?:towards?|closer to) me\b", seg):
            seg, converted = " forward" + seg.split("me", 1)[1], True
        elif ctx.facing_you and re.match(r"^\s*away from me\b", seg):
            seg, converted = " backward" + seg.split("me", 1)[1], True
        am = _DIR_AFTER.match(seg)
        direction: str | None = None
        ref_phrase = ""
        mine = False
        if am:
            direction = _DIR_WORDS[am.group("dir")]
            ref_phrase = re.sub(r"^\s*(?:and|,)\s*$", "", am.group("rest")).strip(" ,")
            mine = bool(re.search(r"\bmy\b", seg[: am.end("dir")]))
        else:
            bm = re.search(
                r"(?P<dir>left|right|forwards?|backwards?|upwards?|downwards?|up|down)"
                r"\s*(?:by|for)?\s*$",
                before,
            )
            if bm:
                direction = _DIR_WORDS[bm.group("dir")]
            elif verb in {"lift", "raise", "elevate", "ascend"}:
                direction = "up"
            elif verb in {"lower", "descend"}:
                direction = "down"
        if direction is None:
            raise _NotUnderstood(f"no direction for the distance {dm.group()!r}")
        ref_phrase = re.split(
            r"\s*,?\s*\b(?:and (?:then )?)?(?:please )?(?:move|go) to (?:this|"
            r"that|the) (?:position|point|place)\b",
            ref_phrase,
        )[0]
        ref_phrase = re.sub(r"\s*,?\s*(?:please )?(?:move|go) (?:there|here)$", "", ref_phrase)
        if ctx.facing_you and (mine or not re.search(r"\byour\b", seg)) and not converted:
            direction = _SWAP.get(direction, direction)
        if ref_phrase and not _is_self(ctx, ref_phrase):
            obj = _resolve1(ctx, _cut_ref(ref_phrase), "the object to move relative to")
            if target is not None:
                raise _NotUnderstood("two reference objects in one gripper motion")
            target = (obj, direction, d)
        else:
            legs.append((direction, d))
    if target is not None:
        if legs:
            raise _NotUnderstood("an offset relative to an object and to the gripper at once")
        return [MoveToObj(*target)]
    return [MoveRel(tuple(legs))]


def _is_self(ctx: _Ctx, ref: str) -> bool:
    """ "you", "your current position", "me": an offset from the gripper, not an object."""
    if ctx.scene._exact_names(ref) or color_of_text(ref):
        return False
    if re.search(r"\b(?:blocks?|cubes?|mugs?|cups?|objects?|squares?|items?)\b", ref):
        return False
    return bool(
        re.search(
            r"\b(?:you|your|yourself|current(?:ly)?|gripper|claw|me|now|side|"
            r"position|itself|here)\b",
            ref,
        )
    )


def _cut_ref(phrase: str) -> str:
    return re.split(r"\s*,\s*(?:and )?(?:please )?(?=open|close|then)", phrase)[0]


_MIDDLE = re.compile(
    r"\b(?:(?:in|on|at|to|into|onto)\s+)?(?:the\s+)?(?:exact\s+)?(?:middle|center|midpoint|"
    r"halfway point|half way|halfway)(?:\s+point)?\s+(?:of|between)\s+(?P<a>.+?)\s+and\s+"
    r"(?P<b>.+)$|\bbetween\s+(?P<a2>.+?)\s+and\s+(?P<b2>.+)$"
)
_DIRECTIONAL = re.compile(
    r"^(?:\s*to)?\s*(?:the\s+)?(?:(?P<lr>left|right)(?:\s+(?:hand\s+)?side)?(?:\s+(?:of|to|from))?|"
    r"(?:in\s+)?front\s+of|ahead\s+of|behind|(?:to\s+)?(?:the\s+)?(?:back|rear)\s+of|"
    r"to\s+behind)\s+(?P<ref>.+)$"
)
_ONTO = re.compile(
    r"\b(?P<rel>on\s+(?:the\s+)?top\s+of|on\s+to|onto|on|atop|upon|above|over|in|into|inside|"
    r"within|to\s+the\s+top\s+of)\b\s*(?P<ref>.*)$"
)


def _placement(verb: str, rest: str, ctx: _Ctx) -> list[Action] | None:
    """Parse "<object> <relation> <reference>"; None when there is no relation."""
    rest = re.sub(
        r"\b(?:in order|in turn|in sequence|one (?:by|after) (?:one|another))\b", " ", rest
    )
    rest = re.sub(r"\s+", " ", rest).strip(" ,")
    # Middle of two objects.
    mm = _MIDDLE.search(rest)
    if mm:
        obj_phrase = rest[: mm.start()].strip()
        a_text = mm.group("a") or mm.group("a2")
        b_text = mm.group("b") or mm.group("b2")
        obj = _moved_object(obj_phrase, ctx)
        a = _resolve1(ctx, a_text, "the first end of the middle")
        b = _resolve1(ctx, b_text, "the second end of the middle")
        return [PlaceMiddle(obj, a, b)]
    # At a distance in a direction from a reference.
    dm = DISTANCE_RE.search(rest)
    if dm:
        after = rest[dm.end() :]
        rm = _DIRECTIONAL.match(after)
        if rm is None:
            raise _NotUnderstood(f"no direction after {dm.group()!r} in {rest!r}")
        lr = rm.group("lr")
        head = after[: rm.start("ref")]
        if lr:
            direction = lr
        elif re.search(r"front|ahead", head):
            direction = "forward"
        else:
            direction = "backward"
        obj = _moved_object(rest[: dm.start()].strip(), ctx)
        ref = _resolve1(ctx, rm.group("ref"), "the reference object")
        return [PlaceRel(obj, ref, direction, parse_distance(dm))]
    # On / in: the first split "<objects> on|in <reference>" whose two sides both resolve
    # (a description may itself contain "on": "the colour of the sky on a clear day").
    first_error: _NotUnderstood | None = None
    for om in _ONTO.finditer(rest):
        try:
            return _place_on(
                rest[: om.start()].strip(), om.group("rel"), om.group("ref").strip(), ctx
            )
        except _NotUnderstood as e:
            first_error = first_error or e
    if first_error is not None:
        raise first_error
    return None


def _place_on(objs_phrase: str, rel: str, ref_phrase: str, ctx: _Ctx) -> list[Action]:
    objs = (
        [_moved_object(objs_phrase, ctx)]
        if _is_pronoun(objs_phrase) or not objs_phrase
        else _resolve_n(ctx, objs_phrase, "the objects to place")
    )
    into_word = rel in {"in", "into", "inside", "within"}
    if not ref_phrase or re.fullmatch(
        r"(?:the )?(?:top(?:most)?|highest|uppermost)"
        r"(?: one| block| of (?:it|them|the stack))?|"
        r"(?:the )?top of (?:the )?(?:stack|pile|tower)|"
        r"(?:it|them|the stack|the pile|the tower)",
        ref_phrase,
    ):
        if ctx.last_placed is None:
            raise _NotUnderstood("stacking on top of nothing placed before")
        base: Ref = _top_of(ctx, ctx.last_placed)
    else:
        base = _resolve1(ctx, ref_phrase, "the object to place on")
    acts: list[Action] = []
    on_top = dict(ctx.on_top)
    for o in objs:
        if o == base:
            raise _NotUnderstood(f"{ref_text(o)} cannot be placed on itself")
        kind = ctx.scene.kind_of(base)
        into = kind == "mug"
        if into_word and kind != "mug":
            into = False
        acts.append(PlaceOn(o, base, into=into))
        if isinstance(base, str):
            on_top[base] = o
        base = o
    ctx.on_top = on_top
    return acts


def _is_pronoun(phrase: str) -> bool:
    return bool(
        re.fullmatch(
            r"(?:it|them|this|that|this one|that one|the same(?: one| block)?|"
            r"the (?:picked|grabbed|held)(?: up)? (?:one|block|object))",
            phrase.strip(),
        )
    )


def _moved_object(phrase: str, ctx: _Ctx) -> Ref:
    if not phrase or _is_pronoun(phrase):
        if ctx.holding is not None:
            return ctx.holding
        if ctx.scene.last:
            return ctx.scene.last[-1]
        raise _NotUnderstood("the object to place is not named")
    return _resolve1(ctx, phrase, "the object to place")
