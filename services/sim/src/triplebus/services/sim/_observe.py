"""Ground-truth scene observations straight from the simulator."""

from __future__ import annotations

import math

from triplebus.schemas import Header, ObjectObservation, SceneObservation
from triplebus.services.sim._world import SimWorld

__all__ = ["ground_truth_objects", "ground_truth_observation"]


def ground_truth_objects(world: SimWorld) -> list[ObjectObservation]:
    """Every object of the world's current scene as the roles would see it.

    Mass is never observable (None). In the partially observable scene ("partial") which block
    is welded is not observable either (`fixed` None for blocks); mugs are always fixed.
    """
    hide_fixed = world.spec.name == "partial"
    out = []
    for o in world.spec.objects:
        pos, yaw = world.object_world_pose(o.name)
        fixed: bool | None = o.fixed
        if o.kind == "block" and hide_fixed:
            fixed = None
        out.append(
            ObjectObservation(
                name=o.name,
                kind=o.kind,
                color=o.color,
                shape=o.shape,
                aliases=list(o.aliases),
                position=(float(pos[0]), float(pos[1]), float(pos[2])),
                yaw=math.remainder(yaw, 2 * math.pi),
                size=o.size,
                confidence=1.0,
                fixed=fixed,
                mass=None,
            )
        )
    return out


def ground_truth_observation(world: SimWorld, *, header: Header) -> SceneObservation:
    """A `SceneObservation` (source "ground_truth") of the world's current state."""
    state = world.world_state()
    return SceneObservation(
        header=header,
        scene=world.spec.name,
        source="ground_truth",
        objects=ground_truth_objects(world),
        gripper_pos=state.gripper_pos,
        gripper_state=state.gripper_state,
        frame_id="world",
        confidence=1.0,
        notes=[
            f"positions are world metres (table top z = {world.spec.table_top_z:.3f}); "
            f"robot base at {list(world.spec.robot_base)}"
        ],
    )
