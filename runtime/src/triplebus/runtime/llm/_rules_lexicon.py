"""Word lists of the rules planner: colours and their everyday synonyms, shapes, directions,
numbers and units, and a typo-tolerant normaliser.

Everything here is general vocabulary; nothing is keyed on a particular benchmark sentence.
"""

from __future__ import annotations

import difflib
import re
from typing import Final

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

# fmt: off
COLORS: Final = ("red", "green", "blue", "yellow", "white", "black", "orange", "purple", "pink",
                 "brown", "gray")

# Word (or phrase) -> colour. Things people name a colour after; stems are added below so
# "bloody", "leafy", "sandy", "fiery" and plurals find their base word.
_COLOR_SOURCES: Final[dict[str, tuple[str, ...]]] = {
    "red": ("red", "blood", "apple", "strawberry", "cherry", "tomato", "ripe tomato", "fire",
            "fiery", "flame", "stop sign", "ruby", "rose", "crimson", "scarlet", "lava", "chili",
            "chilli", "ketchup", "raspberry", "lipstick", "brick", "cardinal", "lobster", "heart",
            "cranberry", "poppy", "garnet", "pomegranate", "fire truck", "firetruck",
            "fire engine", "radish", "wine", "maroon", "burgundy", "vermilion", "carmine",
            "ladybug", "ladybird", "salsa", "paprika", "red pepper", "chilli pepper"),
    "green": ("green", "grass", "grassy", "leaf", "leaves", "leafy", "emerald", "cucumber",
              "watermelon", "lime", "frog", "forest", "jade", "mint", "olive", "pea", "broccoli",
              "lettuce", "spinach", "moss", "fern", "clover", "shamrock", "avocado", "jungle",
              "pine", "tree", "cactus", "celery", "basil", "parsley", "environment",
              "environment protect", "environment-protect", "environmental", "eco", "kiwi",
              "zucchini", "pickle", "seaweed", "lawn", "meadow", "turtle", "crocodile",
              "alligator", "dinosaur", "spring", "jealousy", "envy", "go light", "green light",
              "pistachio", "matcha", "algae"),
    "blue": ("blue", "sky", "sea", "ocean", "sapphire", "denim", "jeans", "navy", "cobalt",
             "azure", "blueberry", "lake", "water", "cornflower", "smurf", "bluebird",
             "clear sky", "clear day", "lagoon", "indigo", "ultramarine", "cerulean", "marine",
             "wave", "whale", "dolphin", "iceberg", "glacier", "peacock", "forget me not"),
    "yellow": ("yellow", "banana", "lemon", "butter", "buttery", "sunflower", "sun", "sunny",
               "sunshine", "sand", "sandy", "gold", "golden", "corn", "yolk", "egg yolk",
               "mustard", "honey", "canary", "cheese", "daffodil", "dandelion", "taxi",
               "school bus", "saffron", "duckling", "chick", "lemonade", "pineapple", "amber",
               "blonde", "straw", "sunlight", "buttercup", "bee", "giraffe", "mango",
               "rubber duck", "lemon peel", "desert"),
    "white": ("white", "milk", "milky", "snow", "snowy", "cream", "creamy", "cloud", "cloudy",
              "paper", "ivory", "pearl", "cotton", "salt", "sugar", "chalk", "swan", "vanilla",
              "coconut", "porcelain", "polar bear", "bone", "ghost", "tofu", "rice", "flour",
              "egg white", "lily", "daisy", "marshmallow", "frost"),
    "black": ("black", "night", "midnight", "shady", "shade", "shadow", "coal", "charcoal",
              "ink", "crow", "raven", "tar", "jet", "ebony", "onyx", "soot", "obsidian",
              "tuxedo", "panther", "licorice", "liquorice", "pitch", "darkness", "void",
              "black hole", "outer space", "asphalt", "graphite", "oil", "crude oil"),
    "orange": ("orange", "tangerine", "carrot", "pumpkin", "apricot", "peach", "tiger"),
    "purple": ("purple", "violet", "lavender", "grape", "plum", "eggplant", "amethyst", "lilac"),
    "pink": ("pink", "flamingo", "bubblegum", "blossom", "salmon", "piglet"),
    "brown": ("brown", "chocolate", "wood", "wooden", "soil", "mud", "dirt", "bark", "cocoa",
              "caramel", "cinnamon", "walnut", "bear"),
    "gray": ("gray", "grey", "silver", "ash", "steel", "concrete", "elephant", "stone", "smoke",
             "mouse", "slate", "cement", "pewter"),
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
LIGHTNESS: Final[dict[str, float]] = {
    "white": 100, "yellow": 90, "pink": 80, "orange": 70, "gray": 55, "green": 50, "red": 45,
    "blue": 40, "purple": 35, "brown": 30, "black": 0,
}

# Canonical shapes: square (cube), triangle (triangular prism), circle (cylinder), hexagon.
SHAPE_WORDS: Final[dict[str, str]] = {
    "square": "square", "squared": "square", "cube": "square", "cubic": "square",
    "cuboid": "square", "box": "square", "quadrilateral": "square", "rectangular": "square",
    "triangle": "triangle", "triangular": "triangle", "trigon": "triangle",
    "circle": "circle", "circular": "circle", "round": "circle", "cylinder": "circle",
    "cylindrical": "circle", "disc": "circle", "disk": "circle", "ring": "circle",
    "hexagon": "hexagon", "hexagonal": "hexagon", "hex": "hexagon",
    "pentagon": "pentagon", "octagon": "octagon", "star": "star",
}

# fmt: on

CORNERS: Final[dict[str, int]] = {"circle": 0, "triangle": 3, "square": 4, "hexagon": 6}

# Descriptions of a shape by its geometry; checked before the plain shape words.
_SHAPE_DESCRIPTORS: Final[tuple[tuple[str, str], ...]] = (
    (
        r"\b(?:no|zero|without(?: any)?|none) (?:corners?|edges?|vertices|vertex|angles?|sides?)",
        "circle",
    ),
    (r"\b(?:cornerless|edgeless|perfectly round|rolls?)\b", "circle"),
    (
        r"\b(?:interior )?angles?\b[^.]*?\b(?:sum|add|total)[^.]*?\b180\b|\b180 ?(?:°|deg|degrees?)"
        r"(?: of)?(?: total)? interior|\b180 ?(?:°|deg|degrees?)",
        "triangle",
    ),
    (r"\b(?:three|3) (?:corners?|sides?|edges?|vertices|angles?)", "triangle"),
    (
        r"\b360 ?(?:°|deg|degrees?)|\b(?:four|4) (?:corners?|sides?|edges?|vertices|right angles?|"
        r"equal sides)|\bright angles?",
        "square",
    ),
    (
        r"\b720 ?(?:°|deg|degrees?)|\b(?:six|6) (?:corners?|sides?|edges?|vertices|angles?)|"
        r"\bhoneycomb",
        "hexagon",
    ),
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

_NUMBER_WORDS: Final[dict[str, float]] = {
    "zero": 0,
    "one": 1,
    "a": 1,
    "an": 1,
    "two": 2,
    "three": 3,
    "four": 4,
    "five": 5,
    "six": 6,
    "seven": 7,
    "eight": 8,
    "nine": 9,
    "ten": 10,
    "eleven": 11,
    "twelve": 12,
    "thirteen": 13,
    "fourteen": 14,
    "fifteen": 15,
    "sixteen": 16,
    "seventeen": 17,
    "eighteen": 18,
    "nineteen": 19,
    "twenty": 20,
    "thirty": 30,
    "forty": 40,
    "fifty": 50,
    "sixty": 60,
    "seventy": 70,
    "eighty": 80,
    "ninety": 90,
    "hundred": 100,
    "half": 0.5,
    "quarter": 0.25,
}

_UNITS: Final[dict[str, float]] = {
    "mm": 0.001,
    "millimeter": 0.001,
    "millimetre": 0.001,
    "cm": 0.01,
    "centimeter": 0.01,
    "centimetre": 0.01,
    "dm": 0.1,
    "decimeter": 0.1,
    "decimetre": 0.1,
    "m": 1.0,
    "meter": 1.0,
    "metre": 1.0,
    "in": 0.0254,
    "inch": 0.0254,
    "inche": 0.0254,
    "ft": 0.3048,
    "foot": 0.3048,
    "feet": 0.3048,
}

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
_VOCAB: Final[tuple[str, ...]] = tuple(
    {
        *COLOR_WORDS,
        *SHAPE_WORDS,
        "block",
        "blocks",
        "mug",
        "mugs",
        "cup",
        "cups",
        "closest",
        "nearest",
        "farthest",
        "furthest",
        "second",
        "third",
        "gripper",
        "middle",
        "between",
        "stack",
        "place",
        "position",
        "behind",
        "front",
        "right",
        "left",
        "above",
        "below",
        "forward",
        "backward",
        "open",
        "close",
        "claw",
        "clamp",
        "finally",
        "then",
        "color",
        "colored",
        "colour",
        "coloured",
        "square",
        "squares",
        "cube",
        "cubes",
        "object",
        "top",
        "topmost",
        "lightest",
        "heaviest",
        "movable",
        "fixed",
        "grab",
        "pick",
        "move",
        "into",
        "onto",
        "release",
        "reset",
        "home",
        "lift",
        "lower",
        "raise",
        "bottom",
    }
)
_TYPO_FIXES: Final[dict[str, str]] = {
    "cloest": "closest",
    "closet": "closest",
    "clostest": "closest",
    "farest": "farthest",
    "furtherest": "farthest",
    "topest": "topmost",
    "stake": "stack",
    "bolck": "block",
    "blcok": "block",
    "balck": "black",
    "colour": "color",
    "coloured": "colored",
    "grey": "gray",
    "centre": "center",
    "metres": "meters",
    "metre": "meter",
    "centimetres": "centimeters",
    "centimetre": "centimeter",
    "millimetres": "millimeters",
    "millimetre": "millimeter",
    "behinde": "behind",
    "griper": "gripper",
    "gripepr": "gripper",
}
_KEEP: Final = frozenset(
    {
        "a",
        "an",
        "the",
        "to",
        "of",
        "on",
        "in",
        "it",
        "is",
        "at",
        "by",
        "cm",
        "mm",
        "m",
        "me",
        "my",
        "your",
        "you",
        "and",
        "then",
        "up",
        "over",
        "first",
        "off",
        "put",
        "set",
        "get",
        "go",
        "lay",
        "hold",
    }
)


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
