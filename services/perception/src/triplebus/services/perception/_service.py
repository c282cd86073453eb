"""The perception process: a pure `PerceptionHandler` and the thin `main()` around it."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

import msgspec
from triplebus.runtime import Bus, Node, NodeConfig, TriplebusError, load_config
from triplebus.schemas import CameraFrame, PerceiveRequest, RenderRequest, SceneObservation
from triplebus.services.perception._errors import RenderError
from triplebus.services.perception._frames import frame_arrays
from triplebus.services.perception._perceive import PerceptionParams, perceive

__all__ = ["PerceptionConfig", "PerceptionHandler", "main"]

log = logging.getLogger("triplebus.perception")


def _default_node() -> NodeConfig:
    return NodeConfig(role="perception")


class PerceptionConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Config of one perception process (TOML: `[node]`, `[params]`, `concurrency`)."""

    node: NodeConfig = msgspec.field(default_factory=_default_node)
    params: PerceptionParams = msgspec.field(default_factory=PerceptionParams)
    concurrency: int = 1


class PerceptionHandler:
    """Turns a `PerceiveRequest` into a `SceneObservation(source="perception")`.

    Args:
        bus: where reply headers come from and sim workers are asked for frames (a `Node` or
            a `FakeBus`).
        params: the pipeline's thresholds.
        failover: other sim workers tried when the one asked for a frame dies or drains.

    A request without a frame is rendered first: a `RenderRequest` for its scene and layout
    seed to a sim worker (which resets to that scene), so the frame comes to where it is used
    and crosses the bus once. A structurally broken frame (wrong sizes, no depth, impossible
    camera) raises `FrameError`, which the node turns into an `RpcError` reply; a frame that
    is merely uninformative gives an empty, low-confidence observation with notes.
    """

    def __init__(
        self, bus: Bus, params: PerceptionParams | None = None, *, failover: int = 2
    ) -> None:
        self.bus = bus
        self.params = params or PerceptionParams()
        self.failover = failover

    def handle(self, req: PerceiveRequest) -> SceneObservation:
        """Perceive the request's frame, or one rendered for it.

        Raises:
            FrameError: the frame cannot be decoded into images of its declared size.
            RequestError: no sim worker rendered the frame (none alive, none in time, or its
                error reply).
            RenderError: the worker answered the render with something else.
        """
        frame = req.frame if req.frame is not None else self._render(req)
        rgb, depth = frame_arrays(frame)
        result = perceive(
            rgb, depth, frame.camera, req.scene, params=self.params, frame_id=frame.frame_id,
        )  # fmt: skip
        return result.to_observation(self.bus.header(parent=req))

    def _render(self, req: PerceiveRequest) -> CameraFrame:
        ask = RenderRequest(
            header=self.bus.header(parent=req), scene=req.scene, layout_seed=req.layout_seed
        )
        reply = self.bus.request(
            "sim", ask, timeout=max(req.render_timeout_s, 0.1), failover=self.failover
        )
        if not isinstance(reply, CameraFrame):
            raise RenderError(reply.header.sender, type(reply).__name__)
        return reply

    __call__ = handle


def main(argv: Sequence[str] | None = None) -> int:
    """`triplebus-perception --config FILE.toml [--set a.b=value ...]`: serve PerceiveRequest
    (frames it is not given are rendered by a sim worker on the same bus)."""
    parser = argparse.ArgumentParser(prog="triplebus-perception", description=main.__doc__)
    parser.add_argument("--config", help="TOML file with [node] and optional [params]")
    parser.add_argument("--set", action="append", default=[], metavar="A.B=VALUE",
                        help="override a config value (repeatable)")  # fmt: skip
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        config = load_config(PerceptionConfig, args.config, args.set)
        if config.node.role != "perception":
            print(f"node.role must be 'perception', got {config.node.role!r}", file=sys.stderr)
            return 2
        with Node(config.node) as node:
            node.serve(PerceptionHandler(node, config.params), concurrency=config.concurrency)
            log.info("perception %s serving on ns %s", node.instance, node.ns)
            node.run_forever()
    except TriplebusError as exc:
        print(f"triplebus-perception: {exc}", file=sys.stderr)
        return 1
    return 0
