"""Check that a file is a complete GGUF model before an engine is started on it.

Reads the header, the metadata and the tensor table (no tensor data), and checks that the
last tensor's data ends within the file, so a truncated copy is refused with a reason
instead of crashing the engine half-way through loading.
"""

from __future__ import annotations

import importlib.util
import os
import struct
from pathlib import Path
from typing import IO, Any

import msgspec
from triplebus.services.llm._errors import ModelFileInvalid, ModelFileMissing

__all__ = ["GGUFInfo", "read_gguf", "resolve_model_file"]

MAGIC = b"GGUF"
PACKAGE_PREFIX = "pkg:"

# ggml type id -> (elements per block, bytes per block); ids from ggml.h.
_BLOCKS: dict[int, tuple[int, int]] = {
    0: (1, 4), 1: (1, 2), 2: (32, 18), 3: (32, 20), 6: (32, 22), 7: (32, 24), 8: (32, 34),
    9: (32, 36), 10: (256, 84), 11: (256, 110), 12: (256, 144), 13: (256, 176),
    14: (256, 210), 15: (256, 292), 16: (256, 66), 17: (256, 74), 18: (256, 98),
    19: (256, 50), 20: (32, 18), 21: (256, 110), 22: (256, 82), 23: (256, 136), 24: (1, 1),
    25: (1, 2), 26: (1, 4), 27: (1, 8), 28: (1, 8), 29: (256, 56), 30: (1, 2),
    34: (256, 54), 35: (256, 66),
}  # fmt: skip

# GGUF metadata value types -> struct format of a scalar (8 = string, 9 = array).
_SCALARS = {0: "<B", 1: "<b", 2: "<H", 3: "<h", 4: "<I", 5: "<i", 6: "<f", 7: "<?", 10: "<Q",
            11: "<q", 12: "<d"}  # fmt: skip


class GGUFInfo(msgspec.Struct, frozen=True, kw_only=True):
    """What the header of a GGUF file says."""

    path: str
    size_bytes: int
    version: int
    tensors: int
    architecture: str = ""
    name: str = ""
    context_length: int = 0
    file_type: int = -1


def resolve_model_file(spec: str) -> Path:
    """The path a `model_file` setting names: a file, or `pkg:<module>/<resource>`.

    Raises:
        ModelFileMissing: the setting is empty, or names nothing that exists.
    """
    if not spec:
        raise ModelFileMissing(spec, "no model file configured (`model_file` is empty)")
    if spec.startswith(PACKAGE_PREFIX):
        module, _, resource = spec[len(PACKAGE_PREFIX) :].partition("/")
        if not module or not resource:
            raise ModelFileMissing(spec, "a packaged model is named 'pkg:<module>/<file>'")
        try:
            found = importlib.util.find_spec(module)
        except (ImportError, ValueError):
            found = None
        if found is None or not found.submodule_search_locations:
            raise ModelFileMissing(spec, f"no installed package provides the module {module!r}")
        path = Path(next(iter(found.submodule_search_locations))) / resource
    else:
        path = Path(spec).expanduser()
    if not path.is_file():
        raise ModelFileMissing(spec, f"{path} does not exist or is not a file")
    return path


class _Reader:
    def __init__(self, f: IO[bytes], path: str, size: int) -> None:
        self.f, self.path, self.size = f, path, size

    def take(self, n: int) -> bytes:
        b = self.f.read(n)
        if len(b) != n:
            raise ModelFileInvalid(
                self.path, f"truncated: the header ends at byte {self.f.tell()} of {self.size}"
            )
        return b

    def unpack(self, fmt: str) -> Any:
        return struct.unpack(fmt, self.take(struct.calcsize(fmt)))[0]

    def string(self) -> str:
        n = self.unpack("<Q")
        if n > self.size:
            raise ModelFileInvalid(self.path, f"corrupt header: a string of {n} bytes")
        return self.take(n).decode("utf-8", errors="replace")

    def value(self, vtype: int) -> Any:
        if vtype in _SCALARS:
            return self.unpack(_SCALARS[vtype])
        if vtype == 8:
            return self.string()
        if vtype == 9:
            item, count = self.unpack("<I"), self.unpack("<Q")
            if count > self.size:
                raise ModelFileInvalid(self.path, f"corrupt header: an array of {count} items")
            if item in _SCALARS:  # skip without decoding (token scores: 100 k floats)
                self.take(count * struct.calcsize(_SCALARS[item]))
            else:
                for _ in range(count):
                    self.value(item)
            return None
        raise ModelFileInvalid(self.path, f"corrupt header: unknown value type {vtype}")


def read_gguf(path: Path) -> GGUFInfo:
    """Read and check a GGUF file's header, metadata and tensor table.

    Raises:
        ModelFileMissing: the file does not exist.
        ModelFileInvalid: not a GGUF file (magic bytes), an unknown version, a corrupt
            header, or tensor data that would end beyond the end of the file (truncated).
    """
    p = str(path)
    try:
        size = os.path.getsize(path)
        f = path.open("rb")
    except FileNotFoundError as exc:
        raise ModelFileMissing(p, "the file does not exist") from exc
    except OSError as exc:
        raise ModelFileInvalid(p, f"cannot be read ({exc})") from exc
    with f:
        r = _Reader(f, p, size)
        magic = f.read(4)
        if magic != MAGIC:
            raise ModelFileInvalid(
                p, f"its first bytes are {magic!r}, not the GGUF magic {MAGIC!r}"
            )
        version = r.unpack("<I")
        if version not in (2, 3):
            raise ModelFileInvalid(p, f"GGUF version {version}; this service reads 2 and 3")
        n_tensors, n_kv = r.unpack("<Q"), r.unpack("<Q")
        meta: dict[str, Any] = {}
        for _ in range(n_kv):
            key = r.string()
            meta[key] = r.value(r.unpack("<I"))
        end = 0
        for _ in range(n_tensors):
            r.string()
            dims = [r.unpack("<Q") for _ in range(r.unpack("<I"))]
            ttype, offset = r.unpack("<I"), r.unpack("<Q")
            elems = 1
            for d in dims:
                elems *= d
            per_block, block_bytes = _BLOCKS.get(ttype, (0, 0))
            nbytes = -(-elems // per_block) * block_bytes if per_block else 0
            end = max(end, offset + nbytes)
        align = int(meta.get("general.alignment") or 32)
        data_start = -(-f.tell() // align) * align
    if data_start + end > size:
        raise ModelFileInvalid(
            p,
            f"truncated: its tensors need {data_start + end} bytes, the file has {size}",
        )
    arch = str(meta.get("general.architecture") or "")
    return GGUFInfo(
        path=p,
        size_bytes=size,
        version=version,
        tensors=n_tensors,
        architecture=arch,
        name=str(meta.get("general.name") or ""),
        context_length=int(meta.get(f"{arch}.context_length") or 0),
        file_type=int(meta.get("general.file_type", -1)),
    )
