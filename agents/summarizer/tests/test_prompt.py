"""The summarizer's and the critic's prompts, schemas and parsers."""

from __future__ import annotations

import ast
import json

import jsonschema
import pytest
from role_requests import requests
from triplebus.agents.summarizer.prompt import (
    CRITIC_PROMPT,
    PROMPT,
    parse_answer,
    parse_critic_answer,
)
from triplebus.llm import LLMMalformedResponse

GOOD = {
    "summarizer": {
        "api": {"name": "f", "signature": "f() -> None", "doc": "d", "source": "def f():\n  pass"},
        "demo": {"task": "t", "thought": "", "code": "pri.f()"},
        "reason": "",
    },
    "critic": {"accept": True, "reason": "fine"},
}


def test_summarizer_and_critic_prompts() -> None:
    s = "\n".join(m.content for m in PROMPT.render(requests()["summarizer"]))  # type: ignore[arg-type]
    assert "pri.grab('block1')" in s and "Put block1 into black_mug." in s
    assert "def put_into_mug" in s and '"api"' in s and '"demo"' in s
    c = "\n".join(m.content for m in CRITIC_PROMPT.render(requests()["critic"]))  # type: ignore[arg-type]
    assert "API name: put_into_mug" in c and "def put_into_mug(obj, mug):" in c
    assert "Demonstration task: Put block1 into black_mug." in c
    assert "Original code:" in c and '"accept"' in c
    assert CRITIC_PROMPT.call(requests()["critic"]).role == "critic"  # type: ignore[arg-type]


@pytest.mark.parametrize(("name", "prompt"), [("summarizer", PROMPT), ("critic", CRITIC_PROMPT)])
def test_schemas_are_valid_strict_and_independent_copies(name: str, prompt: object) -> None:
    schema = prompt.response_schema()  # type: ignore[attr-defined]
    assert schema is not None
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(GOOD[name], schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**GOOD[name], "extra": 1}, schema)
    schema["properties"] = {}
    assert prompt.response_schema() != schema  # type: ignore[attr-defined]


def test_summarizer_schema_allows_nulls() -> None:
    schema = PROMPT.response_schema()
    assert schema is not None
    jsonschema.validate({"api": None, "demo": None, "reason": "too specific"}, schema)


def test_parse_builds_wire_types() -> None:
    a = parse_answer(json.dumps(GOOD["summarizer"]))
    assert a.api is not None and a.demo is not None
    assert a.api.name == "f" and a.api.builtin is False and a.api.source.startswith("def f():")
    assert a.demo.apis == ["f"] and a.demo.source == "summarizer"
    assert a.demo.id.startswith("demo-") and a.demo.code == "pri.f()\n"
    assert parse_answer(json.dumps(GOOD["summarizer"])).demo == a.demo  # stable id
    n = parse_answer('{"api": null, "demo": null, "reason": "too specific"}')
    assert n.api is None and n.demo is None and n.reason == "too specific"


@pytest.mark.parametrize(
    ("api", "match"),
    [
        (
            {"name": "put in mug", "signature": "s", "doc": "d", "source": "def x(): pass"},
            "identifier",
        ),
        ({"name": "f", "signature": "s", "doc": "d", "source": "def g(): pass"}, "def f"),
        ({"name": "f", "doc": "d", "source": "def f(): pass"}, "wrong shape"),
    ],
)
def test_parse_errors(api: dict[str, str], match: str) -> None:
    with pytest.raises(LLMMalformedResponse, match=match):
        parse_answer(json.dumps({"api": api, "demo": None, "reason": ""}))


def test_parse_critic() -> None:
    assert parse_critic_answer('{"accept": true, "reason": " ok "}').reason == "ok"
    assert parse_critic_answer('```json\n{"accept": false}\n```').accept is False
    with pytest.raises(LLMMalformedResponse, match="wrong shape"):
        parse_critic_answer('{"accept": "yes", "reason": ""}')
    with pytest.raises(LLMMalformedResponse):
        parse_critic_answer("looks good to me")


