"""Frames between a policy process and the robot that serves it (pipes, one frame at a time).

A frame is a 4-byte little-endian length and a msgspec JSON body. The robot side never trusts
what it reads: a frame larger than its cap, a length that does not arrive, or a body that is
not one of the child's message types ends the run as a protocol error. Reading is linear (one
buffer filled in place), so a large frame costs what its size costs and no more.

Robot -> policy: `Start` (once), then one `Ret` or `Raise` per `Call`.
Policy -> robot: `Call` (a `pri` API), `Enter` (a learned API begins; logged only), `Done`.
"""

from __future__ import annotations

import os
import select
import struct
import time
from typing import Any

import msgspec
import numpy as np

__all__ = [
    "MAX_MESSAGE",
    "MAX_PRINTED",
    "Call",
    "Done",
    "Enter",
    "FrameError",
    "FromPolicy",
    "Raise",
    "Ret",
    "Start",
    "ToPolicy",
    "numbers",
    "read_frame",
    "read_frame_before",
    "write_frame",
]

_LEN = struct.Struct("<I")

MAX_PRINTED = 64 * 1024
"""Characters of a program's output a report carries (the program caps it, the robot again)."""

MAX_MESSAGE = 4000
"""Characters of an error message a report or a `Raise` carries."""


def numbers(value: Any) -> Any:
    """msgspec `enc_hook` of both sides: numeric arrays and numpy scalars cross as numbers."""
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        raise TypeError(f"an array of dtype {value.dtype} cannot be passed to the robot")
    raise TypeError(f"a {type(value).__name__} cannot be passed to the robot")


class Start(msgspec.Struct, frozen=True, tag="start"):
    code: str
    apis: list[tuple[str, str]]
    timeout_s: float
    memory_mb: int
    # Test-only: run `code` with the interpreter's full builtins (imports, ctypes) and no
    # language layer, to test the OS layer as if the attacker already ran native code. Only
    # `Sandbox.run_native_for_tests` sets it; no bus message can.
    unrestricted: bool = False


class Ret(msgspec.Struct, frozen=True, tag="ret"):
    value: Any = None


class Raise(msgspec.Struct, frozen=True, tag="raise"):
    kind: str
    message: str


class Call(msgspec.Struct, frozen=True, tag="call"):
    api: str
    args: list[Any]
    kwargs: dict[str, Any]


class Enter(msgspec.Struct, frozen=True, tag="enter"):
    api: str
    args: list[Any]
    kwargs: dict[str, Any]


class Done(msgspec.Struct, frozen=True, tag="done"):
    ok: bool
    error_kind: str = ""
    error_message: str = ""
    error_line: int | None = None
    printed: str = ""


ToPolicy = Start | Ret | Raise
FromPolicy = Call | Enter | Done


class FrameError(Exception):
    """The peer broke the framing: closed early, sent too much, or sent nonsense."""


def write_frame(fd: int, body: bytes, deadline: float | None = None) -> None:
    """Write one frame; with a deadline the fd must be non-blocking (a peer that never reads
    cannot stall the writer past it)."""
    data = memoryview(_LEN.pack(len(body)) + body)
    while data:
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            if deadline is None:
                raise
            left = deadline - time.monotonic()
            if left <= 0:
                raise FrameError("the peer does not read its pipe") from None
            select.select([], [fd], [], left)
            continue
        data = data[n:]


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                raise TimeoutError
        k = os.readv(fd, [view[got:]])
        if k == 0:
            raise FrameError(f"the peer closed its pipe after {got} of {n} bytes")
        got += k
    return bytes(buf)


def read_frame(fd: int, max_size: int) -> bytes:
    """Read one frame (blocking)."""
    (size,) = _LEN.unpack(_read_exact(fd, 4, None))
    if size > max_size:
        raise FrameError(f"frame of {size} bytes, more than the {max_size} allowed")
    return _read_exact(fd, size, None)


def read_frame_before(fd: int, max_size: int, deadline: float) -> bytes:
    """Read one frame by a deadline (`TimeoutError` when it passes)."""
    (size,) = _LEN.unpack(_read_exact(fd, 4, deadline))
    if size > max_size:
        raise FrameError(f"frame of {size} bytes, more than the {max_size} allowed")
    return _read_exact(fd, size, deadline)
