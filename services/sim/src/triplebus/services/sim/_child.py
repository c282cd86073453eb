"""The sim worker process: owns the pybullet worlds and serves the robot API to policy processes.

Started by `Sandbox` as `python -I -m triplebus.services.sim._child <memory_mb> <unsafe>` with
an empty environment and cwd "/". It reads one JSON job per line on stdin and writes one JSON
reply per line on the original stdout; fd 1 itself is pointed at /dev/null first because
pybullet prints to C stdout.

The worker is trusted and never runs model-written code. For each program it asks its zygote
(`triplebus.policy._zygote`, started in an isolated sandbox by `_isolation.zygote_command`)
for a fresh policy process, hands it the program over a pipe, answers each `pri` call on its
`RobotAPI`, and decides the outcome itself: the final state and the API call log are read from
its own world, and a process that overruns, breaks the protocol or dies is killed and reported
as such. If the sandbox cannot be established, every program is refused with the reason.
"""

from __future__ import annotations

import os
import sys

# Before numpy loads: one BLAS thread (threads cost address space and would share 2 cores).
os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["OMP_NUM_THREADS"] = "1"

import contextlib
import json
import resource
import signal
import socket
import subprocess
import threading
import time
from typing import Any

import msgspec
from triplebus.policy.api import BUILTIN_API_NAMES
from triplebus.policy.wire import (
    MAX_MESSAGE,
    MAX_PRINTED,
    Call,
    Done,
    Enter,
    FrameError,
    FromPolicy,
    Raise,
    Ret,
    Start,
    numbers,
    read_frame_before,
    write_frame,
)
from triplebus.services.sim._api import RobotAPI
from triplebus.services.sim._errors import SimError
from triplebus.services.sim._isolation import zygote_command
from triplebus.services.sim._observe import ground_truth_objects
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
from triplebus.services.sim._scene import load_scene
from triplebus.services.sim._world import SimWorld

__all__ = ["PolicyRunner", "main"]

_MAX_FRAME = 1 << 20  # a call's arguments or a Done with 64 KiB of output fit many times over
_REPORT_GRACE_S = 1.0  # time a program has past its budget to report its own timeout
_ZYGOTE_START_S = 30.0
_CONTROL_TIMEOUT_S = 5.0

# What a policy process may say about how its program ended; anything else is a lie or a bug.
_CHILD_KINDS = frozenset(
    {"", "timeout", "cpu_limit", "syntax", "recursion", "memory", "name_error",
     "runtime_error", "api_usage", "unknown_object", "unreachable", "unknown_scene", "sim"}
)  # fmt: skip


class _Refused(Exception):
    """The sandbox cannot run programs; the message says why."""


