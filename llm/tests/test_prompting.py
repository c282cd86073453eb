"""The prompt-template engine: templates from a folder, placeholders, version labels."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import msgspec
import pytest
from role_requests import H, scene
from triplebus.llm import LLMConfigError
from triplebus.llm.prompting import RolePrompt, estimate_tokens, render_apis
from triplebus.policy.api import ENCAPSULATED_API_NAMES, builtin_api_defs
from triplebus.schemas import ChatMessage, SimplifyRequest, SolveRequest

TERSE: RolePrompt[SimplifyRequest] = RolePrompt(
    role="terse",
    request_type=SimplifyRequest,
    package="triplebus.no_such_package",
    fields=frozenset({"instruction"}),
    values=lambda r: {"instruction": r.instruction},
)


def test_templates_from_a_folder_fill_placeholders_once(tmp_path: Path) -> None:
    (tmp_path / "terse.v2.md").write_text(
        "header\n<!-- role: system -->\nTerse.\n<!-- role: user -->\n{{instruction}}\n"
    )
    req = SimplifyRequest(header=H, instruction="say {{instruction}}", scene=scene())
    msgs = TERSE.render(req, version="v2", prompt_dir=tmp_path)
    assert [(m.role, m.content) for m in msgs] == [
        ("system", "Terse."),
        ("user", "say {{instruction}}"),
    ]
    label = TERSE.version_label("v2", prompt_dir=tmp_path)
    assert label.startswith("terse.v2+") and len(label) == len("terse.v2+") + 8
    # an edit that keeps the version still changes the label: the digest is of the content
    other = tmp_path / "edited"
    other.mkdir()
    (other / "terse.v2.md").write_text("<!-- role: system -->\nTerse!\n")
    assert TERSE.version_label("v2", prompt_dir=other) != label


def test_template_errors_are_typed(tmp_path: Path) -> None:
    req = SimplifyRequest(header=H, instruction="x", scene=scene())
    with pytest.raises(LLMConfigError, match=r"not found in the triplebus\.no_such_package"):
        TERSE.render(req)
    (tmp_path / "terse.v3.md").write_text("<!-- role: user -->\n{{code}}\n")
    with pytest.raises(LLMConfigError, match="unknown placeholders"):
        TERSE.render(req, version="v3", prompt_dir=tmp_path)
    (tmp_path / "terse.v4.md").write_text("no markers here\n")
    with pytest.raises(LLMConfigError, match="no messages"):
        TERSE.render(req, version="v4", prompt_dir=tmp_path)
    wrong = SolveRequest(header=H, instruction="x", tasks=[], scene=scene())
    with pytest.raises(LLMConfigError, match="wrong request"):
        TERSE.render(wrong, prompt_dir=tmp_path)  # type: ignore[arg-type]


def test_the_api_listing_is_the_table_without_the_encapsulated_apis() -> None:
    listed = render_apis([])
    for a in builtin_api_defs():
        assert (f"- pri.{a.signature}\n  {a.doc}" in listed) == (
            a.name not in ENCAPSULATED_API_NAMES
        )


def test_a_request_is_shrunk_until_prompt_and_answer_fit_the_context(tmp_path: Path) -> None:
    (tmp_path / "terse.v1.md").write_text("<!-- role: user -->\n{{instruction}}\n")
    words = " ".join(["word"] * 300)  # 1,499 characters: about 500 tokens by the estimate

    def shorter(r: SimplifyRequest) -> SimplifyRequest | None:
        half = r.instruction[: len(r.instruction) // 2]
        return msgspec.structs.replace(r, instruction=half) if len(half) > 10 else None

    prompt = dataclasses.replace(TERSE, shrink=shorter)
    req = SimplifyRequest(header=H, instruction=words, scene=scene())
    kw: dict[str, Any] = {"max_tokens": 50, "prompt_dir": tmp_path}
    assert prompt.fitted_call(req, context_tokens=0, **kw).request is req
    assert prompt.fitted_call(req, context_tokens=600, **kw).request is req
    fitted = prompt.fitted_call(req, context_tokens=300, **kw)
    assert isinstance(fitted.request, SimplifyRequest)
    assert len(fitted.request.instruction) < len(words)
    assert estimate_tokens(fitted.messages) + 50 <= 300
    with pytest.raises(LLMConfigError, match="does not fit the model's context window"):
        prompt.fitted_call(req, context_tokens=40, **kw)


def test_the_token_estimate_errs_on_the_side_of_too_many() -> None:
    # Qwen2.5-Coder's tokenizer: 979 tokens for this 3,631-character simplifier prompt
    text = "x" * 3631
    assert estimate_tokens([ChatMessage(role="user", content=text)]) >= 979
