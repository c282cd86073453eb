"""A tiny stand-in solver and sim, served with a real Node (for the --rerun tests).

    python recorder_standin.py --port P --role solver|sim

The solver answers every SolveRequest with the code for attempt 2 of the recorded episode
(so attempt 1 differs and attempt 2 is the same) and honours a RoleConfig swap by tagging
its replies with the new model name and acknowledging. The sim reports ok for code without
`boom`.
"""

from __future__ import annotations

import argparse
import sys
import threading

from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import (
    ExecuteRequest,
    ExecuteResult,
    Message,
    ModelConfig,
    RoleConfig,
    RoleConfigAck,
    SolveResult,
    topics,
)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--role", required=True)
    p.add_argument("--ns", required=True)
    a = p.parse_args()
    bus = BusConfig(listen=["tcp/127.0.0.1:0"], connect=[f"tcp/127.0.0.1:{a.port}"])
    node = Node(
        NodeConfig(role=a.role, ns=a.ns, instance=f"{a.role}-standin", bus=bus, heartbeat_s=0)
    )
    model = [ModelConfig()]
    lock = threading.Lock()

    def on_control(msg: Message) -> None:
        if isinstance(msg, RoleConfig):
            with lock:
                prev, model[0] = model[0], msg.model
            node.publish(
                topics.control_ack(a.ns, a.role, node.instance),
                RoleConfigAck(
                    header=node.header(parent=msg),
                    role=a.role,
                    instance=node.instance,
                    previous=prev,
                    current=msg.model,
                ),
            )

    def handle(req: Message) -> Message:
        if isinstance(req, ExecuteRequest):
            ok = "boom" not in req.code
            return ExecuteResult(
                header=node.header(parent=req),
                ok=ok,
                error_kind="" if ok else "NameError",
                error_message="" if ok else "boom",
            )
        with lock:
            m = model[0].model
        return SolveResult(
            header=node.header(parent=req),
            code="pick('red_block')",
            model="" if m == "rules-v1" else m,
        )

    node.subscribe(topics.control(a.ns, a.role), on_control)
    node.serve(handle)
    print("ready", flush=True)
    sys.stdin.readline()
    node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