class PolicyRunner:
    """The worker's zygote, and the policy process of the program being run.

    Args:
        memory_mb: RLIMIT_AS of each policy process.
        unsafe: run the zygote without namespaces, view or user change (development only).
        seccomp: load the seccomp filter in each policy process (only tests turn it off).
    """

    def __init__(self, memory_mb: int, unsafe: bool, *, seccomp: bool = True) -> None:
        self.memory_mb = memory_mb
        self.unsafe = unsafe
        self.seccomp = seccomp
        self.isolation = ""
        self.refusal = ""
        self._proc: subprocess.Popen[bytes] | None = None
        self._ctrl: socket.socket | None = None
        self._stderr = b""
        self._drainer: threading.Thread | None = None
        self._encode = msgspec.json.Encoder(enc_hook=numbers).encode
        self._decode = msgspec.json.Decoder(FromPolicy).decode

    # --- the zygote ------------------------------------------------------------------------

    def start(self) -> None:
        """Start the zygote if it is not running; on failure `refusal` says why."""
        if self._proc is not None and self._proc.poll() is None:
            return
        self.stop()
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            cmd = zygote_command(theirs.fileno(), unsafe=self.unsafe, seccomp=self.seccomp)
        except (FileNotFoundError, OSError) as exc:
            ours.close()
            theirs.close()
            self.refusal = f"the sandbox cannot be built here: {exc}"
            return
        self.isolation = cmd.isolation
        try:
            proc = self._popen(cmd.argv, theirs.fileno())
        except OSError as exc:
            ours.close()
            theirs.close()
            self.refusal = f"the sandbox could not be started: {exc}"
            return
        theirs.close()
        assert proc.stderr is not None
        self._drainer = threading.Thread(target=self._drain, args=(proc.stderr,), daemon=True)
        self._drainer.start()
        ours.settimeout(_ZYGOTE_START_S)
        try:
            ready = json.loads(ours.recv(4096) or b"{}")
        except (OSError, ValueError):
            ready = {}
        if not ready.get("ready"):
            self._reap(proc)
            ours.close()
            why = self._stderr.decode(errors="replace").strip().splitlines()[-3:]
            self.refusal = (
                "the sandbox for policy processes did not start "
                f"(exit status {proc.returncode}): {' / '.join(why) or 'no output'}. "
                "It needs util-linux (unshare, mount, setpriv), libseccomp, and the right to "
                "create namespaces (root, or unprivileged user namespaces)"
            )
            return
        ours.settimeout(_CONTROL_TIMEOUT_S)
        self._proc, self._ctrl, self.refusal = proc, ours, ""

    @staticmethod
    def _popen(argv: list[str], ctrl_fd: int) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            argv,
            pass_fds=(ctrl_fd,),
            # The same string hashes on every worker, so a program iterating a set of names
            # does so in the same order wherever it runs (final states are reproducible).
            env={"PYTHONHASHSEED": "0"},
            cwd="/",
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )

    def _drain(self, stream: Any) -> None:
        for chunk in iter(lambda: stream.read1(4096), b""):
            self._stderr = (self._stderr + chunk)[-8192:]

    def _reap(self, proc: subprocess.Popen[bytes]) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        if self._drainer is not None:
            self._drainer.join(timeout=5.0)  # it ends at EOF, which the kill brings
            self._drainer = None
        if proc.stderr is not None:
            proc.stderr.close()

    def stop(self) -> None:
        """Stop the zygote (and any policy process: they share its PID namespace)."""
        proc, self._proc = self._proc, None
        if self._ctrl is not None:
            self._ctrl.close()
            self._ctrl = None
        if proc is not None:
            self._reap(proc)

    def _control(self, op: str, fds: list[int] | None = None, **args: Any) -> dict[str, Any]:
        assert self._ctrl is not None
        body = json.dumps({"op": op, **args}).encode()
        if fds:
            socket.send_fds(self._ctrl, [body], fds)
        else:
            self._ctrl.send(body)
        reply = self._ctrl.recv(4096)
        if not reply:
            raise OSError("the zygote closed its control socket")
        return json.loads(reply)  # type: ignore[no-any-return]

    # --- one program -------------------------------------------------------------------------

    def run(self, start: Start, api: RobotAPI | None) -> ExecReply:
        """Run one program in a fresh policy process, serving its calls on `api`."""
        self.start()
        if self.refusal:
            raise _Refused(self.refusal)
        t0 = time.perf_counter()
        p2c_r, p2c_w = os.pipe()
        c2p_r, c2p_w = os.pipe()
        try:
            try:
                spawned = self._control("spawn", [p2c_r, c2p_w])
            finally:
                os.close(p2c_r)
                os.close(c2p_w)
            if "pid" not in spawned:  # out of step with the worker: only a new zygote helps
                raise OSError(f"the zygote did not spawn a policy process: {spawned}")
            os.set_blocking(p2c_w, False)
            deadline = time.monotonic() + max(1.0, start.timeout_s) + _REPORT_GRACE_S
            try:
                done, worker_kind, worker_message = self._serve(start, api, p2c_w, c2p_r, deadline)
            except Exception as exc:  # e.g. MemoryError decoding a frame: still reap below
                done, worker_kind = None, "protocol"
                worker_message = f"the policy process's frames could not be read: {exc!r}"
            # A process that closed its pipe is dying: let its own exit status tell how.
            closed = done is None and not worker_kind
            reaped = self._control("reap", grace=0.5 if closed else 0.0)
            status, killed = reaped.get("status"), bool(reaped.get("killed"))
        except OSError as exc:
            # The zygote is gone or stuck: restart it for the next program.
            self.stop()
            return ExecReply(
                ok=False,
                error_kind="sandbox",
                error_message=f"the policy sandbox failed: {exc}",
                wall_time_s=time.perf_counter() - t0,
                isolation=self.isolation,
            )
        finally:
            os.close(p2c_w)
            os.close(c2p_r)
        kind, message, line, printed = worker_kind, worker_message, None, ""
        if done is not None:
            printed = done.printed[:MAX_PRINTED]
            if not worker_kind:
                kind, message, line = done.error_kind, done.error_message, done.error_line
                if kind not in _CHILD_KINDS:
                    kind, message = "protocol", f"the policy process reported {kind[:40]!r}"
        elif not worker_kind and killed:
            # Alive but silent when the worker was done with it: it stopped reading or
            # talking on its pipe.
            kind, message = "protocol", "the policy process stopped answering on its pipe"
        elif not worker_kind:
            kind, message = _death(status)
        return ExecReply(
            ok=not kind,
            error_kind=kind,
            error_message=message[:MAX_MESSAGE],
            error_line=line,
            api_calls=api.calls if api is not None else [],
            said=api.said if api is not None else [],
            printed=printed,
            wall_time_s=time.perf_counter() - t0,
            isolation=self.isolation,
            exit_status=status if isinstance(status, int) else None,
        )

    def _serve(
        self, start: Start, api: RobotAPI | None, wfd: int, rfd: int, deadline: float
    ) -> tuple[Done | None, str, str]:
        """Answer the program's calls until it is done; (its Done, worker's kind, message)."""
        learned = {name for name, _ in start.apis}
        listening = True  # until the program closes its read end (it may still report)
        try:
            write_frame(wfd, self._encode(start), deadline)
            while True:
                msg = self._decode(read_frame_before(rfd, _MAX_FRAME, deadline))
                match msg:
                    case Done():
                        return msg, "", ""
                    case Call(api=name, args=args, kwargs=kwargs) if listening:
                        try:
                            write_frame(wfd, self._answer(api, name, args, kwargs), deadline)
                        except BrokenPipeError:
                            # It stopped listening (its time ran out during the call, say);
                            # its Done may still be on the way.
                            listening = False
                    case Enter(api=name, args=args, kwargs=kwargs):
                        # Only this job's learned APIs are logged this way; the built-in
                        # calls in the log are the ones the worker itself answered.
                        if api is not None and name in learned:
                            api.log_call(name, args, kwargs)
        except TimeoutError:
            budget = max(1.0, start.timeout_s)
            return None, "timeout", f"policy code ran longer than {budget:.3g} s (wall time)"
        except BrokenPipeError:
            return None, "", ""  # it closed its end: its exit status says how it ended
        except FrameError as exc:
            if "closed" in str(exc):
                return None, "", ""  # it died: the exit status says how
            return None, "protocol", f"the policy process broke the protocol: {exc}"
        except (msgspec.DecodeError, RecursionError) as exc:  # nested past msgspec's depth
            return None, "protocol", f"the policy process sent an invalid frame: {exc}"

    def _answer(
        self, api: RobotAPI | None, name: str, args: list[Any], kw: dict[str, Any]
    ) -> bytes:
        if api is None or name not in BUILTIN_API_NAMES:
            return self._raise("api_usage", f"unknown robot API pri.{name[:80]}")
        try:
            return self._encode(Ret(value=getattr(api, name)(*args, **kw)))
        except SimError as exc:
            return self._raise(exc.kind, str(exc))
        except MemoryError:
            return self._raise("memory", "the robot ran out of memory")
        except Exception as exc:  # arguments JSON carries but the API cannot use
            # (an int too big for a float, lists nested too deep): the caller's mistake, and
            # the worker must outlive it.
            return self._raise("api_usage", f"pri.{name}: {type(exc).__name__}: {exc}")

    def _raise(self, kind: str, message: str) -> bytes:
        # Bounded, so that the reply always fits the policy process's reply cap.
        return self._encode(Raise(kind=kind, message=message[:MAX_MESSAGE]))


