"""A small triplebus node run as a separate process by the cross-process tests.

    python peer_proc.py serve ROLE INSTANCE BUS_JSON     answer ExecuteRequests
    python peer_proc.py listen ROLE INSTANCE BUS_JSON    print every Status on the namespace
    python peer_proc.py ask ROLE INSTANCE BUS_JSON       ask one sim for an ExecuteResult, print it

It prints READY once it is on the bus, then one JSON line per event, and exits on stdin EOF
or SIGTERM.
"""

from __future__ import annotations

import json
import sys
import threading

import msgspec
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import ExecuteRequest, ExecuteResult, Message, Status, topics


def main() -> None:
    mode, role, instance, bus_json = sys.argv[1:5]
    bus = msgspec.json.decode(bus_json, type=BusConfig)
    node = Node(NodeConfig(role=role, instance=instance, ns="t", bus=bus, heartbeat_s=0.2))

    def out(obj: object) -> None:
        print(json.dumps(obj), flush=True)

    if mode == "serve":

        def handle(req: Message) -> Message:
            assert isinstance(req, ExecuteRequest)
            out({"handled": req.header.msg_id})
            return ExecuteResult(header=node.header(parent=req), ok=True, worker=instance)

        node.serve(handle, concurrency=2)
    elif mode == "listen":
        node.subscribe(
            topics.Topic("triplebus/t/status/**", Status),
            lambda s: out({"status": s.instance, "seq": s.header.seq}),
        )
        node.announce()
    elif mode == "ask":
        node.announce()
        node.wait_for_peers("sim", 1, 20)
        rep = node.request("sim", ExecuteRequest(header=node.header(), code="x = 1"), timeout=10)
        assert isinstance(rep, ExecuteResult)
        out({"reply_from": rep.worker, "ok": rep.ok})
        node.close()
        return
    print("READY", flush=True)
    # stdin EOF = stop (the test closes our stdin); a thread so SIGTERM also works.
    threading.Thread(target=lambda: (sys.stdin.read(), node.stop()), daemon=True).start()
    node.run_forever(poll=0.1)


if __name__ == "__main__":
    main()
