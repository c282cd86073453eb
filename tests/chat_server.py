"""A real OpenAI-compatible chat-completions server on loopback, scripted for tests.

Each model name answers with a fenced policy that names the model, so a test can tell which
model answered each request. A model named in `held` is gated: its requests are received (and
counted) at once but not answered until the test calls `release(model)`, so a test holds
requests in flight for exactly as long as it needs, whatever the machine's speed.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

HOLD_LIMIT_S = 120.0
"""A held request is answered after this long even if never released (a failed test must not
leave a server thread behind forever)."""


class ChatServer:
    def __init__(self, held: Iterable[str] = ()) -> None:
        self.gates = {model: threading.Event() for model in held}
        self.received: list[str] = []
        self.authorization: list[str] = []  # the Authorization header of each request
        self.cond = threading.Condition()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:  # keep test output clean
                pass

            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                model = body["model"]
                with server.cond:
                    server.received.append(model)
                    server.authorization.append(self.headers.get("Authorization", ""))
                    server.cond.notify_all()
                gate = server.gates.get(model)
                if gate is not None:
                    gate.wait(HOLD_LIMIT_S)
                text = f"Answering as {model}.\n```python\npri.say('answered by {model}')\n```"
                out = json.dumps(
                    {
                        "id": "cmpl-1",
                        "object": "chat.completion",
                        "created": int(time.time()),
                        "model": model,
                        "choices": [
                            {
                                "index": 0,
                                "finish_reason": "stop",
                                "message": {"role": "assistant", "content": text},
                            }
                        ],
                        "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15},
                    }
                ).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(out)))
                self.end_headers()
                self.wfile.write(out)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self._thread.start()

    def wait_received(self, n: int, timeout: float = 30.0) -> bool:
        """Wait (bounded) until `n` requests in all have arrived, held or not."""
        with self.cond:
            return self.cond.wait_for(lambda: len(self.received) >= n, timeout)

    def release(self, model: str) -> None:
        """Answer the held requests of `model`, and every later one at once."""
        self.gates[model].set()

    def close(self) -> None:
        for gate in self.gates.values():
            gate.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(5)
