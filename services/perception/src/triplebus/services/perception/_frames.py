"""Camera frames as arrays and back, and their validation.

A `CameraFrame` carries packed rgb8 rows and float32 depth in metres along the optical axis
(little-endian, row-major). Structural problems raise `FrameError` here so the pipeline only
ever sees arrays of the declared shape.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from triplebus.schemas import CameraFrame, CameraInfo, Header
from triplebus.services.perception._errors import FrameError

__all__ = [
    "MAX_SIDE",
    "DepthImage",
    "RgbImage",
    "camera_frame",
    "frame_arrays",
    "validate_camera",
]

RgbImage = npt.NDArray[np.uint8]
DepthImage = npt.NDArray[np.float32]

MAX_SIDE = 8192
"""Largest accepted image side: bigger frames are refused before any allocation."""


def validate_camera(camera: CameraInfo) -> None:
    """Check that intrinsics and the camera pose are usable.

    Raises:
        FrameError: a size outside 1..MAX_SIDE, a non-positive or non-finite focal length, a
            transform that is not a finite 4x4 rigid transform, or near/far out of order.
    """
    for name in ("width", "height"):
        side = getattr(camera, name)
        if not 1 <= side <= MAX_SIDE:
            raise FrameError(f"camera.{name}", f"1..{MAX_SIDE} pixels", str(side))
    for name in ("fx", "fy"):
        f = getattr(camera, name)
        if not (math.isfinite(f) and f > 0):
            raise FrameError(f"camera.{name}", "a positive focal length in pixels", repr(f))
    for name in ("cx", "cy"):
        if not math.isfinite(getattr(camera, name)):
            raise FrameError(f"camera.{name}", "a finite principal point", "a non-finite value")
    m = camera.world_from_camera
    if len(m) != 16:
        raise FrameError("camera.world_from_camera", "16 numbers (row-major 4x4)", f"{len(m)}")
    t = np.asarray(m, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(t)):
        raise FrameError("camera.world_from_camera", "finite numbers", "NaN or infinity")
    r = t[:3, :3]
    if not (np.allclose(r @ r.T, np.eye(3), atol=1e-4) and np.allclose(t[3], [0, 0, 0, 1])):
        raise FrameError(
            "camera.world_from_camera", "a rigid transform (orthonormal rotation, last row "
            "0 0 0 1)", "a matrix that is not",
        )  # fmt: skip
    if not (0 <= camera.near < camera.far):
        raise FrameError("camera.near/far", "0 <= near < far", f"{camera.near}/{camera.far}")


def frame_arrays(frame: CameraFrame) -> tuple[RgbImage, DepthImage]:
    """Decode a frame into rgb (HxWx3 uint8) and depth (HxW float32 metres) views.

    Raises:
        FrameError: the camera is invalid, `rgb` is not width*height*3 bytes, or `depth` is
            missing or not width*height float32 values.
    """
    cam = frame.camera
    validate_camera(cam)
    w, h = cam.width, cam.height
    if len(frame.rgb) != w * h * 3:
        raise FrameError("rgb", f"{w}x{h}x3 = {w * h * 3} bytes of rgb8", f"{len(frame.rgb)} bytes")
    if not frame.depth:
        raise FrameError("depth", f"{w}x{h} float32 metres", "no depth (an RGB-only frame)")
    if len(frame.depth) != w * h * 4:
        raise FrameError(
            "depth", f"{w}x{h}x4 = {w * h * 4} bytes of float32", f"{len(frame.depth)} bytes"
        )
    rgb = np.frombuffer(frame.rgb, dtype=np.uint8).reshape(h, w, 3)
    depth = np.frombuffer(frame.depth, dtype="<f4").reshape(h, w)
    return rgb, depth.astype(np.float32, copy=False)


def camera_frame(
    header: Header,
    rgb: RgbImage,
    depth: DepthImage,
    camera: CameraInfo,
    *,
    frame_id: str = "camera",
    stamp_ns: int = 0,
) -> CameraFrame:
    """Pack arrays into a `CameraFrame` (the inverse of `frame_arrays`).

    Raises:
        FrameError: the array shapes do not match the camera's width and height.
    """
    w, h = camera.width, camera.height
    if rgb.shape != (h, w, 3):
        raise FrameError("rgb", f"an array of shape ({h}, {w}, 3)", str(rgb.shape))
    if depth.shape != (h, w):
        raise FrameError("depth", f"an array of shape ({h}, {w})", str(depth.shape))
    return CameraFrame(
        header=header,
        frame_id=frame_id,
        stamp_ns=stamp_ns,
        camera=camera,
        rgb=np.ascontiguousarray(rgb, dtype=np.uint8).tobytes(),
        depth=np.ascontiguousarray(depth, dtype="<f4").tobytes(),
    )
