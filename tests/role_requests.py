"""Typed role requests with every prompt section filled, shared by the prompt tests."""

from __future__ import annotations

import math

from triplebus.schemas import (
    ApiDef,
    CritiqueRequest,
    Demonstration,
    Header,
    ObjectObservation,
    SceneObservation,
    SimplifyRequest,
    SkillProposal,
    SolveRequest,
    SummarizeRequest,
)

H = Header(msg_id="sup/1", sender="sup", sent_ns=1, seq=1)


def scene(jitter: float = 0.0) -> SceneObservation:
    return SceneObservation(
        header=H,
        scene="partially_observable",
        objects=[
            ObjectObservation(
                name="block1",
                color="grey",
                shape="cube",
                aliases=["first_block"],
                position=(0.53727 + jitter, 0.22536, 0.44099),
                yaw=math.radians(26.1),
                mass=0.01,
                fixed=False,
            ),
            ObjectObservation(
                name="block4",
                color="grey",
                position=(0.70404, -0.23971, 0.44099),
                fixed=True,
            ),
            ObjectObservation(
                name="black_mug", kind="mug", color="black", position=(0.4417, -0.09788, 0.421)
            ),
        ],
        gripper_pos=(0.44898, -0.00145, 0.2384),
        notes=["block4 is welded to the table"],
    )


LEARNED = ApiDef(
    name="put_into_mug",
    signature="put_into_mug(obj: str, mug: str) -> None",
    doc="Drop obj into mug.",
    source="def put_into_mug(obj, mug):\n    pri.grab(obj)\n    pri.gripper_ctrl('open')\n",
    builtin=False,
)
DEMO = Demonstration(
    id="d1",
    task="Put block2 into white_mug.",
    thought="Grab it, move above the mug, open.",
    code="```python\npri.grab('block2')\npri.gripper_ctrl('open')```",
)


def requests() -> dict[str, SimplifyRequest | SolveRequest | SummarizeRequest | CritiqueRequest]:
    return {
        "simplifier": SimplifyRequest(
            header=H, instruction="Put the heaviest movable block in the night mug", scene=scene()
        ),
        "solver": SolveRequest(
            header=H,
            instruction="Put block1 in the night mug",
            tasks=["Pick up block1.", "Put block1 into black_mug."],
            scene=scene(),
            demos=[DEMO],
            apis=[LEARNED],
            attempt=2,
            previous_code="pri.grab('block9')",
            feedback="ValueError at line 1: unknown object 'block9'",
        ),
        "summarizer": SummarizeRequest(
            header=H,
            instruction="Put block1 in the black mug",
            tasks=["Put block1 into black_mug."],
            code="pri.grab('block1')\npri.gripper_ctrl('open')\n",
            apis=[LEARNED],
        ),
        "critic": CritiqueRequest(
            header=H,
            proposal=SkillProposal(
                header=H,
                api=LEARNED,
                demo=Demonstration(id="", task="Put block1 into black_mug.", code="x()"),
            ),
            original_code="pri.grab('block1')",
        ),
    }
