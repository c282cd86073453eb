"""Static checks of learned APIs and demonstration code, alone and through `Library.append`."""

from __future__ import annotations

import pytest
from triplebus.policy.learned import check_learned_api, check_learned_demo
from triplebus.schemas import ApiDef, Demonstration
from triplebus.services.library import ApiRejected, DemoRejected, Library, load_seed

BUILTINS = [a.name for a in load_seed().apis]

PICK_AND_PLACE = """
def pick_and_place_next_to(obj, ref, direction, distance):
    offsets = {'left': [0, 1, 0], 'right': [0, -1, 0], 'forward': [1, 0, 0], 'backward': [-1, 0, 0]}
    pri.grab(obj)
    ref_pos, ref_quat = pri.get_obj_pose(ref)
    target = ref_pos + np.array(offsets[direction]) * distance + np.array([0, 0, 0.1])
    pri.move(target, ref_quat)
    pri.gripper_ctrl('open')
"""


def _api(name: str, source: str) -> ApiDef:
    return ApiDef(name=name, signature=f"{name}(...)", doc="", source=source, builtin=False)


def test_good_api_passes_and_lists_what_it_uses() -> None:
    report = check_learned_api("pick_and_place_next_to", PICK_AND_PLACE, BUILTINS, [])
    assert report.problems == []
    assert report.apis == ["grab", "get_obj_pose", "move", "gripper_ctrl"]


def test_api_may_call_learned_apis_by_bare_name() -> None:
    src = "def place_twice(a, b, c):\n    pick_and_place_next_to(a, b, 'left', 0.1)\n" \
          "    pri.pick_and_place_next_to(c, a, 'left', 0.1)\n"  # fmt: skip
    report = check_learned_api("place_twice", src, BUILTINS, ["pick_and_place_next_to"])
    assert report.problems == []
    assert report.apis == ["pick_and_place_next_to"]


@pytest.mark.parametrize(
    ("name", "source", "reason"),
    [
        ("grab", "def grab(name):\n    pri.move(name, name)\n", "built-in API"),
        ("f", "import os\ndef f():\n    os.system('ls')\n", "import"),
        ("f", "def f():\n    pri.grab('a')\ndef g():\n    pri.grab('b')\n", "exactly one"),
        ("f", "def g():\n    pri.grab('a')\n", "named 'g'"),
        ("f", "def f():\n    return 1 + 2\n", "calls no existing API"),
        ("f", "def f(x):\n    pri.grab(x)\n    pri.teleport(x)\n", "pri.teleport"),
        ("f", "def f(x):\n    pri.grab(x)\n    helper(x)\n", "unknown function 'helper'"),
        ("f", "def f(x):\n    pri.grab(x)\n    eval(x)\n", "eval"),
        ("f", "def f(x):\n    pri.grab(x)\n    x.__class__\n", "'__class__'"),
        ("f", "def f(x):\n    pri.grab(x)\n    f(x)\n", "calls itself"),
        ("f", "def f(x):\n    pri.grab(x)\n    np.load(x)\n", "np.load"),
        ("f", "def f(x)\n    pri.grab(x)\n", "syntax error"),
        ("f", "pri.grab('a')\n", "exactly one"),
        ("len", "def len(x):\n    pri.grab(x)\n", "shadow"),
    ],
)
def test_unsafe_or_unknown_api_is_refused(name: str, source: str, reason: str) -> None:
    problems = check_learned_api(name, source, BUILTINS, []).problems
    assert any(reason in p for p in problems), problems


def test_demo_code_check() -> None:
    ok = check_learned_demo("pri.grab('red_block')\npri.reset_robot()", BUILTINS, [])
    assert ok.problems == [] and ok.apis == ["grab", "reset_robot"]
    bad = check_learned_demo("import os\nos.remove('x')", BUILTINS, [])
    assert bad.problems


