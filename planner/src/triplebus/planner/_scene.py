"""The rules planner's view of a scene, and resolution of a noun phrase to an object.

A phrase such as "the block that is the colour of a ripe tomato", "the cup that is darker",
"the cube second farthest from the green cube" or "the lightest movable block" is reduced to
features (kind, colour, shape, negations, lightness, a distance relation, a mass superlative)
and matched against the observed objects. Anything that does not name exactly one object is
reported as unresolved, never guessed.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from triplebus.planner._lexicon import (
    COLORS,
    LIGHTNESS,
    color_of_text,
    normalize,
    shape_of_text,
)
from triplebus.schemas import SceneObservation

__all__ = ["MassSelector", "Obj", "Ref", "Resolved", "Scene", "Unresolved"]

_BLOCK_WORDS = (
    r"blocks?|cubes?|squares?|bricks?|pieces?|boxe?s?|cuboids?|prisms?|cylinders?|"
    r"triangles?|circles?|hexagons?"
)
_MUG_WORDS = (
    r"mugs?|cups?|glass(?:es)?|containers?|vessels?|bowls?|beakers?|tumblers?|drink\w*|"
    r"coffee|tea|beverages?|sip\w*|pour\w*"
)
_ANY_WORDS = r"objects?|items?|things?|ones?"
_GRIPPER_REF = re.compile(
    r"\b(?:you|your|yourself|the gripper|gripper|current position|the robot|robot|end effector|"
    r"the hand|claw)\b"
)
_PRONOUN = re.compile(
    r"^(?:it|them|this|that|this one|that one|the same (?:one|block|object|cube)|"
    r"(?:this|that|the) (?:block|cube|object|square) (?:too|again)?)$"
)
_RELATION = re.compile(
    r"\b(?:(?P<ord>second|third|fourth|2nd|3rd|4th|next) )?(?:the )?"
    r"(?P<ext>closest|nearest|farthest|furthest|most distant|far away|far|close|near)"
    r"(?: one| block| object| cube)?(?: (?:to|from|with respect to|of|away from))?\s*(?P<ref>.*)$"
)
_NEGATION = re.compile(
    r"\bnot (?:of |in )?(?:an? |the )?(?:colou?r (?:of )?)?(?:the )?(?P<neg>[a-z ]+?)"
    r"(?=,| and | that | which | with |$)"
)
_ORDINALS = {"second": 1, "2nd": 1, "next": 1, "third": 2, "3rd": 2, "fourth": 3, "4th": 3}


@dataclass(frozen=True)
class Obj:
    """One object as the planner sees it. `position` is world x, y, z."""

    name: str
    kind: str
    color: str
    shape: str | None
    position: tuple[float, float, float]
    fixed: bool | None = None
    mass: float | None = None
    aliases: tuple[str, ...] = ()


@dataclass(frozen=True)
class MassSelector:
    """An object chosen at run time by sensed mass: the lightest/heaviest of `names`."""

    extreme: str  # "lightest" | "heaviest"
    names: tuple[str, ...]
    ordinal: int = 0

    def text(self) -> str:
        """The task-text form, e.g. "the lightest of block1, block2, block3"."""
        nth = {1: "second ", 2: "third ", 3: "fourth "}.get(self.ordinal, "")
        return f"the {nth}{self.extreme} of {', '.join(self.names)}"


Ref = str | MassSelector
"""An object reference in a task: a real object name, or a run-time mass selection."""


@dataclass(frozen=True)
class Resolved:
    refs: tuple[Ref, ...]


@dataclass(frozen=True)
class Unresolved:
    reason: str


def _xy_dist(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _dist(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    return math.dist(a, b)


@dataclass
class Scene:
    """The objects of a scene observation, with the resolution logic over them."""

    objects: list[Obj]
    gripper_xy: tuple[float, float, float] = (0.449, -0.001, 0.0)
    last: list[Ref] = field(default_factory=list)

    @classmethod
    def from_observation(cls, obs: SceneObservation) -> Scene:
        """Build from a `SceneObservation`; colour and shape fall back to the name/aliases."""
        objs: list[Obj] = []
        for o in obs.objects:
            words = " ".join([o.name, *o.aliases]).replace("_", " ").lower()
            color = o.color.lower().strip() if o.color else ""
            if color not in COLORS:
                found = [c for c in color_of_text(color or words) if c in COLORS]
                color = found[0] if found else ""
            shape = shape_of_text(o.shape.lower()) if o.shape else None
            if shape is None:
                # Only the aliases say the shape: a name like "red_block" carries none.
                alias_words = " ".join(o.aliases).replace("_", " ").lower()
                shape = shape_of_text(alias_words) if alias_words else None
            kind = o.kind
            if kind == "unknown":
                kind = "mug" if re.search(r"mug|cup", words) else "block"
            objs.append(
                Obj(
                    name=o.name,
                    kind=kind,
                    color=color,
                    shape=shape,
                    position=o.position,
                    fixed=o.fixed,
                    mass=o.mass,
                    aliases=tuple(o.aliases),
                )
            )
        return cls(objects=objs, gripper_xy=obs.gripper_pos)

    # -- lookup ---------------------------------------------------------------------------

    def by_name(self, name: str) -> Obj | None:
        for o in self.objects:
            if o.name == name or name in o.aliases:
                return o
        return None

    def names(self) -> list[str]:
        return [o.name for o in self.objects]

    def kind_of(self, ref: Ref) -> str:
        if isinstance(ref, MassSelector):
            return "block"
        o = self.by_name(ref)
        return o.kind if o else "block"

    def _exact_names(self, phrase: str) -> list[str]:
        """Real names (or aliases) written in the phrase, in order."""
        hits: list[tuple[int, str]] = []
        for o in self.objects:
            for n in (o.name, *o.aliases):
                if "_" not in n and not re.search(r"\d", n):
                    continue  # a plain word like "cube" is not a name
                for m in re.finditer(rf"(?<![\w]){re.escape(n.lower())}(?![\w])", phrase):
                    hits.append((m.start(), o.name))
        out: list[str] = []
        for _, n in sorted(hits):
            if n not in out:
                out.append(n)
        return out

    # -- resolution -----------------------------------------------------------------------

    def resolve_many(self, phrase: str) -> Resolved | Unresolved:
        """One or more objects: a single description or a list ("the red, blue and green
        blocks", "block1, block2")."""
        phrase = _strip(phrase)
        sel = self._mass_selector_text(phrase)
        if sel is not None:
            return Resolved((sel,))
        exact = self._exact_names(phrase)
        if exact and len(exact) > 1:
            return Resolved(tuple(exact))
        single = self.resolve(phrase)
        if isinstance(single, Resolved):
            return single
        parts = [p for p in re.split(r"\s*,\s*(?:and\s+)?|\s+and\s+|\s*&\s*", phrase) if p]
        if len(parts) < 2:
            return single
        tail = _kind_tail(parts[-1])
        refs: list[Ref] = []
        for p in parts:
            one = self.resolve(p if _kind_tail(p) else f"{p} {tail}".strip())
            if isinstance(one, Unresolved):
                return Unresolved(f"{p!r} in the list {phrase!r}: {one.reason}")
            refs.extend(one.refs)
        return Resolved(tuple(refs))

    def resolve(self, phrase: str) -> Resolved | Unresolved:
        """Exactly one object for a description, or why not."""
        phrase = _strip(phrase)
        if not phrase:
            return Unresolved("no object named")
        if _PRONOUN.match(phrase):
            if self.last:
                return Resolved((self.last[-1],))
            return Unresolved(f"{phrase!r} refers to nothing mentioned before")
        sel = self._mass_selector_text(phrase)
        if sel is not None:
            return Resolved((sel,))
        exact = self._exact_names(phrase)
        if len(exact) == 1 and not _RELATION.search(phrase):
            return Resolved((exact[0],))

        # A distance relation: "the block (second) closest to X".
        rel = _RELATION.search(phrase)
        if rel and rel.group("ext"):
            head = phrase[: rel.start()]
            ext = rel.group("ext")
            ref_text = rel.group("ref").strip()
            ordinal = _ORDINALS.get(rel.group("ord") or "", 0)
            far = ext in {"farthest", "furthest", "most distant", "far away", "far"}
            kind, _ = _kind(head + " " + ref_text if not _kind(head)[0] else head)
            usage_kind, _ = _kind(ref_text)
            if usage_kind == "mug" and re.search(r"drink|coffee|tea|beverage|sip|pour", ref_text):
                kind = "mug"
            anchor: tuple[float, float, float] | None = None
            exclude: set[str] = set()
            use_xy = False
            if not ref_text or _GRIPPER_REF.search(ref_text):
                anchor, use_xy = self.gripper_xy, True
            else:
                r = self.resolve(_cut_clause(ref_text))
                if isinstance(r, Unresolved):
                    return Unresolved(f"the reference of {phrase!r}: {r.reason}")
                ref_obj = r.refs[0]
                if isinstance(ref_obj, MassSelector):
                    return Unresolved(f"a distance to a mass-selected object in {phrase!r}")
                o = self.by_name(ref_obj)
                assert o is not None
                anchor = o.position
                exclude.add(o.name)
                if kind is None:
                    kind = o.kind
            pool = self._filter(head, kind=kind or "block", exclude=exclude)
            if isinstance(pool, Unresolved):
                return pool
            if not pool:
                return Unresolved(f"no candidate object for {phrase!r}")

            def key(o: Obj) -> float:
                assert anchor is not None
                return _xy_dist(o.position, anchor) if use_xy else _dist(o.position, anchor)

            ranked = sorted(pool, key=key, reverse=far)
            if ordinal >= len(ranked):
                return Unresolved(f"only {len(ranked)} candidates for {phrase!r}")
            # Ties (within 1 mm) make the answer depend on noise: say so instead of guessing.
            if (
                len(ranked) > ordinal + 1
                and abs(key(ranked[ordinal]) - key(ranked[ordinal + 1])) < 1e-3
            ):
                return Unresolved(f"a tie in distance for {phrase!r}")
            return Resolved((ranked[ordinal].name,))

        kind, _ = _kind(_NEGATION.sub(" ", phrase))
        pool = self._filter(phrase, kind=kind)
        if isinstance(pool, Unresolved):
            return pool
        weight = _weight_superlative(phrase, pool)
        if weight is not None:
            extreme, ordinal = weight
            if not re.search(r"\b(?:fixed|welded|immovable|static|stuck|glued)\b", phrase):
                # A block known to be welded down is never the one to pick by weight.
                pool = [o for o in pool if o.fixed is not True]
            masses = [o.mass for o in pool]
            if all(m is not None for m in masses) and pool:
                ranked = sorted(pool, key=lambda o: o.mass or 0.0, reverse=extreme == "heaviest")
                if ordinal < len(ranked):
                    return Resolved((ranked[ordinal].name,))
            if len(pool) < 2:
                return Unresolved(f"fewer than two candidates to weigh for {phrase!r}")
            return Resolved((MassSelector(extreme, tuple(o.name for o in pool), ordinal),))
        shade = _lightness(phrase)
        if shade is not None and len(pool) > 1:
            ranked = sorted(
                pool, key=lambda o: LIGHTNESS.get(o.color, 50.0), reverse=shade == "light"
            )
            a, b = LIGHTNESS.get(ranked[0].color, 50.0), LIGHTNESS.get(ranked[1].color, 50.0)
            if a == b:
                return Unresolved(f"no single {shade}est object for {phrase!r}")
            return Resolved((ranked[0].name,))
        if len(pool) == 1:
            return Resolved((pool[0].name,))
        if not pool:
            return Unresolved(f"no object in the scene matches {phrase!r}")
        return Unresolved(
            f"{phrase!r} matches {len(pool)} objects ({', '.join(o.name for o in pool)})"
        )

    def _mass_selector_text(self, phrase: str) -> MassSelector | None:
        m = re.match(r"^(?:the )?(?:(second|third|fourth) )?(lightest|heaviest) of (.+)$", phrase)
        if not m:
            return None
        names = tuple(n for n in re.split(r"\s*,\s*|\s+and\s+", m.group(3)) if n)
        if names and all(self.by_name(n) for n in names):
            return MassSelector(m.group(2), names, _ORDINALS.get(m.group(1) or "", 0))
        return None

    def _filter(
        self, phrase: str, kind: str | None, exclude: set[str] | None = None
    ) -> list[Obj] | Unresolved:
        """Objects matching the positive and negated features of `phrase`."""
        exclude = exclude or set()
        negs = [m.group("neg") for m in _NEGATION.finditer(phrase)]
        positive = _NEGATION.sub(" ", phrase)
        colors = [c for c in color_of_text(positive) if c != "gray" or "gray" in positive]
        present = {o.shape for o in self.objects if o.shape}
        # "square"/"cube" are also plain nouns for any block ("the blue square", "the cube
        # farthest from ..."): they name the shape only as "square block", "cube-shaped".
        generic = re.sub(r"\b(?:squares?|cubes?)\b", " ", positive)
        shape = shape_of_text(generic, present or None)
        if (
            shape is None
            and not colors
            and re.search(
                r"\b(?:square|cube|cubic)[- ](?:shaped |shape )?"
                r"(?:block|object|one|item|piece)s?\b|"
                r"\b(?:square|cube)[- ]shaped\b|shape of an? (?:square|cube)",
                positive,
            )
        ):
            shape = "square"
        if len(colors) > 1:
            return Unresolved(f"{phrase!r} names several colours ({', '.join(colors)})")
        pool: list[Obj] = []
        for o in self.objects:
            if o.name in exclude:
                continue
            if kind is not None and kind != "any" and o.kind != kind:
                continue
            if colors and o.color != colors[0]:
                continue
            if shape is not None and o.shape != shape:
                continue
            if (
                re.search(r"\b(?:fixed|welded|immovable|static|stuck|glued|unmovable)\b", positive)
                and o.fixed is not True
            ):
                continue
            if re.search(r"\b(?:movable|moveable|loose|free|liftable)\b", positive) and (
                o.fixed is True
            ):
                continue
            if any(_matches(o, n, present) for n in negs):
                continue
            pool.append(o)
        return pool


def _matches(o: Obj, text: str, present: set[str]) -> bool:
    kind, _ = _kind(text)
    if kind is not None and kind != "any" and o.kind == kind and not color_of_text(text):
        return True
    colors = color_of_text(text)
    if colors and o.color in colors:
        return True
    shape = shape_of_text(text, present or None)
    return bool(shape and not colors and o.shape == shape)


def _kind(text: str) -> tuple[str | None, str]:
    m_block = re.search(rf"\b(?:{_BLOCK_WORDS})\b", text)
    m_mug = re.search(rf"\b(?:{_MUG_WORDS})\b", text)
    if m_block and m_mug:
        first = m_block if m_block.start() < m_mug.start() else m_mug
        return ("block" if first is m_block else "mug"), first.group()
    if m_block:
        return "block", m_block.group()
    if m_mug:
        return "mug", m_mug.group()
    m_any = re.search(rf"\b(?:{_ANY_WORDS})\b", text)
    if m_any:
        return "any", m_any.group()
    return None, ""


def _kind_tail(text: str) -> str:
    """The trailing kind words of a list item ("colored blocks"), shared by earlier items."""
    m = re.search(
        rf"\b(?:colou?red |colou?r )?(?:{_BLOCK_WORDS}|{_MUG_WORDS}|{_ANY_WORDS})\b.*$", text
    )
    return m.group() if m else ""


def _weight_superlative(phrase: str, pool: list[Obj]) -> tuple[str, int] | None:
    if re.search(r"colou?r|shade|tone|hue", phrase) or all(o.kind == "mug" for o in pool):
        return None
    m = re.search(
        r"\b(?:(second|third) )?(lightest|lighter|light|least heavy|heaviest|heavier|"
        r"heavy|most massive|least massive)\b",
        phrase,
    )
    if not m:
        return None
    word = m.group(2)
    extreme = "lightest" if word.startswith(("light", "least")) else "heaviest"
    return extreme, _ORDINALS.get(m.group(1) or "", 0)


def _lightness(phrase: str) -> str | None:
    if re.search(r"\b(?:dark|darker|darkest|deep|deeper)\b", phrase):
        return "dark"
    if re.search(r"\b(?:light|lighter|lightest|bright|brighter|brightest|pale|paler)\b", phrase):
        return "light"
    return None


def _cut_clause(text: str) -> str:
    """The reference noun phrase of a relation, without trailing relative clauses."""
    return re.split(r"\s+(?:and|which|that|who)\s+(?:is|are|has|have|was)\b", text)[0]


def _strip(phrase: str) -> str:
    phrase = normalize(phrase)
    phrase = re.sub(r"^(?:please |then |and |to |first |finally |also )+", "", phrase)
    phrase = re.sub(
        r"\b(?:in order|in turn|in sequence|one by one|respectively|first|please|"
        r"as well)\b",
        " ",
        phrase,
    )
    return re.sub(r"\s+", " ", phrase).strip(" ,.")
