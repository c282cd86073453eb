"""Complexity levels of an LDIP-style task: degree of implication x length of the program.

A task's level (1..7) adds two ordinal parts, each 0..3:

* **implication** ``d`` — how many implicit terms the instruction holds (capped at 3). An
  implicit term is a phrase the solver cannot map to an object name or a number by reading
  it: a colour named after a thing ("banana colored", "the colour of a ripe tomato"), a mug
  described by use or look ("the cup you drink coffee from", "milk colored mug"), a shape
  described by geometry ("no corners", "180° interior angles", "most corners"), a relative
  reference ("closest", "second farthest", "the middle of"), a perspective shift ("I am
  facing you"), or a weight reference ("lightest", "the fixed block"). Each match counts
  once; explicit names ("the red block", "the square block") count zero.
* **length** ``s`` — how many robot-API calls (``pri.<name>(``) the reference code makes,
  bucketed: 1-2 calls → 0, 3-5 → 1, 6-10 → 2, 11 or more → 3 (a single stack is 5 calls,
  a chain of three is over 10).

``level = 1 + d + s``: level 1 is "Close the gripper.", level 7 a four-block implicit chain.
Without reference code (a free instruction), ``s`` is estimated from the number of clauses.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["LEVELS", "Complexity", "api_call_count", "complexity", "implicit_terms"]

LEVELS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7)
"""Every level `complexity` can return."""

_CANONICAL = {
    "red",
    "green",
    "blue",
    "yellow",
    "white",
    "black",
    "square",
    "triangle",
    "circle",
    "hexagon",
    "triangular",
    "circular",
    "hexagonal",
    "cube",
}

# A colour or look named after a thing: "<word>(-| )colo(u)red", "colo(u)r of (a|the) <x>",
# "shares the colour", "same colour as", "<word>-like colour".
# A list of things sharing one "colored" ("the sky, strawberry and grass colored cubes")
# counts once per listed thing.
_COLOURED = re.compile(
    r"((?:['\u2018\u2019\"]?[a-z]+['\u2018\u2019\"]?,\s*)*(?:['\u2018\u2019\"]?[a-z]+['\u2018\u2019\"]?,?\s+and\s+))?"
    r"['\u2018\u2019\"]?([a-z]+)['\u2018\u2019\"]?[ -]colou?red\b"
)
_LISTED = re.compile(r"[a-z]+(?=['\u2018\u2019\"]?,|['\u2018\u2019\"]?,?\s+and\b)")
_COLOUR_OF = re.compile(
    r"\bcolou?r (?:of|like) (?:an? |the )?\w+|\b(?:shares?|same) (?:the )?colou?r"
    r"|\bcolou?red (?:like|as) |\bthe ['\u2018\u2019\"]?[a-z]+['\u2018\u2019\"]? colou?r\b(?! of)"
)
_CUES: tuple[re.Pattern[str], ...] = (
    # shape described by geometry
    re.compile(
        r"\bcorners?\b|\bvertic(?:es|e)\b|\binterior\b|\bangles?\b|\b\w+-sided\b"
        r"|\bedges?\b|\bhoneycomb\b|\brounded\b|\bbox-shaped\b|\bthree-cornered\b"
    ),
    # relative references
    re.compile(
        r"\b(?:closest|nearest|farthest|furthest|far away|nearer|further|middle|between)\b"
        r"|\bnext to (?:you|me)\b"
    ),
    # perspective shifts
    re.compile(r"\bfacing\b|\bi(?:'m| am) (?:on|at|standing)\b"),
    # weight references
    re.compile(
        r"\b(?:lightest|heaviest|lighter|heavier|fixed|welded|immovable|movable|weighs?"
        r"|mass)\b"
    ),
    # mugs by use
    re.compile(r"\b(?:drink(?:ing)?(?: \w+){0,2}|coffee|tea)\b"),
)


def implicit_terms(instruction: str) -> int:
    """Number of implicit terms in an instruction (see the module docstring)."""
    s = instruction.lower().replace("\u2019", "'")
    n = 0
    for m in _COLOURED.finditer(s):
        listed = _LISTED.findall(m.group(1) or "")
        n += sum(1 for w in [*listed, m.group(2)] if w not in _CANONICAL)
    n += len(_COLOUR_OF.findall(s))
    for cue in _CUES:
        n += len(cue.findall(s))
    return n


_CALL = re.compile(r"\bpri\.[A-Za-z_]\w*\s*\(")
_CLAUSE = re.compile(r"\bthen\b|\bfinally\b|\band then\b|;|,\s*and\b")


def api_call_count(code: str) -> int:
    """Robot-API calls written in policy code (static count; a loop body counts once)."""
    return len(_CALL.findall(code))


def _length_bucket(calls: int) -> int:
    if calls <= 2:
        return 0
    if calls <= 5:
        return 1
    if calls <= 10:
        return 2
    return 3


@dataclass(frozen=True, slots=True)
class Complexity:
    """A task's complexity: its level and the two parts it adds up from."""

    level: int
    implicit: int
    api_calls: int


def complexity(instruction: str, code: str = "") -> Complexity:
    """Level 1..7 of a task from its instruction and reference code (module docstring)."""
    implicit = implicit_terms(instruction)
    if code.strip():
        calls = api_call_count(code)
    else:  # no reference: about one stack (5 calls) per clause of a manipulation, 1 otherwise
        clauses = len([c for c in _CLAUSE.split(instruction.lower()) if c.strip(" ,.")])
        calls = (
            5 * clauses
            if re.search(r"\b(put|place|stack|grab|pick)\b", instruction.lower())
            else clauses
        )
    level = 1 + min(implicit, 3) + _length_bucket(calls)
    return Complexity(level=level, implicit=implicit, api_calls=calls)
