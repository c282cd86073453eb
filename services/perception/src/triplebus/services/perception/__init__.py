"""Perception: an RGB-D frame of the table turned into the objects the roles reason about.

`perceive(rgb, depth, camera)` finds blocks and mugs with OpenCV (height map over the table,
connected components, HSV colour, top-face shape, yaw modulo symmetry, world position) and
returns a `Perception` that becomes a `SceneObservation(source="perception")`.
`PerceptionHandler` serves `PerceiveRequest` on the bus (asking a sim worker for the frame
when the request brings none); `main()` is `triplebus-perception`.
"""

from triplebus.services.perception._classify import (
    COLORS,
    SHAPES,
    SYMMETRY,
    ShapeFit,
    classify_color,
    fit_shape,
    wrap_angle,
)
from triplebus.services.perception._draw import annotate, project_points
from triplebus.services.perception._errors import FrameError, PerceptionError, RenderError
from triplebus.services.perception._frames import (
    camera_frame,
    frame_arrays,
    validate_camera,
)
from triplebus.services.perception._perceive import (
    Detection,
    Perception,
    PerceptionParams,
    perceive,
)
from triplebus.services.perception._service import PerceptionConfig, PerceptionHandler, main
from triplebus.services.perception._synthetic import (
    SyntheticObject,
    overhead_camera,
    render_synthetic,
)

__all__ = [
    "COLORS",
    "SHAPES",
    "SYMMETRY",
    "Detection",
    "FrameError",
    "Perception",
    "PerceptionConfig",
    "PerceptionError",
    "PerceptionHandler",
    "PerceptionParams",
    "RenderError",
    "ShapeFit",
    "SyntheticObject",
    "annotate",
    "camera_frame",
    "classify_color",
    "fit_shape",
    "frame_arrays",
    "main",
    "overhead_camera",
    "perceive",
    "project_points",
    "render_synthetic",
    "validate_camera",
    "wrap_angle",
]
