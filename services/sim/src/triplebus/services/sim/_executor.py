"""Execution of policy code in layers, each of which assumes the one above has fallen.

1. the static allow-list check (`triplebus.policy.check`) refuses imports, dunder access,
   attribute stores, dangerous builtins, numpy members and dtypes before anything runs;
2. a pre-flight check validates API names, argument counts and literal object names against
   the scene, so obviously wrong code fails before any motion;
3. the program runs in a policy process of its own, forked fresh for it and holding no
   simulator: `np` and `math` are facades, and every `pri` call is a message to the sim
   worker (`_child.py`), which owns pybullet, the world and the outcome;
4. that process lives in its own namespaces on a read-only view of the filesystem, as an
   unprivileged user without capabilities, under rlimits and a seccomp filter
   (`_isolation.py`); where that cannot be set up, programs are refused with the reason;
5. the parent (`Sandbox`, here) enforces a hard wall-clock deadline on the worker and kills
   and restarts one that overruns or dies, so the executor keeps serving.
"""

from __future__ import annotations

import ast
import contextlib
import json
import logging
import os
import queue
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import msgspec
import numpy as np
import numpy.typing as npt
from triplebus.policy.api import (
    API_DOCS,
    API_PARAMS,
    BUILTIN_API_NAMES,
    DIRECTIONS,
    ENCAPSULATED_API_NAMES,
)
from triplebus.policy.check import check_code
from triplebus.policy.learned import check_learned_api
from triplebus.policy.parse import parse
from triplebus.schemas import ApiDef, CameraInfo, ObjectObservation, WorldState
from triplebus.services.sim._errors import SandboxError, UnknownSceneError
from triplebus.services.sim._protocol import (
    ErrorReply,
    ExecJob,
    ExecReply,
    Job,
    NativeJob,
    ObserveJob,
    ObserveReply,
    RenderJob,
    RenderReply,
    Reply,
    ResetJob,
    StateReply,
)
from triplebus.services.sim._scene import SceneSpec, load_scene, scene_names

__all__ = ["Outcome", "Sandbox", "SandboxPool", "preflight"]

log = logging.getLogger("triplebus.sim.sandbox")


@dataclass(frozen=True, slots=True)
class Outcome:
    """Result of executing policy code (the payload of an `ExecuteResult`)."""

    ok: bool
    error_kind: str = ""
    error_message: str = ""
    error_line: int | None = None
    final_state: WorldState | None = None
    api_calls: list[str] = field(default_factory=list)
    said: list[str] = field(default_factory=list)
    printed: str = ""
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    isolation: str = ""
    """What isolated the program (empty when it never reached a policy process)."""

    @classmethod
    def error(cls, kind: str, message: str, line: int | None = None) -> Outcome:
        return cls(ok=False, error_kind=kind, error_message=message, error_line=line)


# --- static checks ---------------------------------------------------------------------------

_NAME_ARGS: dict[str, tuple[int, ...]] = {
    "get_obj_pose": (0,), "grab": (0,), "get_obj_mass": (0,),
    "stack_object_on_object": (0, 1), "pick_and_place_next_to": (0, 1),
}  # fmt: skip
_DIRECTION_ARGS: dict[str, int] = {"move_gripper_orientation": 0, "pick_and_place_next_to": 2}


def _builtin_arity() -> dict[str, tuple[int, int, tuple[str, ...]]]:
    return {name: (len(p), len(p), p) for name, p in API_PARAMS.items()}


def _learned_arity(source: str, name: str) -> tuple[int, int, tuple[str, ...]] | None:
    for node in parse(source).body:
        if isinstance(node, ast.FunctionDef) and node.name == name:
            a = node.args
            if a.vararg or a.kwarg or a.kwonlyargs or a.posonlyargs:
                return None
            names = tuple(x.arg for x in a.args)
            return len(names) - len(a.defaults), len(names), names
    return None


