"""The sandboxed executor: typed results for broken code, a hostile corpus, learned APIs."""

from __future__ import annotations

import pytest
from triplebus.schemas import ApiDef
from triplebus.services.sim import Sandbox, load_scene, preflight

OK_CODE = """\
import numpy as np
red_pos, red_quat = pri.get_obj_pose('square_block')
pri.grab('blue_block')
pri.move(red_pos + np.array([0, -0.1, 0.1]), red_quat)
pri.gripper_ctrl('open')
pri.say('done')
print('moved')
"""


def test_runs_reference_style_code(sandbox: Sandbox) -> None:
    out = sandbox.execute(OK_CODE)
    assert out.ok, out.error_message
    assert out.error_kind == "" and out.error_line is None
    assert out.final_state is not None and out.final_state.gripper_state == "open"
    blue = out.final_state.objects["blue_block"].position
    assert blue[1] == pytest.approx(0.22536 - 0.1, abs=0.02)
    assert out.api_calls[:2] == ["get_obj_pose('square_block')", "grab('blue_block')"]
    assert out.said == ["done"] and out.printed == "moved\n"
    assert out.sim_time_s > 1.0 and out.wall_time_s > 0.0


@pytest.mark.parametrize(
    ("code", "kind", "line"),
    [
        ("x = 1\ny = (", "syntax", 2),
        ("x = 1\nprint(undefined)", "name_error", 2),
        ("pri.grab('red_block')\npri.move([0.5, 0, 0.2])", "api_usage", 2),
        ("\n\npri.grab('purple_block')", "unknown_object", 3),
        ("name = 'pur' + 'ple'\npri.grab(name)", "unknown_object", 2),
        ("pri.gripper_ctrl('half')", "api_usage", 1),
        ("pri.teleport()", "rejected", 1),
        ("x = [1, 2]\ny = x[5]", "runtime_error", 2),
        ("pri.move([3, 0, 0.2], [1, 0, 0, 0])", "unreachable", 1),
        ("def f(q):\n    pri.move(q, [1, 0, 0, 0])\nf([0.4, 0.0])", "api_usage", 2),
    ],
)
def test_broken_code_gives_a_typed_result_with_the_line(
    sandbox: Sandbox, code: str, kind: str, line: int
) -> None:
    out = sandbox.execute(code)
    assert not out.ok
    assert out.error_kind == kind, out.error_message
    assert out.error_line == line
    assert out.error_message


def test_preflight_refuses_before_any_motion(sandbox: Sandbox) -> None:
    out = sandbox.execute("pri.grab('red_block')\npri.grab('nope')")
    assert out.error_kind == "unknown_object" and out.error_line == 2
    assert out.api_calls == [] and out.final_state is None  # nothing ran
    scene = load_scene("observable")
    assert preflight("pri.grab('circle_block')", scene) is None
    assert preflight("pri.get_obj_pose()", scene) == (
        "api_usage",
        "pri.get_obj_pose takes 1 argument(s), 0 given; expected pri.get_obj_pose(name)",
        1,
    )


def test_dry_run_only_checks(sandbox: Sandbox) -> None:
    assert sandbox.execute("pri.grab('red_block')", dry_run=True).ok
    assert sandbox.execute("import os", dry_run=True).error_kind == "rejected"


LIFT = ApiDef(
    name="lift_above",
    signature="lift_above(name, height)",
    doc="grab a block and hold it height m above its start",
    source=(
        "def lift_above(name, height):\n"
        "    p, q = pri.get_obj_pose(name)\n"
        "    pri.grab(name)\n"
        "    pri.move(p + np.array([0, 0, height]), q)\n"
    ),
    builtin=False,
)


