"""Camera frames as `foxglove.RawImage`, so Foxglove's Image panel shows what the sim saw.

A `CameraFrame` is recorded verbatim on its bus channel like every message; the recorder
also writes the colour image on a recorder-internal image channel in the JSON shape of
Foxglove's well-known `foxglove.RawImage` schema (binary data as base64).
"""

from __future__ import annotations

import base64
from typing import Any, Final

from triplebus.schemas import CameraFrame

__all__ = ["RAW_IMAGE_SCHEMA", "RAW_IMAGE_SCHEMA_NAME", "image_topic", "raw_image"]

RAW_IMAGE_SCHEMA_NAME: Final = "foxglove.RawImage"
RAW_IMAGE_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": RAW_IMAGE_SCHEMA_NAME,
    "description": "A raw image (Foxglove well-known schema)",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "required": ["sec", "nsec"],
        },
        "frame_id": {"type": "string"},
        "width": {"type": "integer", "minimum": 0},
        "height": {"type": "integer", "minimum": 0},
        "encoding": {"type": "string"},
        "step": {"type": "integer", "minimum": 0},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["timestamp", "frame_id", "width", "height", "encoding", "step", "data"],
}


def image_topic(ns: str, sender: str) -> str:
    """Recorder-internal MCAP topic (not a bus key) of one sender's camera images."""
    return f"_recorder/{ns}/image/{sender}"


def raw_image(frame: CameraFrame, *, depth: bool = False) -> dict[str, Any]:
    """The frame's colour (or depth, `32FC1`) image as a `foxglove.RawImage` JSON object.

    The timestamp is the frame's `stamp_ns`, or the header's send time without one.
    """
    cam = frame.camera
    stamp = frame.stamp_ns or frame.header.sent_ns
    payload = frame.depth if depth else frame.rgb
    return {
        "timestamp": {"sec": stamp // 1_000_000_000, "nsec": stamp % 1_000_000_000},
        "frame_id": frame.frame_id,
        "width": cam.width,
        "height": cam.height,
        "encoding": "32FC1" if depth else "rgb8",
        "step": cam.width * (4 if depth else 3),
        "data": base64.b64encode(payload).decode("ascii"),
    }
