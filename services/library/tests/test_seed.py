"""The packaged seed library: coverage of the LDIP families and code that passes every check."""

from __future__ import annotations

from triplebus.policy import check as codecheck
from triplebus.policy.learned import check_learned_demo
from triplebus.services.library import SEED_FAMILIES, load_seed

# LDIP's primitives. The encapsulated APIs (move_gripper_orientation, stack_object_on_object,
# pick_and_place_next_to) are not seeded: the Summary stage has to learn them.
BUILTINS = {
    "gripper_ctrl", "move", "get_current_pose", "get_obj_pose", "reset_robot", "grab",
    "get_obj_mass", "say",
}  # fmt: skip


def test_seed_apis_are_exactly_the_builtins() -> None:
    apis = load_seed().apis
    assert {a.name for a in apis} == BUILTINS
    assert all(a.builtin and a.source == "" and a.doc and a.signature for a in apis)


def test_every_family_is_covered() -> None:
    seed = load_seed()
    assert set(seed.families.values()) == set(SEED_FAMILIES)
    assert set(seed.families) == {d.id for d in seed.demos}


def test_seed_demos_are_distinct_and_pass_both_checks() -> None:
    seed = load_seed()
    assert len({d.id for d in seed.demos}) == len(seed.demos)
    assert len({d.task for d in seed.demos}) == len(seed.demos)
    for d in seed.demos:
        assert d.task and d.thought and d.code and d.source == "seed"
        assert set(d.apis) <= BUILTINS and d.apis, d.id
        assert check_learned_demo(d.code, BUILTINS, ()).problems == [], d.id
        assert codecheck.check_code(d.code, api_names=BUILTINS) == [], d.id


def test_learnable_apis_are_not_seeded() -> None:
    seed = load_seed()
    for name in ("stack_object_on_object", "pick_and_place_next_to"):
        assert name not in {a.name for a in seed.apis}
        assert not any(name in d.code for d in seed.demos)


def test_partially_observable_demos_sense_mass_and_cannot_demos_say() -> None:
    seed = load_seed()
    by_family: dict[str, list[str]] = {}
    for d in seed.demos:
        by_family.setdefault(seed.families[d.id], []).append(d.code)
    assert all("pri.get_obj_mass" in c for c in by_family["mass"])
    assert all(c.startswith("pri.say(") for c in by_family["cannot"])
