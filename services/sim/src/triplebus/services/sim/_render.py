"""RGB-D rendering from the calibrated table camera (used by `--render` and perception)."""

from __future__ import annotations

from functools import cache

import numpy as np
import numpy.typing as npt
from triplebus.schemas import CameraInfo
from triplebus.services.sim._scene import load_scene
from triplebus.services.sim._world import SimWorld

__all__ = ["render_rgbd", "save_png"]


@cache
def _world(scene: str) -> SimWorld:
    return SimWorld(load_scene(scene))


def render_rgbd(
    world: SimWorld | None = None,
    *,
    scene: str = "observable",
    layout_seed: int | None = None,
    width: int = 640,
    height: int = 480,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], CameraInfo]:
    """Render the table camera.

    Args:
        world: the world to render as it is; None renders a freshly reset `scene` (one cached
            world per scene and process).
        scene: scene name when `world` is None.
        layout_seed: randomized layout when `world` is None.
        width: image width in pixels.
        height: image height in pixels.

    Returns:
        rgb (uint8, HxWx3), depth (float32 metres along the optical axis, HxW) and the
        `CameraInfo` (pinhole intrinsics; `world_from_camera` in the OpenCV camera frame:
        x right, y down, z forward).
    """
    if world is None:
        world = _world(scene)
        world.reset(layout_seed)
    return world.render_rgbd(width, height)


def save_png(rgb: npt.NDArray[np.uint8], path: str) -> None:
    """Write an RGB image as PNG."""
    from PIL import Image

    Image.fromarray(rgb).save(path)
