"""The sim worker on the bus: a pure request handler and the `triplebus-sim` entry point."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

import msgspec
from triplebus.runtime import NodeConfig
from triplebus.runtime.errors import TriplebusError
from triplebus.schemas import (
    CameraFrame,
    ExecuteRequest,
    ExecuteResult,
    Header,
    Message,
    ObserveRequest,
    RenderRequest,
    ResetRequest,
    RpcError,
    SceneObservation,
)
from triplebus.services.sim._executor import Sandbox

__all__ = ["SimConfig", "SimHandler", "main"]

HeaderFactory = Callable[[Message], Header]


class SimConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Config of one `triplebus-sim` process (TOML). `node.role` is forced to "sim"."""

    node: NodeConfig
    memory_mb: int = 2048
    max_timeout_s: float = 300.0
    # Development only: run programs without OS isolation where namespaces cannot be made.
    # Logged loudly at start, and every ExecuteResult's `isolation` says UNSAFE.
    unsafe_no_isolation: bool = False
    max_render_pixels: int = 1920 * 1080
    concurrency: int = 1


class SimHandler:
    """Answers ExecuteRequest / ResetRequest / ObserveRequest / RenderRequest.

    Pure (no Zenoh): `handle(req)` returns the reply message. It keeps no reply cache of its
    own: that a re-sent request is not executed twice (a supervisor re-sending after losing
    sight of a worker) is the node's reply cache's job, which binds a msg_id to the request's
    content so that a guessed id cannot be answered with another request's result.

    Args:
        header: builds a reply header for a request (`node.header(parent=req)`).
        sandbox: the sandbox to execute in (one per worker process).
        instance: this worker's instance name, reported in `ExecuteResult.worker`.
        max_timeout_s: cap on a request's `timeout_s`.
        max_render_pixels: cap on `width * height` of a render.
    """

    def __init__(
        self,
        header: HeaderFactory,
        sandbox: Sandbox,
        *,
        instance: str = "",
        max_timeout_s: float = 300.0,
        max_render_pixels: int = 1920 * 1080,
    ) -> None:
        self._header = header
        self.sandbox = sandbox
        self.instance = instance
        self.max_timeout_s = max_timeout_s
        self.max_render_pixels = max_render_pixels
        self._lock = threading.Lock()
        self.handled = 0
        self._scene = "observable"

    def __call__(self, req: Message) -> Message:
        return self.handle(req)

    def handle(self, req: Message) -> Message:
        """Reply to one request (never raises for a bad request: returns `RpcError`)."""
        with self._lock:  # the sandbox is serial
            reply = self._dispatch(req)
            self.handled += 1
            return reply

    def _dispatch(self, req: Message) -> Message:
        try:
            match req:
                case ExecuteRequest():
                    return self._execute(req)
                case ResetRequest(scene=scene, layout_seed=seed):
                    self.sandbox.reset(scene, seed)
                    self._scene = scene
                    return self._observe(req, scene)
                case ObserveRequest(scene=scene):
                    return self._observe(req, scene)
                case RenderRequest(width=w, height=h, scene=scene, layout_seed=seed):
                    if scene:  # the frame must show that scene's initial state
                        self.sandbox.reset(scene, seed)
                        self._scene = scene
                    return self._render(req, w, h)
        except TriplebusError as exc:
            return RpcError(
                header=self._header(req),
                error_kind=type(exc).__name__,
                message=str(exc),
                retryable=False,
            )
        return RpcError(
            header=self._header(req),
            error_kind="UnsupportedRequest",
            message=f"the sim does not answer {type(req).__name__}; it answers ExecuteRequest, "
            "ResetRequest, ObserveRequest and RenderRequest",
        )

    def _execute(self, req: ExecuteRequest) -> ExecuteResult:
        out = self.sandbox.execute(
            req.code,
            scene=req.scene,
            reset=req.reset,
            apis=req.apis,
            layout_seed=req.layout_seed,
            timeout_s=min(max(req.timeout_s, 0.1), self.max_timeout_s),
            dry_run=req.dry_run,
        )
        if not req.dry_run:
            self._scene = req.scene
        return ExecuteResult(
            header=self._header(req),
            ok=out.ok,
            error_kind=out.error_kind,
            error_message=out.error_message,
            error_line=out.error_line,
            final_state=out.final_state,
            api_calls=out.api_calls,
            said=out.said,
            sim_time_s=out.sim_time_s,
            wall_time_s=out.wall_time_s,
            worker=self.instance,
            isolation=out.isolation,
        )

    def _observe(self, req: Message, scene: str) -> SceneObservation:
        objects, state = self.sandbox.observe(scene)
        return SceneObservation(
            header=self._header(req),
            scene=scene,
            source="ground_truth",
            objects=objects,
            gripper_pos=state.gripper_pos,
            gripper_state=state.gripper_state,
            frame_id="world",
        )

    def _render(self, req: Message, width: int, height: int) -> Message:
        if width <= 0 or height <= 0 or width * height > self.max_render_pixels:
            return RpcError(
                header=self._header(req),
                error_kind="BadRequest",
                message=f"render size {width}x{height} must be positive and at most "
                f"{self.max_render_pixels} pixels",
            )
        rgb, depth, cam = self.sandbox.render(width, height)
        stamp = time.time_ns()
        return CameraFrame(
            header=self._header(req),
            frame_id=f"{self.instance or 'sim'}/{stamp}",
            stamp_ns=stamp,
            camera=cam,
            rgb=rgb.tobytes(),
            depth=depth.tobytes(),
        )


def main(argv: Sequence[str] | None = None) -> int:
    """`triplebus-sim --config FILE.toml [--set path=value]`: serve sim requests on the bus."""
    from triplebus.runtime.service import run_service

    sandboxes: list[Sandbox] = []

    def build(cfg: SimConfig, node: object) -> SimHandler:
        box = Sandbox(memory_mb=cfg.memory_mb, unsafe_no_isolation=cfg.unsafe_no_isolation)
        box.start()  # fail at start-up, not on the first request
        sandboxes.append(box)
        return SimHandler(
            lambda req: node.header(parent=req),  # type: ignore[attr-defined]
            box,
            instance=str(getattr(node, "instance", "")),
            max_timeout_s=cfg.max_timeout_s,
            max_render_pixels=cfg.max_render_pixels,
        )

    try:
        return run_service(
            "triplebus-sim", "sim", SimConfig, build, argv, concurrency=lambda cfg: 1
        )
    finally:
        for box in sandboxes:
            box.close()
