"""The `triplebus-library` process on real Zenoh (loopback, no multicast), hash embedder."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import (
    ApiDef,
    LibraryAppend,
    LibraryUpdate,
    LibraryVersion,
    LibraryVersionRequest,
    RetrieveRequest,
    RetrieveResult,
    topics,
)

NS = "libtest"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def service(tmp_path: Path) -> Iterator[tuple[int, subprocess.Popen[str], Path]]:
    port = _free_port()
    overrides = {
        "embedder": "hash",
        "node.ns": NS,
        "node.instance": "lib-1",
        "node.bus.listen": [f"tcp/127.0.0.1:{port}"],
        "node.bus.connect": [],
    }
    overrides["data_dir"] = str(tmp_path / "data")
    args = [sys.executable, "-c", "import sys; from triplebus.services.library import main; "
            "sys.exit(main(sys.argv[1:]))"]  # fmt: skip
    for k, v in overrides.items():
        args += ["--set", f"{k}={json.dumps(v)}"]
    log = (tmp_path / "library.log").open("w")  # a file, not a pipe: it can never fill up
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=log, text=True)
    try:
        yield port, proc, tmp_path / "library.log"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        log.close()


def test_requests_and_updates_over_zenoh(
    service: tuple[int, subprocess.Popen[str], Path],
) -> None:
    port, proc, log_path = service
    bus = BusConfig(listen=["tcp/127.0.0.1:0"], connect=[f"tcp/127.0.0.1:{port}"])
    with Node(NodeConfig(role="cli", ns=NS, bus=bus, heartbeat_s=0)) as node:
        got: list[Any] = []
        seen = threading.Event()

        def on_update(msg: Any) -> None:
            got.append(msg)
            if isinstance(msg, LibraryUpdate):
                seen.set()

        node.subscribe(topics.library_update(NS), on_update)
        peers = node.wait_for_peers("library", timeout=30.0)
        if not peers and proc.poll() is not None:
            pytest.fail(f"triplebus-library exited {proc.returncode}; see its log in {log_path}")
        assert peers == ["lib-1"]
        ver = node.request("library", LibraryVersionRequest(header=node.header()), timeout=10.0)
        assert isinstance(ver, LibraryVersion) and ver.version == 1 and ver.n_apis == 8
        rep = node.request(
            "library", RetrieveRequest(header=node.header(), queries=["open the gripper"], k=1),
            timeout=10.0,
        )  # fmt: skip
        assert isinstance(rep, RetrieveResult) and rep.demos[0].id == "seed-gripper-open"
        api = ApiDef(
            name="reset_and_open", signature="reset_and_open() -> None", doc="Home, then open.",
            source="def reset_and_open():\n    pri.reset_robot()\n    pri.gripper_ctrl('open')\n",
            builtin=False,
        )  # fmt: skip
        upd = node.request("library", LibraryAppend(header=node.header(), api=api), timeout=10.0)
        assert isinstance(upd, LibraryUpdate) and upd.added == ["api:reset_and_open"]
        assert seen.wait(10.0)
        assert next(m for m in got if isinstance(m, LibraryUpdate)).version == upd.version == 2