def _death(status: Any) -> tuple[str, str]:
    # Only called when the process ended without a Done: its exit status is the only witness.
    if status in (-signal.SIGXCPU, -signal.SIGKILL):
        return "cpu_limit", "the policy process hit its CPU limit"
    if isinstance(status, int) and status < 0:
        name = signal.Signals(-status).name if -status in signal.valid_signals() else status
        return "crash", f"the policy process was killed by {name}"
    return "crash", f"the policy process died (exit status {status}) without reporting"


class _Worker:
    def __init__(self, memory_mb: int, unsafe: bool) -> None:
        self.worlds: dict[str, SimWorld] = {}
        self.current: SimWorld | None = None
        self.policies = PolicyRunner(memory_mb, unsafe)

    def world(self, scene: str) -> SimWorld:
        if scene not in self.worlds:
            self.worlds[scene] = SimWorld(load_scene(scene))
            self.worlds[scene].reset()
        return self.worlds[scene]

    def handle(self, job: Job) -> Reply:
        try:
            match job:
                case ExecJob():
                    return self.execute(job)
                case NativeJob(code=code, timeout_s=timeout_s):
                    start = Start(
                        code=code,
                        apis=[],
                        timeout_s=timeout_s,
                        memory_mb=self.policies.memory_mb,
                        unrestricted=True,
                    )
                    return self.policies.run(start, None)
                case ResetJob(scene=scene, layout_seed=seed):
                    fresh = self.world(scene)
                    fresh.reset(seed)
                    self.current = fresh
                    return StateReply(scene=scene, state=fresh.world_state())
                case ObserveJob(scene=scene):
                    w: SimWorld | None = self.current
                    if w is not None and w.spec.name != scene:
                        w = None
                    if w is None:
                        w = self.world(scene)
                        w.reset()
                        self.current = w
                    return ObserveReply(
                        scene=scene, objects=ground_truth_objects(w), state=w.world_state()
                    )
                case RenderJob(width=width, height=height):
                    w = self.current or self.world("observable")
                    rgb, depth, cam = w.render_rgbd(width, height)
                    return RenderReply(rgb=rgb.tobytes(), depth=depth.tobytes(), camera=cam)
        except _Refused as exc:
            return ErrorReply(kind="isolation_unavailable", message=str(exc))
        except SimError as exc:
            return ErrorReply(kind=exc.kind, message=str(exc))
        except MemoryError:
            return ErrorReply(kind="memory", message="out of memory in the sim worker")
        return ErrorReply(kind="protocol", message=f"unknown job {type(job).__name__}")

    def execute(self, job: ExecJob) -> ExecReply:
        world = self.world(job.scene)
        if job.reset or self.current is not world:
            world.reset(job.layout_seed)
        self.current = world
        steps0 = world.steps
        api = RobotAPI(world)
        start = Start(
            code=job.code, apis=job.apis, timeout_s=job.timeout_s, memory_mb=self.policies.memory_mb
        )
        reply = self.policies.run(start, api)
        try:
            state = world.world_state()
        except MemoryError:
            state = None
        return msgspec.structs.replace(
            reply, final_state=state, sim_time_s=(world.steps - steps0) / 240.0
        )


