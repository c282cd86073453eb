"""Camera frames reach the log twice: verbatim on their bus channel, and as a
`foxglove.RawImage` on the recorder's image channel (what Foxglove's Image panel reads)."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import jsonschema
import msgspec
from mcap.reader import make_reader
from triplebus.schemas import CameraFrame, CameraInfo, Header, topics
from triplebus.services.recorder._foxglove import RAW_IMAGE_SCHEMA_NAME, raw_image
from triplebus.services.recorder._log import McapLog


def _frame(w: int = 4, h: int = 3) -> CameraFrame:
    cam = CameraInfo(
        width=w,
        height=h,
        fx=1,
        fy=1,
        cx=w / 2,
        cy=h / 2,
        world_from_camera=[1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1],
    )
    rgb = bytes(range(w * h * 3))
    return CameraFrame(
        header=Header(msg_id="sim-1/7", sender="sim-1", sent_ns=5, seq=7),
        frame_id="table",
        stamp_ns=1_500_000_000,
        camera=cam,
        rgb=rgb,
        depth=b"\0" * (w * h * 4),
    )


def test_raw_image_fields() -> None:
    img = raw_image(_frame())
    assert img["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert (img["width"], img["height"], img["encoding"], img["step"]) == (4, 3, "rgb8", 12)
    assert base64.b64decode(img["data"]) == _frame().rgb
    assert raw_image(_frame(), depth=True)["encoding"] == "32FC1"


def test_frame_is_recorded_verbatim_and_as_raw_image(tmp_path: Path) -> None:
    path = tmp_path / "frames.mcap"
    frame = _frame()
    payload = msgspec.json.encode(frame)
    key = topics.rpc_reply("lab", "sim", "sim-1").key
    with McapLog(path) as log:
        log.write(key, payload, 10)
        log.write(key, b'{"type":"CameraFrame","header":', 11)  # cut off: verbatim only
    with path.open("rb") as f:
        reader = make_reader(f)
        seen = [(ch.topic, sc.name, msg.data, sc.data) for sc, ch, msg in reader.iter_messages()]
    bus = [s for s in seen if s[0] == key]
    images = [s for s in seen if s[1] == RAW_IMAGE_SCHEMA_NAME]
    assert [s[2] for s in bus] == [payload, b'{"type":"CameraFrame","header":']
    assert len(images) == 1 and images[0][0] == "_recorder/lab/image/sim-1"
    img = json.loads(images[0][2])
    jsonschema.validate(img, json.loads(images[0][3]))
    assert base64.b64decode(img["data"]) == frame.rgb and img["frame_id"] == "table"
