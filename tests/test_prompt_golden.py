"""The rendered prompt bytes of fixed requests are the ones recorded before the prompts moved.

Recorded logs replay by prompt content (the replay backend matches the rendered messages), so
any change to what a role renders for the same request must be a new prompt version, never an
edit of an existing one. `tests/data/prompt_golden.json` holds 31 requests (handcrafted ones
with every prompt section, each solver version, and the requests of a demo run) with the
messages, version label and answer schema they rendered to.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import msgspec
import pytest
from triplebus.agents.simplifier.prompt import PROMPT as SIMPLIFIER
from triplebus.agents.solver.prompt import PROMPT as SOLVER
from triplebus.agents.summarizer.prompt import CRITIC_PROMPT as CRITIC
from triplebus.agents.summarizer.prompt import PROMPT as SUMMARIZER
from triplebus.llm.prompting import RolePrompt
from triplebus.schemas import CritiqueRequest, SimplifyRequest, SolveRequest, SummarizeRequest

_GOLDEN = json.loads((Path(__file__).parent / "data" / "prompt_golden.json").read_text("utf-8"))
_REQUEST = SimplifyRequest | SolveRequest | SummarizeRequest | CritiqueRequest
_PROMPTS: dict[str, RolePrompt[Any]] = {p.role: p for p in (SIMPLIFIER, SOLVER, SUMMARIZER, CRITIC)}


@pytest.mark.parametrize(
    "case",
    _GOLDEN["cases"],
    ids=[f"{i}-{c['role']}.{c['version']}" for i, c in enumerate(_GOLDEN["cases"])],
)
def test_rendered_prompt_is_byte_identical(case: dict[str, Any]) -> None:
    request = msgspec.convert(case["request"], _REQUEST)
    prompt, version = _PROMPTS[case["role"]], case["version"]
    messages = prompt.render(request, version=version)
    assert [{"role": m.role, "content": m.content} for m in messages] == case["messages"]
    assert prompt.version_label(version) == case["prompt_version"]
    assert prompt.response_schema(request, version) == case["response_schema"]


def test_the_golden_file_covers_every_shipped_template() -> None:
    """A new prompt version is pinned when it is added (then it can never silently change)."""
    pairs = {(c["role"], c["version"]) for c in _GOLDEN["cases"]}
    shipped = {
        tuple(t.name.removesuffix(".md").split(".", 1))
        for prompt in _PROMPTS.values()
        for t in resources.files(prompt.package).joinpath("prompts").iterdir()
        if t.name.startswith(f"{prompt.role}.") and t.name.endswith(".md")
    }
    assert {("solver", "v2"), ("simplifier", "v3")} <= shipped and len(shipped) == 14
    assert shipped <= pairs