def _limit(memory_mb: int) -> None:
    # The worker runs no untrusted code; these keep a runaway simulation from taking the host.
    resource.setrlimit(resource.RLIMIT_AS, (memory_mb << 20, memory_mb << 20))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def main() -> None:
    """Entry point of the sim worker process."""
    memory_mb = int(sys.argv[1]) if len(sys.argv) > 1 else 2048
    unsafe = len(sys.argv) > 2 and sys.argv[2] == "unsafe"
    out = os.fdopen(os.dup(1), "wb", buffering=0)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        worker = _Worker(memory_mb, unsafe)
        worker.world("observable")  # warm up: the first job should not pay for a scene
        worker.policies.start()
        _limit(memory_mb)
    except Exception as exc:
        # stderr is /dev/null (pybullet's chatter): the ready line is where the reason goes
        out.write(json.dumps({"ready": False, "error": f"{type(exc).__name__}: {exc}"}).encode())
        raise
    encoder = msgspec.json.Encoder()
    decoder = msgspec.json.Decoder(Job)
    ready = {"ready": True, "isolation": worker.policies.isolation}
    ready["refusal"] = worker.policies.refusal
    out.write(json.dumps(ready).encode() + b"\n")
    for raw in sys.stdin.buffer:
        try:
            job = decoder.decode(raw)
        except msgspec.DecodeError as exc:
            reply: Reply = ErrorReply(kind="protocol", message=str(exc))
        else:
            try:
                reply = worker.handle(job)
            except Exception as exc:  # a bug here must cost one job, not the worker's worlds
                reply = ErrorReply(kind="sim", message=f"{type(exc).__name__}: {exc}"[:4000])
        try:
            data = encoder.encode(reply)
        except MemoryError:
            data = encoder.encode(ErrorReply(kind="memory", message="reply too large"))
        out.write(data + b"\n")
    worker.policies.stop()


if __name__ == "__main__":
    main()