def learned_sources(apis: Sequence[ApiDef]) -> list[tuple[str, str]]:
    """(name, source) of the learned APIs among `apis`: what the policy process defines."""
    return [(a.name, a.source) for a in apis if not a.builtin and a.source]


def preflight(
    code: str, scene: SceneSpec, apis: Sequence[ApiDef] = ()
) -> tuple[str, str, int] | None:
    """Check policy code against the allow-list and the scene before any motion.

    Returns:
        None when the code may run, else (error_kind, message, line).
    """
    defined = [name for name, _ in learned_sources(apis)]
    twice = sorted({n for n in defined if defined.count(n) > 1})
    if twice:
        # The policy process defines every source it is given, in order: each one must be
        # the one that was checked.
        return "rejected", f"learned API {twice[0]!r} is given more than once", 0
    learned = {a.name: a for a in apis if not a.builtin and a.source}
    api_names = BUILTIN_API_NAMES | set(learned)
    for a in learned.values():
        if a.name in BUILTIN_API_NAMES - ENCAPSULATED_API_NAMES:
            return "rejected", f"learned API {a.name!r} would replace the primitive pri.{a.name}", 0
        # The same check the supervisor and the library run: the allow-list, and a fresh
        # name (a learned `np`, `len` or `print` would replace the program's own) built from
        # existing APIs.
        others = [n for n in learned if n != a.name]
        bad = check_learned_api(a.name, a.source, BUILTIN_API_NAMES, others).problems
        if bad:
            return "rejected", f"learned API {a.name!r} refused: {bad[0]}", 0
    violations = check_code(code, api_names=api_names)
    if violations:
        v = violations[0]
        kind = "syntax" if v.message.startswith("syntax error") else "rejected"
        more = f" (and {len(violations) - 1} more)" if len(violations) > 1 else ""
        return kind, f"{v.message}{more}", v.line
    arity = dict(_builtin_arity())
    for a in learned.values():
        got = _learned_arity(a.source, a.name)
        if got is not None:
            arity[a.name] = got
    valid_names = scene.all_names()
    for node in ast.walk(parse(code)):
        if not (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and isinstance(node.func.value, ast.Name)
            and node.func.value.id == "pri"
        ):
            continue
        api = node.func.attr
        shown = API_DOCS[api][0] if api in API_DOCS else f"{api}(...)"
        if api not in arity:
            continue
        required, total, names = arity[api]
        starred = any(isinstance(a, ast.Starred) for a in node.args) or any(
            k.arg is None for k in node.keywords
        )
        if not starred:
            given = len(node.args) + len(node.keywords)
            unknown_kw = [k.arg for k in node.keywords if k.arg not in names]
            if unknown_kw:
                return "api_usage", f"pri.{api}: unexpected argument {unknown_kw[0]!r}; " \
                    f"expected pri.{shown}", node.lineno  # fmt: skip
            if not required <= given <= total:
                return (
                    "api_usage",
                    f"pri.{api} takes {total} argument(s), {given} given; expected pri.{shown}",
                    node.lineno,
                )
        if api in BUILTIN_API_NAMES:
            for i in _NAME_ARGS.get(api, ()):
                arg = node.args[i] if i < len(node.args) and not starred else None
                if isinstance(arg, ast.Constant) and arg.value not in valid_names:
                    return (
                        "unknown_object",
                        f"unknown object {arg.value!r} in pri.{api}; valid names are: "
                        + ", ".join(sorted(valid_names)),
                        node.lineno,
                    )
            d = _DIRECTION_ARGS.get(api)
            if d is not None and d < len(node.args) and not starred:
                arg = node.args[d]
                if isinstance(arg, ast.Constant) and (
                    not isinstance(arg.value, str) or arg.value.strip().lower() not in DIRECTIONS
                ):
                    return (
                        "api_usage",
                        f"pri.{api}: unknown direction {arg.value!r}; use one of "
                        + ", ".join(sorted(DIRECTIONS)),
                        node.lineno,
                    )
            first = node.args[0] if node.args else None
            if (
                api == "gripper_ctrl"
                and isinstance(first, ast.Constant)
                and first.value not in ("open", "close")
            ):
                return (
                    "api_usage",
                    f"pri.gripper_ctrl: state must be 'open' or 'close', got {first.value!r}",
                    node.lineno,
                )
    return None


