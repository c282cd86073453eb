"""Task family of an LDIP-style instruction, from keywords (for per-family reports).

The families are LDIP's (docs/ARCHITECTURE.md, task files): open/close/reset,
gripper-relative moves, move relative to an object, pick up, place next to, place in the
middle, put in a mug, stack on blocks, stack on a mug, and combined long-horizon tasks. The
classifier reads only the instruction, so it works for generated suites and for predictions
without reference code. It is approximate by design (instructions are free text); it splits
the instruction into clauses at "then"/"finally" and classifies each clause, then the
sequence.
"""

from __future__ import annotations

import re

__all__ = ["FAMILIES", "classify_family"]

FAMILIES: tuple[str, ...] = (
    "open_close_reset",
    "gripper_move",
    "move_to_object",
    "pick_up",
    "place_next_to",
    "place_middle",
    "put_in_mug",
    "stack_on_block",
    "stack_on_mug",
    "combined",
)
"""Every family `classify_family` can return, in the order docs/ARCHITECTURE.md lists them."""

_PERSPECTIVE = re.compile(r"facing|i'm on your|i am on your|something i want")
_OBJECT = re.compile(r"\b(block|blocks|cube|cubes|square|squares|mug|mugs|cup|cups|object)\b")
_DISTANCE = re.compile(r"\d+(\.\d+)?\s*(cm|m)\b|\d*\.\d+\s*m\b")
_DIRECTION = re.compile(r"\b(left|right|front|behind|back|backward|forward)\b")
_MUG = re.compile(r"\b(mug|mugs|cup|cups)\b")
_IN_TURN = re.compile(r"\b(in turn|in order|stack|pile)\b")
_STACK = re.compile(
    r"\b(stack|stacks|pile|stake|on top|onto)\b|\bon (the )?[\w' -]*?\b(block|cube|square)s?\b"
)
_PICK = re.compile(r"\b(pick|grab|grip|lift|take)\b")
_GRIPPER = re.compile(r"\bgripper\b")
_SPLIT = re.compile(r"\bthen\b|\bfinally\b|;")


def _clause_kind(c: str) -> str:
    if _GRIPPER.search(c) and not _PICK.search(c):
        return "grip"
    if _DISTANCE.search(c) and _DIRECTION.search(c) and _OBJECT.search(c):
        return "next"
    if _MUG.search(c):
        return "mugstack" if _IN_TURN.search(c) else "mug"
    if _STACK.search(c):
        return "stack"
    if _PICK.search(c):
        return "pick"
    return "other"


def classify_family(instruction: str) -> str:
    """The LDIP task family of an instruction (one of `FAMILIES`)."""
    s = instruction.lower().replace("\u2019", "'").replace("\u2018", "'")
    if "middle" in s:
        return "place_middle"
    if _PERSPECTIVE.search(s):
        return "gripper_move"
    if not _OBJECT.search(s):
        return "gripper_move" if _DISTANCE.search(s) else "open_close_reset"
    kinds = [_clause_kind(c) for c in _SPLIT.split(s) if c.strip(" ,.")]
    manip = [k for k in kinds if k in ("next", "mug", "mugstack", "stack")]
    if not manip:
        if "pick" in kinds:
            return "pick_up"
        return "move_to_object"
    if all(k == "stack" for k in manip):
        return "stack_on_block"
    if manip[0] in ("mug", "mugstack") and all(k in ("stack", "mugstack") for k in manip[1:]):
        if len(manip) > 1 or manip[0] == "mugstack":
            return "stack_on_mug"
        return "put_in_mug"
    if manip == ["next"]:
        return "place_next_to"
    return "combined"
