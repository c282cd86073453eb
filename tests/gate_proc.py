"""A sim node with a gate, run as a separate process by the cross-process tests.

    python gate_proc.py INSTANCE BUS_JSON MAX_QUEUED_PER_SENDER

It serves ExecuteRequests on one handler thread and answers each with its own code in
`api_calls`. Code "block" prints {"started": msg_id} and waits until a line "open" arrives on
stdin. Every handled request prints {"handled": code, "sender": sender}, in the order run.
It prints READY once on the bus, and exits on stdin EOF or SIGTERM.
"""

from __future__ import annotations

import json
import sys
import threading

import msgspec
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import ExecuteRequest, ExecuteResult, Message


def main() -> None:
    instance, bus_json, per_sender = sys.argv[1:4]
    bus = msgspec.json.decode(bus_json, type=BusConfig)
    node = Node(
        NodeConfig(
            role="sim",
            instance=instance,
            ns="t",
            bus=bus,
            heartbeat_s=0.1,  # the test waits on the heartbeat's in_flight
            max_queued_per_sender=int(per_sender),
        )
    )
    gate = threading.Event()

    def out(obj: object) -> None:
        print(json.dumps(obj), flush=True)

    def handle(req: Message) -> Message:
        assert isinstance(req, ExecuteRequest)
        if req.code == "block":
            out({"started": req.header.msg_id})
            gate.wait(60)
        out({"handled": req.code, "sender": req.header.sender})
        return ExecuteResult(
            header=node.header(parent=req), ok=True, api_calls=[req.code], worker=instance
        )

    node.serve(handle, concurrency=1)
    print("READY", flush=True)

    def control() -> None:
        for line in sys.stdin:
            if line.strip() == "open":
                gate.set()
        gate.set()  # EOF: stop; let a blocked handler finish
        node.stop()

    threading.Thread(target=control, daemon=True).start()
    node.run_forever(poll=0.1)


if __name__ == "__main__":
    main()
