"""The prompt-template engine: templates from a folder, placeholders, version labels."""

from __future__ import annotations

from pathlib import Path

import pytest
from role_requests import H, scene
from triplebus.llm import LLMConfigError
from triplebus.llm.prompting import RolePrompt, render_apis
from triplebus.policy.api import ENCAPSULATED_API_NAMES, builtin_api_defs
from triplebus.schemas import SimplifyRequest, SolveRequest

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
