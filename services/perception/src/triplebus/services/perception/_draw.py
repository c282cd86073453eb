"""Annotated frames: outlines, names and yaw arrows drawn with OpenCV (BGR out, for imwrite)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
from triplebus.schemas import CameraInfo
from triplebus.services.perception._geometry import Offset, world_from_camera
from triplebus.services.perception._perceive import Perception, PerceptionParams

__all__ = ["annotate", "project_points"]


def project_points(
    points: npt.NDArray[np.float64], camera: CameraInfo, offset: Offset | None = None
) -> npt.NDArray[np.float64]:
    """World points (N x 3) to image array-index coordinates (N x 2); `offset` as in
    `PerceptionParams.pixel_offset` (its default when None)."""
    off = PerceptionParams().pixel_offset if offset is None else offset
    t = np.linalg.inv(world_from_camera(camera))
    pc = np.column_stack([points, np.ones(len(points))]) @ t.T
    z = np.where(np.abs(pc[:, 2]) < 1e-9, 1e-9, pc[:, 2])
    u = camera.fx * pc[:, 0] / z + camera.cx - off[0]
    v = camera.fy * pc[:, 1] / z + camera.cy - off[1]
    return np.column_stack([u, v])


def annotate(
    rgb: npt.NDArray[np.uint8], result: Perception, camera: CameraInfo
) -> npt.NDArray[np.uint8]:
    """A BGR copy of the frame with each detection's outline, name and yaw drawn on it.

    Green outlines are confident detections, orange ones below 0.6 confidence; the arrow
    shows the yaw of shapes that have one.
    """
    img = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    for d in result.detections:
        o = d.observation
        colour = (60, 220, 60) if o.confidence >= 0.6 else (0, 140, 255)
        if len(d.outline_px):
            pts = np.round(d.outline_px).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(img, [pts], True, colour, 1, cv2.LINE_AA)
        x, y, z = o.position
        top = z + o.size[2] / 2 if o.kind == "block" else z + o.size[2]
        centre = project_points(np.array([[x, y, top]]), camera)[0]
        tip_w = np.array([[x + 0.03 * math.cos(o.yaw), y + 0.03 * math.sin(o.yaw), top]])
        tip = project_points(tip_w, camera)[0]
        c = (round(centre[0]), round(centre[1]))
        if o.shape not in ("circle", "unknown"):
            cv2.arrowedLine(img, c, (round(tip[0]), round(tip[1])), colour, 1,
                            cv2.LINE_AA, tipLength=0.3)  # fmt: skip
        cv2.circle(img, c, 2, colour, -1)
        label = f"{o.name} {o.confidence:.2f}"
        cv2.putText(img, label, (c[0] + 4, c[1] - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (0, 0, 0), 2, cv2.LINE_AA)  # fmt: skip
        cv2.putText(img, label, (c[0] + 4, c[1] - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (255, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
    return img.astype(np.uint8, copy=False)