def test_append_refuses_unsafe_api_and_keeps_version(hash_lib: Library) -> None:
    v = hash_lib.version
    with pytest.raises(ApiRejected) as info:
        hash_lib.append(api=_api("f", "def f():\n    __import__('os').system('ls')\n"))
    assert info.value.problems and hash_lib.version == v
    with pytest.raises(ApiRejected, match="built-in API"):
        hash_lib.append(api=_api("grab", "def grab(name):\n    pri.move(name, name)\n"))
    with pytest.raises(ApiRejected, match="no source"):
        hash_lib.append(api=_api("g", ""))


def test_append_refuses_api_calling_an_unlearned_api(hash_lib: Library) -> None:
    src = "def twice(a, b):\n    pri.stack_object_on_object(a, b)\n"
    with pytest.raises(ApiRejected, match="stack_object_on_object"):
        hash_lib.append(api=_api("twice", src))


def test_learned_api_is_a_building_block_for_the_next(hash_lib: Library) -> None:
    hash_lib.append(api=_api("pick_and_place_next_to", PICK_AND_PLACE))
    src = "def place_left(a, b):\n    pick_and_place_next_to(a, b, 'left', 0.1)\n"
    change = hash_lib.append(api=_api("place_left", src))
    assert change.added == ["api:place_left"]
    with pytest.raises(ApiRejected, match="a different learned API"):
        hash_lib.append(api=_api("place_left", src.replace("0.1", "0.2")))


def test_demo_with_unknown_api_is_refused_but_may_use_the_api_appended_with_it(
    hash_lib: Library,
) -> None:
    demo = Demonstration(
        id="", task="place red_block 0.1 m left of blue_block",
        code="pri.pick_and_place_next_to('red_block', 'blue_block', 'left', 0.1)",
    )  # fmt: skip
    with pytest.raises(DemoRejected, match="pick_and_place_next_to"):
        hash_lib.append(demo=demo)
    change = hash_lib.append(api=_api("pick_and_place_next_to", PICK_AND_PLACE), demo=demo)
    assert "api:pick_and_place_next_to" in change.added
    new = hash_lib.get_demo(change.added[1].removeprefix("demo:"))
    assert new.apis == ["pick_and_place_next_to"] and new.source == "learned"


# Skills a model might propose, using every builtin the sandbox allows (divmod, pow, iter,
# next and chr among them: one allow-list passed them and the other did not) and a few that
# must be refused.
AGREEMENT = [
    "def quotient_move(d):\n    q, r = divmod(d, 2)\n    p, o = pri.get_current_pose()\n"
    "    pri.move(p + np.array([0.0, 0.0, q]), o)",
    "def squared_move(d):\n    p, o = pri.get_current_pose()\n    pri.move(p + pow(d, 2), o)",
    "def first_grab(names):\n    it = iter(names)\n    pri.grab(next(it))",
    "def letter_grab(c):\n    pri.grab(chr(ord(c)) + '_block')",
    "def rounded_move(d):\n    p, o = pri.get_current_pose()\n"
    "    pri.move(p + round(abs(d), 3), o)",
    "def cumulative_move(d):\n    s = np.array([d, d, 0.0]).cumsum()\n"
    "    p, o = pri.get_current_pose()\n    pri.move(p + s, o)",
    "def computed(d):\n    [pri.grab][0]('red_block')",
    "def no_api(d):\n    return d + 1",
    "def grab(name):\n    pri.grab(name)",
    "def sneaky(d):\n    __import__('os')\n    pri.reset_robot()",
]


@pytest.mark.parametrize("source", AGREEMENT, ids=[s.split("(")[0][4:] for s in AGREEMENT])
def test_a_skill_the_supervisor_accepts_is_one_the_library_accepts(
    hash_lib: Library, source: str
) -> None:
    name = source.split("(")[0][4:]
    # the supervisor's static step, as `_verify` runs it before paying for a re-execution
    supervisor_ok = not check_learned_api(name, source, BUILTINS, []).problems
    try:
        hash_lib.append(api=_api(name, source))
    except ApiRejected:
        library_ok = False
    else:
        library_ok = True
    assert library_ok == supervisor_ok
    expected = name not in {"computed", "no_api", "grab", "sneaky"}
    assert supervisor_ok == expected, check_learned_api(name, source, BUILTINS, []).problems