def test_learned_apis_are_checked_and_loaded(sandbox: Sandbox) -> None:
    out = sandbox.execute("pri.lift_above('red_block', 0.15)\nlift_above('blue_block', 0.12)",
                          apis=[LIFT])  # fmt: skip
    assert out.ok, out.error_message
    assert out.final_state is not None
    assert out.final_state.objects["blue_block"].position[2] > 0.5
    assert "lift_above('red_block', 0.15)" in out.api_calls
    bad = ApiDef(name="evil", signature="evil()", doc="", source="def evil():\n    import os\n",
                 builtin=False)  # fmt: skip
    refused = sandbox.execute("pri.evil()", apis=[bad])
    assert refused.error_kind == "rejected" and "evil" in refused.error_message
    wrong_count = sandbox.execute("pri.lift_above('red_block')", apis=[LIFT])
    assert wrong_count.error_kind == "api_usage" and "2 argument" in wrong_count.error_message


def test_learned_definition_of_an_encapsulated_api_is_the_one_that_runs(sandbox: Sandbox) -> None:
    # A learned stack_object_on_object that *lifts* instead of dropping: if the simulator's own
    # implementation ran, the block would end on the table, not in the air.
    odd = ApiDef(name="stack_object_on_object", signature="stack_object_on_object(top, base)",
                 doc="", builtin=False, source="def stack_object_on_object(top, base):\n"
                 "    pri.grab(top)\n")  # fmt: skip
    out = sandbox.execute("pri.stack_object_on_object('red_block', 'blue_block')", apis=[odd])
    assert out.ok and out.final_state is not None, out.error_message
    assert out.final_state.objects["red_block"].position[2] > 0.5
    native = sandbox.execute("pri.stack_object_on_object('red_block', 'blue_block')")
    assert native.final_state is not None
    assert native.final_state.objects["red_block"].position[2] < 0.5
    primitive = ApiDef(name="grab", signature="grab(name)", doc="", builtin=False,
                       source="def grab(name):\n    pri.say(name)\n")  # fmt: skip
    refused = sandbox.execute("pri.grab('red_block')", apis=[primitive])
    assert refused.error_kind == "rejected" and "replace the primitive" in refused.error_message


def test_error_inside_learned_api_reports_the_calling_line(sandbox: Sandbox) -> None:
    out = sandbox.execute("x = 1\npri.lift_above('red_block', 'high')", apis=[LIFT])
    assert out.error_kind == "runtime_error" and out.error_line == 2


def test_reset_false_continues_from_the_previous_state(sandbox: Sandbox) -> None:
    first = sandbox.execute("pri.move_gripper_orientation('left', 0.1)")
    second = sandbox.execute("pri.move_gripper_orientation('left', 0.05)", reset=False)
    assert first.final_state is not None and second.final_state is not None
    assert second.final_state.gripper_pos[1] == pytest.approx(
        first.final_state.gripper_pos[1] + 0.05, abs=0.005
    )


def test_partial_scene_and_seeded_layouts(sandbox: Sandbox) -> None:
    out = sandbox.execute("m = pri.get_obj_mass('block3')\npri.say(str(m))", scene="partial")
    assert out.ok and out.said == ["0.05"]
    assert out.final_state is not None and out.final_state.gripper_state == "initial"
    a = sandbox.execute("pri.get_obj_pose('red_block')", layout_seed=3)
    b = sandbox.execute("pri.get_obj_pose('red_block')", layout_seed=3)
    assert a.final_state == b.final_state
    assert a.final_state is not None
    assert a.final_state.objects["red_block"].position[0] != pytest.approx(0.53727, abs=1e-3)


def test_unknown_scene_is_a_typed_result(sandbox: Sandbox) -> None:
    out = sandbox.execute("pri.reset_robot()", scene="kitchen")
    assert out.error_kind == "unknown_scene" and "observable" in out.error_message


def test_observe_and_render_through_the_sandbox(sandbox: Sandbox) -> None:
    sandbox.reset("observable")
    objects, state = sandbox.observe("observable")
    assert {o.name for o in objects} >= {"red_block", "white_mug"}
    assert state.gripper_state == "initial"
    rgb, depth, cam = sandbox.render(160, 120)
    assert rgb.shape == (120, 160, 3) and depth.shape == (120, 160)
    assert cam.width == 160 and 0.5 < float(depth[60, 80]) < 1.0
