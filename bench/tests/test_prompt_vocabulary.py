"""The simplifier's prompts against the task generator's vocabularies: a held-out generated
suite must meet words the prompt never showed the model."""

from __future__ import annotations

import re

from role_requests import requests
from triplebus.agents.simplifier.prompt import PROMPT
from triplebus.bench.generate import HELD_OUT, TRAIN


def _system(version: str) -> str:
    return PROMPT.render(requests()["simplifier"], version=version)[0].content


def test_v6_uses_none_of_the_generators_words() -> None:
    """v4 and v5 do not pass this: "denim", "soot", "six-sided block", "hover ... over" are
    held-out words, so they are not for measuring held-out suites."""
    system = _system("v6")
    # What shows the model words for objects and requests: rule 1 and the worked examples.
    rule1 = system.split("Rules:\n1.", 1)[1].split("\n2. ", 1)[0]
    prompt = (rule1 + system.split("Examples (", 1)[1]).lower()
    words: set[str] = set()
    for vocab in (TRAIN, HELD_OUT):
        words |= {w for syns in vocab.colour.values() for w in syns}
        words |= {re.sub(r"^the ", "", p) for ps in vocab.mug.values() for p in ps}
        words |= {re.sub(r"^the ", "", p) for ps in vocab.shape.values() for p in ps}
        relations = (vocab.closest, vocab.farthest, vocab.second_farthest)
        words |= {p.split("{")[0].removeprefix("the ").strip() for ps in relations for p in ps}
    # The held-out request templates' own words (the train ones are the task forms' verbs).
    for templates in (HELD_OUT.open, HELD_OUT.close, HELD_OUT.reset, HELD_OUT.move,
                      HELD_OUT.facing, HELD_OUT.same_way, HELD_OUT.above, HELD_OUT.pick,
                      HELD_OUT.next_to, HELD_OUT.middle, HELD_OUT.in_mug, HELD_OUT.stack,
                      HELD_OUT.chain, HELD_OUT.mug_chain):  # fmt: skip
        words |= {t.split("{")[0].strip().rstrip(".;").lower() for t in templates}
    words |= {w for ws in HELD_OUT.dirs.values() for w in ws}
    words = {w.lower() for w in words if len(w) > 2}
    found = sorted(w for w in words if re.search(rf"\b{re.escape(w)}\b", prompt))
    assert found == [], found
    assert "denim" in words and "six-sided block" in words  # the check sees v5's words
    assert re.search(r"\bdenim\b", _system("v5").lower())  # ... and would refuse v5