# --- the sandbox process -----------------------------------------------------------------


_GRACE_S = 10.0
_START_TIMEOUT_S = 60.0
MAX_TIMEOUT_S = 3600.0
"""The longest budget one program may have (the service's `max_timeout_s` caps it further)."""


class Sandbox:
    """One sim worker process and its policy sandbox; restarts itself after a crash or a kill.
    Thread-safe (serial).

    Args:
        memory_mb: RLIMIT_AS of the worker and of each policy process.
        unsafe_no_isolation: fork policy processes without namespaces, filesystem view or a
            user change (rlimits and seccomp still apply). For development on hosts that
            cannot create namespaces; logged loudly, and every outcome says so.
    """

    def __init__(self, *, memory_mb: int = 2048, unsafe_no_isolation: bool = False) -> None:
        self.memory_mb = memory_mb
        self.unsafe_no_isolation = unsafe_no_isolation
        self._proc: subprocess.Popen[bytes] | None = None
        self._chunks: list[bytes] = []
        self._lock = threading.Lock()
        self._encoder = msgspec.json.Encoder()
        self._decoder = msgspec.json.Decoder(Reply)
        self.restarts = 0
        self._scene = "observable"
        self.isolation = ""
        """What isolates each program (set once the worker has started)."""
        self.refusal = ""
        """Why programs are refused, when the policy sandbox could not be set up."""

    # lifecycle -------------------------------------------------------------------------

    def _command(self) -> list[str]:
        mode = "unsafe" if self.unsafe_no_isolation else "isolated"
        return [
            sys.executable,
            "-I",
            "-m",
            "triplebus.services.sim._child",
            str(self.memory_mb),
            mode,
        ]

    def start(self) -> None:
        """Start the worker (if not running) and wait until it has built its first scene."""
        if self._proc is not None and self._proc.poll() is None:
            return
        self._proc = subprocess.Popen(
            self._command(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env={},
            cwd="/",
            start_new_session=True,  # its own process group: a kill takes any children too
        )
        self._chunks = []
        line = self._read_line(time.monotonic() + _START_TIMEOUT_S)
        try:
            ready = json.loads(line or b"{}")
        except ValueError:
            ready = {}
        if not ready.get("ready"):
            self._kill()
            why = ready.get("error") or f"no ready line within {_START_TIMEOUT_S:.0f} s"
            raise SandboxError(f"the sim worker did not start: {why}")
        self.isolation, self.refusal = ready.get("isolation", ""), ready.get("refusal", "")
        if self.refusal:
            log.error("policy programs will be refused: %s", self.refusal)
        elif self.unsafe_no_isolation:
            log.warning("UNSAFE: policy programs run without OS isolation: %s", self.isolation)

    def close(self) -> None:
        """Stop the child."""
        with self._lock:
            self._kill()

    def __enter__(self) -> Sandbox:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _kill(self) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        for stream in (proc.stdin, proc.stdout):
            if stream is not None:
                stream.close()

    @property
    def pid(self) -> int | None:
        """The child's pid, if it is running."""
        return None if self._proc is None else self._proc.pid

    # transport ---------------------------------------------------------------------------

    def _read_line(self, deadline: float) -> bytes | None:
        # Chunks are joined once a newline arrives: linear in the size of the reply.
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        fd = proc.stdout.fileno()
        while not self._chunks or b"\n" not in self._chunks[-1]:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            ready, _, _ = select.select([fd], [], [], remaining)
            if not ready:
                continue
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                return b""  # EOF: the worker died
            self._chunks.append(chunk)
        data = b"".join(self._chunks)
        line, _, rest = data.partition(b"\n")
        self._chunks = [rest] if rest else []
        return line

    def _call(self, job: Job, deadline_s: float) -> Reply:
        """Send a job; on overrun or death kill (and later restart) the child."""
        with self._lock:
            self.start()
            proc = self._proc
            assert proc is not None and proc.stdin is not None
            try:
                proc.stdin.write(self._encoder.encode(job) + b"\n")
                proc.stdin.flush()
            except BrokenPipeError:
                line: bytes | None = b""
            else:
                try:
                    line = self._read_line(time.monotonic() + deadline_s)
                except BaseException:
                    # A job is out and its reply may still come: a later call would read it
                    # as its own. Only a new worker is in step with us again.
                    self._kill()
                    raise
            if line:
                try:
                    return self._decoder.decode(line)
                except msgspec.DecodeError as exc:  # a worker bug; the next call starts afresh
                    self._kill()
                    self.restarts += 1
                    return ErrorReply(kind="protocol", message=f"bad reply from the worker: {exc}")
            if line is None:
                self._kill()
                self.restarts += 1
                return ErrorReply(kind="timeout", message=f"no reply within {deadline_s:.3g} s")
            try:
                code = proc.wait(timeout=_GRACE_S)
            except subprocess.TimeoutExpired:  # it closed its pipes but lives on: kill it
                self._kill()
                code = -signal.SIGKILL
            self._kill()
            self.restarts += 1
            # The worker has no CPU limit (its programs do): any death of it is a crash.
            how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
            return ErrorReply(kind="crash", message=f"the sim worker died ({how})")

    # jobs ------------------------------------------------------------------------------------

    def execute(
        self,
        code: str,
        *,
        scene: str = "observable",
        reset: bool = True,
        apis: Sequence[ApiDef] = (),
        layout_seed: int | None = None,
        timeout_s: float = 60.0,
        dry_run: bool = False,
    ) -> Outcome:
        """Check and run policy code; never raises for anything the code does.

        Args:
            code: Python source using `pri`, `np`, `math`.
            scene: scene name ("observable", "partial").
            reset: reset the scene first (False continues from the previous job's state).
            apis: learned APIs (`ApiDef` with `source`) loaded into the namespace.
            layout_seed: randomized layout instead of the published one.
            timeout_s: wall-time (and CPU-time) budget of the code.
            dry_run: only run the static and pre-flight checks.
        """
        t0 = time.perf_counter()
        if not (isinstance(timeout_s, int | float) and 0 < timeout_s <= MAX_TIMEOUT_S):
            return Outcome.error(
                "api_usage",
                f"timeout_s must be a number of seconds in (0, {MAX_TIMEOUT_S:.0f}], "
                f"got {timeout_s!r}",
            )
        try:
            spec = load_scene(scene)
        except UnknownSceneError as exc:
            return Outcome.error(exc.kind, str(exc))
        checked = preflight(code, spec, apis)
        if checked is not None:
            kind, message, line = checked
            return Outcome.error(kind, message, line or None)
        if dry_run:
            return Outcome(ok=True, wall_time_s=time.perf_counter() - t0)
        job = ExecJob(
            code=code,
            scene=scene,
            reset=reset,
            apis=learned_sources(apis),
            layout_seed=layout_seed,
            timeout_s=timeout_s,
        )
        reply = self._call(job, timeout_s + _GRACE_S)
        self._scene = scene
        wall = time.perf_counter() - t0
        if isinstance(reply, ExecReply):
            return Outcome(
                ok=reply.ok,
                error_kind=reply.error_kind,
                error_message=reply.error_message,
                error_line=reply.error_line,
                final_state=reply.final_state,
                api_calls=reply.api_calls,
                said=reply.said,
                printed=reply.printed,
                sim_time_s=reply.sim_time_s,
                wall_time_s=wall,
                isolation=reply.isolation,
            )
        if isinstance(reply, ErrorReply):
            return Outcome(
                ok=False, error_kind=reply.kind, error_message=reply.message, wall_time_s=wall
            )
        return Outcome.error("sandbox", f"unexpected reply {type(reply).__name__}")

    def run_native_for_tests(self, code: str, timeout_s: float = 10.0) -> ExecReply:
        """Test-only: run `code` in a policy process with the interpreter's full builtins.

        No static check, no pre-flight and no facades: the code may import `ctypes` and call
        any syscall, as a program that escaped the language layer could. What it can still
        do is what the OS layer allows; the isolation tests use this to show it. No bus
        message reaches this method (`SimHandler` only calls `execute`).
        """
        assert 0 < timeout_s <= MAX_TIMEOUT_S, timeout_s
        reply = self._call(NativeJob(code=code, timeout_s=timeout_s), timeout_s + _GRACE_S)
        if not isinstance(reply, ExecReply):
            raise _as_error(reply)
        return reply

    def reset(self, scene: str = "observable", layout_seed: int | None = None) -> WorldState:
        """Reset a scene; returns its state."""
        reply = self._call(ResetJob(scene=scene, layout_seed=layout_seed), _START_TIMEOUT_S)
        if not isinstance(reply, StateReply):
            raise _as_error(reply)
        self._scene = scene
        return reply.state

    def observe(self, scene: str = "observable") -> tuple[list[ObjectObservation], WorldState]:
        """Ground-truth objects and state of the scene (its current state if it is loaded)."""
        reply = self._call(ObserveJob(scene=scene), _START_TIMEOUT_S)
        if not isinstance(reply, ObserveReply):
            raise _as_error(reply)
        return reply.objects, reply.state

    def render(
        self, width: int = 640, height: int = 480
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], CameraInfo]:
        """RGB-D of the current scene from the calibrated camera."""
        reply = self._call(RenderJob(width=width, height=height), _START_TIMEOUT_S)
        if not isinstance(reply, RenderReply):
            raise _as_error(reply)
        rgb = np.frombuffer(reply.rgb, dtype=np.uint8).reshape(height, width, 3)
        depth = np.frombuffer(reply.depth, dtype=np.float32).reshape(height, width)
        return rgb, depth, reply.camera