def _api_source(source: str) -> str:
    answer = {**GOOD["summarizer"], "api": {"name": "f", "signature": "f()", "doc": "d"}}
    answer["api"]["source"] = source  # type: ignore[index]
    api = parse_answer(json.dumps(answer)).api
    assert api is not None
    return api.source


def test_annotations_are_cut_out_of_a_learned_api_and_nothing_else() -> None:
    # What Qwen2.5-Coder-1.5B wrote for its first success (the policy check refused it).
    qwen = (
        "def f(distance: float) -> None:\n"
        "    pos, quat = pri.get_current_pose()\n"
        "    pri.move(pos + np.array([-distance, 0.0, 0.0]), quat)\n"
    )
    assert _api_source(qwen) == (
        "def f(distance):\n"
        "    pos, quat = pri.get_current_pose()\n"
        "    pri.move(pos + np.array([-distance, 0.0, 0.0]), quat)\n"
    )
    every_kind = (
        "def f(a: 'str', /, b: list[int] = [1],  # öffnen: a comment stays\n"
        "      *rest: int, c: dict[str, float] = {}, **more: object) -> (\n"
        "        tuple[int, int]):\n"
        "    def inner(x: int)->int:\n"
        "        return x\n"
        "    return inner(1), b[0]\n"
    )
    cut = _api_source(every_kind)
    assert "# öffnen: a comment stays" in cut and "b = [1]" in cut and "c = {}" in cut
    tree = ast.parse(cut)
    for fn in (n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)):
        args = fn.args
        assert fn.returns is None
        assert all(
            a is None or a.annotation is None
            for a in [*args.posonlyargs, *args.args, *args.kwonlyargs, args.vararg, args.kwarg]
        )
    assert [a.arg for a in tree.body[0].args.args] == ["b"]  # type: ignore[attr-defined]


def test_a_source_that_does_not_parse_is_left_for_the_check() -> None:
    broken = "def f(x: int:\n    pass"
    assert _api_source(broken) == broken + "\n"


def _unannotated_tree(source: str) -> str:
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            node.returns = None
            a = node.args
            for arg in [*a.posonlyargs, *a.args, *a.kwonlyargs, a.vararg, a.kwarg]:
                if arg is not None:
                    arg.annotation = None
    return ast.dump(tree)


HOSTILE = [
    # A lambda as the annotation: its ":" is not the end of the header.
    "def f() -> lambda: pri.reset_robot()[0]: x",
    "def f(a: lambda: 1 = 2, b: (lambda q: q)(3) = 4): return a",
    # Line breaks that str.splitlines knows and the tokenizer does not, before a nested def.
    "def f(a: int):\n    s = 'x\u2028y\x0c\x85'  # '; pri.reset_robot()\n"
    "    def g(x: abcde):\n        return x\n    return g",
    "def f(a: int):\r    return a\r\ndef g(b: int) -> int:\r    return b",
    # Brackets around an annotation, a string annotation, a default after it.
    "def f(x: (((int))) = 1, *, y: 'a:b' = 2) -> ((str)): return x",
]


@pytest.mark.parametrize("source", HOSTILE)
def test_a_cut_source_is_the_same_program_or_the_source_is_left_alone(source: str) -> None:
    """Whatever the text, what comes out runs exactly the statements that went in."""
    out = _api_source(source)
    if out != source.strip() + "\n":
        assert ast.dump(ast.parse(out)) == _unannotated_tree(source.strip())


def test_the_lambda_annotation_goes_whole() -> None:
    assert _api_source(HOSTILE[0]) == "def f(): x\n"


@pytest.mark.parametrize(
    "source",
    [
        "def f(x: " + "(" * 5000 + "1" + ")" * 5000 + "): pass",  # nesting the parser refuses
        "def f(x: int): pass\n" + "#" * 100_000,  # longer than the check takes
    ],
)
def test_text_the_cut_cannot_handle_is_left_for_the_check(source: str) -> None:
    assert _api_source(source) == source.strip() + "\n"
