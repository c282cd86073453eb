"""The rules planner's vocabulary and the code that reads words with it.

The word lists (colours and their everyday synonyms, shapes, numbers, units, misspellings)
are data, in `lexicon.toml` beside this module; here are the matching rules built on them:
stems, distances, the typo-tolerant normaliser. Everything is general vocabulary; nothing is
keyed on a particular benchmark sentence.
"""

from __future__ import annotations

import difflib
import re
import tomllib
from importlib import resources
from typing import Any, Final

from triplebus.policy.api import DIRECTIONS as API_DIRECTIONS

__all__ = [
    "COLORS",
    "COLOR_WORDS",
    "DIRECTIONS",
    "LIGHTNESS",
    "SHAPE_WORDS",
    "color_of_text",
    "normalize",
    "parse_distance",
    "shape_of_text",
]


def _load() -> dict[str, Any]:
    text = (resources.files("triplebus.planner") / "lexicon.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


_DATA: Final = _load()

COLORS: Final[tuple[str, ...]] = tuple(_DATA["colors"])

# Word (or phrase) -> colour; `_stems` adds the forms that let "bloody", "leafy", "sandy",
# "fiery" and plurals find their base word.
_COLOR_SOURCES: Final[dict[str, tuple[str, ...]]] = {
    color: tuple(words) for color, words in _DATA["color_words"].items()
}


def _stems(word: str) -> set[str]:
    out = {word}
    if word.endswith("ies"):
        out.add(word[:-3] + "y")
    if word.endswith("es"):
        out.add(word[:-2])
    if word.endswith("s"):
        out.add(word[:-1])
    if word.endswith("y") and len(word) > 3:
        out.add(word[:-1])  # sandy -> sand, leafy -> leaf
        out.add(word[:-2] if word[-2] == word[-3] else word[:-1])  # sunny -> sun
    if word.endswith("iery"):
        out.add(word[:-4] + "ire")  # fiery -> fire
    if word.endswith("ed"):
        out.add(word[:-1])
        out.add(word[:-2])  # "colored"-like adjectives of nouns
    return out


COLOR_WORDS: Final[dict[str, str]] = {
    w: color for color, words in _COLOR_SOURCES.items() for w in words
}

# How light a colour is (0 = black, 100 = white): "the light-coloured mug", "the darker cup".
LIGHTNESS: Final[dict[str, float]] = {k: float(v) for k, v in _DATA["lightness"].items()}

# Canonical shapes: square (cube), triangle (triangular prism), circle (cylinder), hexagon.
SHAPE_WORDS: Final[dict[str, str]] = dict(_DATA["shape_words"])

CORNERS: Final[dict[str, int]] = dict(_DATA["corners"])

# Descriptions of a shape by its geometry; checked, in order, before the plain shape words.
_SHAPE_DESCRIPTORS: Final[tuple[tuple[str, str], ...]] = tuple(
    (d["pattern"], d["shape"]) for d in _DATA["shape_descriptors"]
)

# Superlatives over the number of corners.
_CORNER_SUPERLATIVE: Final = re.compile(
    r"\b(most|fewest|least|maximum|minimum|greatest|smallest|largest) (?:number of )?"
    r"(?:corners?|vertices|edges|angles|sides)\b"
)

# Unit vectors in the base frame (+x forward, +y left, +z up) of the planner's six canonical
# direction words, from the robot API's own table.
DIRECTIONS: Final[dict[str, tuple[float, float, float]]] = {
    word: API_DIRECTIONS[word] for word in ("left", "right", "forward", "backward", "up", "down")
}

_NUMBER_WORDS: Final[dict[str, float]] = dict(_DATA["number_words"])

_UNITS: Final[dict[str, float]] = dict(_DATA["units"])

_NUM = r"(?:\d+(?:\.\d+)?|\.\d+)"
_WORDNUM = "|".join(
    sorted((w for w in _NUMBER_WORDS if w not in {"a", "an"}), key=len, reverse=True)
)
_UNIT = (
    r"(?:millimet(?:er|re)s?|centimet(?:er|re)s?|decimet(?:er|re)s?|met(?:er|re)s?|"
    r"mm|cm|dm|m|inch(?:es)?|ft|foot|feet)"
)
DISTANCE_RE: Final = re.compile(
    rf"(?<![\w.])(?P<num>{_NUM}|(?:(?:{_WORDNUM})(?:[ -](?:{_WORDNUM}))?)|an?)"
    rf"(?: of an?| an?)? ?(?:-| )?(?P<unit>{_UNIT})(?![a-z])",
)


def parse_distance(match: re.Match[str]) -> float:
    """Metres for a `DISTANCE_RE` match ("10cm", "0.1 m", "fifteen centimetres")."""
    num = match.group("num")
    try:
        value = float(num)
    except ValueError:
        value = 0.0
        for part in re.split(r"[ -]", num):
            value = (
                value * _NUMBER_WORDS[part] if part in {"hundred"} else value + _NUMBER_WORDS[part]
            )
    unit = match.group("unit")
    unit = unit[:-1] if unit.endswith("s") and unit not in {"ms"} else unit
    unit = {"metre": "meter"}.get(unit, unit)
    return value * _UNITS[unit]


# Frequent misspellings are caught by edit distance against this vocabulary.
_VOCAB: Final[tuple[str, ...]] = tuple(sorted({*COLOR_WORDS, *SHAPE_WORDS, *_DATA["vocabulary"]}))
_TYPO_FIXES: Final[dict[str, str]] = dict(_DATA["typos"])
_KEEP: Final = frozenset(_DATA["keep"])


def _fix_word(word: str) -> str:
    if word in _TYPO_FIXES:
        return _TYPO_FIXES[word]
    if len(word) < 5 or word in _KEEP or word in _VOCAB or not word.isalpha():
        return word
    close = difflib.get_close_matches(word, _VOCAB, n=1, cutoff=0.86)
    return close[0] if close else word


def normalize(text: str) -> str:
    """Lower-case, unify quotes and spacing, fix common typos ("cloest", "balck", "Stake")."""
    text = text.lower()
    text = re.sub("[\u2018\u2019\u201c\u201d\"'`\u00b4]", " ", text)
    text = text.replace("i ' m", "i am").replace("i m ", "i am ")
    text = re.sub(r"(\d)\s*°", r"\1 degrees", text)
    text = re.sub(r"(?<=\d)(?=[a-z])", " ", text)  # "10cm" -> "10 cm"
    text = re.sub(r"[!?;:]", ",", text)
    text = re.sub(r"\s+", " ", text)
    words = re.split(r"(\W+)", text)
    return "".join(_fix_word(w) if w and w[0].isalpha() else w for w in words).strip(" .,")


def color_of_text(text: str) -> list[str]:
    """Colours named in `text`, directly or through a synonym, in order of appearance."""
    found: list[tuple[int, str]] = []
    taken: list[tuple[int, int]] = []
    for phrase in sorted(COLOR_WORDS, key=len, reverse=True):
        for m in re.finditer(rf"\b{re.escape(phrase)}\b", text):
            if any(a < m.end() and m.start() < b for a, b in taken):
                continue
            taken.append((m.start(), m.end()))
            found.append((m.start(), COLOR_WORDS[phrase]))
    for m in re.finditer(r"\b[a-z]+\b", text):
        if any(a < m.end() and m.start() < b for a, b in taken):
            continue
        for stem in _stems(m.group()):
            if stem in COLOR_WORDS and len(stem) >= 3:
                found.append((m.start(), COLOR_WORDS[stem]))
                taken.append((m.start(), m.end()))
                break
    out: list[str] = []
    for _, color in sorted(found):
        if color not in out:
            out.append(color)
    return out


def shape_of_text(text: str, present: set[str] | None = None) -> str | None:
    """The shape a phrase describes ("no corners" -> circle), or None.

    `present` (shapes in the scene) lets "the most corners" pick the best present shape.
    """
    m = _CORNER_SUPERLATIVE.search(text)
    if m:
        pool = {s: n for s, n in CORNERS.items() if present is None or s in present}
        if not pool:
            return None
        if m.group(1) in {"most", "maximum", "greatest", "largest"}:
            return max(pool, key=lambda s: pool[s])
        with_corners = {s: n for s, n in pool.items() if n > 0} or pool
        return min(with_corners, key=lambda s: with_corners[s])
    for pattern, shape in _SHAPE_DESCRIPTORS:
        if re.search(pattern, text):
            return shape
    for word in re.findall(r"[a-z]+", text):
        for stem in _stems(word):
            if stem in SHAPE_WORDS:
                return SHAPE_WORDS[stem]
    return None