def _as_error(reply: Reply) -> SandboxError:
    if isinstance(reply, ErrorReply):
        return SandboxError(f"sandbox {reply.kind}: {reply.message}")
    return SandboxError(f"unexpected sandbox reply {type(reply).__name__}")


class SandboxPool:
    """N sandboxes used from N threads (e.g. for re-grounding a task file in parallel).

    Args:
        workers: number of sandbox processes.
        memory_mb: RLIMIT_AS of each.
    """

    def __init__(self, workers: int = 2, *, memory_mb: int = 2048) -> None:
        self.sandboxes = [Sandbox(memory_mb=memory_mb) for _ in range(max(1, workers))]
        self._free: queue.Queue[Sandbox] = queue.Queue()
        for s in self.sandboxes:
            self._free.put(s)

    def start(self) -> None:
        """Start every sandbox, in parallel."""
        threads = [threading.Thread(target=s.start) for s in self.sandboxes]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    @contextmanager
    def acquire(self) -> Iterator[Sandbox]:
        """Borrow a free sandbox for a sequence of jobs."""
        box = self._free.get()
        try:
            yield box
        finally:
            self._free.put(box)

    def execute(self, code: str, **kwargs: object) -> Outcome:
        """`Sandbox.execute` on the next free sandbox."""
        with self.acquire() as box:
            return box.execute(code, **kwargs)  # type: ignore[arg-type]

    def close(self) -> None:
        """Stop every sandbox."""
        for s in self.sandboxes:
            s.close()

    def __enter__(self) -> SandboxPool:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def known_scenes() -> Iterable[str]:
    """Scene names accepted by `Sandbox.execute`."""
    return scene_names()
