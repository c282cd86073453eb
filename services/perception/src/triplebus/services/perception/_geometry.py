"""Pinhole geometry: back-projection of depth to world points and pixel rays onto planes.

Pixel convention: OpenCV's (array index = pixel centre, the ray of pixel (u, v) passes
through ((u - cx)/fx, (v - cy)/fy, 1)), plus a per-camera `offset` (px) added to the index for
renderers that sample elsewhere (see `PerceptionParams.pixel_offset`).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from triplebus.schemas import CameraInfo

__all__ = ["WorldMaps", "backproject", "pixels_to_plane", "world_from_camera"]

F64 = npt.NDArray[np.float64]

Offset = tuple[float, float]


class WorldMaps:
    """Per-pixel world coordinates of a depth image; `valid` marks pixels with a real depth."""

    __slots__ = ("valid", "x", "y", "z")

    def __init__(self, x: F64, y: F64, z: F64, valid: npt.NDArray[np.bool_]) -> None:
        self.x, self.y, self.z, self.valid = x, y, z, valid


def world_from_camera(camera: CameraInfo) -> F64:
    """The camera-to-world transform as a 4x4 array."""
    return np.asarray(camera.world_from_camera, dtype=np.float64).reshape(4, 4)


def backproject(
    depth: npt.NDArray[np.float32], camera: CameraInfo, offset: Offset = (0.0, 0.0)
) -> WorldMaps:
    """World x, y, z (m) of every pixel; depth is metres along the optical axis.

    Pixels at or beyond the far plane (background), before the near plane, or non-finite are
    invalid; their coordinates are those of a zero depth (the camera centre) and must be masked.
    """
    h, w = depth.shape
    t = world_from_camera(camera)
    valid = np.isfinite(depth) & (depth > camera.near) & (depth < camera.far * 0.999)
    d = np.where(valid, depth, 0.0).astype(np.float64)
    xn = (np.arange(w, dtype=np.float64) + offset[0] - camera.cx) / camera.fx
    yn = (np.arange(h, dtype=np.float64) + offset[1] - camera.cy) / camera.fy
    xc = xn[None, :] * d
    yc = yn[:, None] * d
    out = [t[i, 0] * xc + t[i, 1] * yc + t[i, 2] * d + t[i, 3] for i in range(3)]
    return WorldMaps(out[0], out[1], out[2], valid)


def pixels_to_plane(uv: F64, z: float, camera: CameraInfo, offset: Offset = (0.0, 0.0)) -> F64:
    """Intersect the rays through image points (N x 2, array-index coordinates, sub-pixel
    allowed) with the horizontal world plane at height `z`; returns N x 2 world (x, y)."""
    t = world_from_camera(camera)
    ray_c = np.stack(
        [
            (uv[:, 0] + offset[0] - camera.cx) / camera.fx,
            (uv[:, 1] + offset[1] - camera.cy) / camera.fy,
            np.ones(len(uv)),
        ],
        axis=1,
    )
    ray_w = ray_c @ t[:3, :3].T
    origin = t[:3, 3]
    # A ray parallel to the plane never meets it; those points are pushed far away and the
    # caller's plausibility checks drop the shape.
    dz = np.where(np.abs(ray_w[:, 2]) < 1e-9, -1e-9, ray_w[:, 2])
    s = (z - origin[2]) / dz
    out: F64 = origin[None, :2] + s[:, None] * ray_w[:, :2]
    return out
