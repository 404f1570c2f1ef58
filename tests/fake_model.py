"""A scripted model server on loopback that speaks the OpenAI Chat Completions and Anthropic Messages wire formats.

Each request takes the next step of the script: a reply (text and tool calls), an error status, or a function of
the request body that returns one (for replies that quote what the tools said). The real SDKs
talk to it by base URL, so their retries, parsing and errors are the ones a user meets.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from collections.abc import Callable
from typing import Any

USAGE_IN, USAGE_OUT = 100, 50


@dataclass
class Call:
    """A tool call in a scripted reply; `raw` sends the OpenAI arguments verbatim (for malformed JSON)."""

    name: str
    arguments: dict = field(default_factory=dict)
    raw: str | None = None


@dataclass
class Step:
    text: str = ""
    calls: list[Call] = field(default_factory=list)
    status: int | None = None  # an error status instead of a reply


def reply(*calls: Call, text: str = "") -> Step:
    return Step(text=text, calls=list(calls))


def error(status: int) -> Step:
    return Step(status=status)


class FakeModel:
    def __init__(self, script: list[Step | Callable[[dict], Step]]) -> None:
        self.script = list(script)
        self.requests: list[dict] = []
        self.lock = threading.Lock()
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers["content-length"])))
                with fake.lock:
                    fake.requests.append({"path": self.path, "body": body, "headers": dict(self.headers)})
                    step = fake.script.pop(0) if fake.script else None
                if callable(step):
                    step = step(body)
                if step is None or step.status is not None:
                    status = 500 if step is None else step.status
                    payload = {"error": {"type": "scripted_error", "message": "script exhausted" if step is None
                                         else f"scripted status {status}"}}
                    self._send(status, payload, {"retry-after-ms": "5", **({"x-should-retry": "false"} if step is None else {})})
                    return
                n = len(fake.requests)
                if self.path.endswith("/messages"):
                    content = ([{"type": "text", "text": step.text}] if step.text else []) + [
                        {"type": "tool_use", "id": f"toolu_{n}_{i}", "name": c.name, "input": c.arguments}
                        for i, c in enumerate(step.calls)]
                    payload = {"id": f"msg_{n}", "type": "message", "role": "assistant", "model": body["model"],
                               "content": content, "stop_reason": "tool_use" if step.calls else "end_turn",
                               "stop_sequence": None, "usage": {"input_tokens": USAGE_IN, "output_tokens": USAGE_OUT}}
                else:
                    message: dict[str, Any] = {"role": "assistant", "content": step.text or None}
                    if step.calls:
                        message["tool_calls"] = [{"id": f"call_{n}_{i}", "type": "function", "function": {
                            "name": c.name, "arguments": c.raw if c.raw is not None else json.dumps(c.arguments)}}
                            for i, c in enumerate(step.calls)]
                    payload = {"id": f"chatcmpl-{n}", "object": "chat.completion", "created": 0, "model": body["model"],
                               "choices": [{"index": 0, "message": message,
                                            "finish_reason": "tool_calls" if step.calls else "stop"}],
                               "usage": {"prompt_tokens": USAGE_IN, "completion_tokens": USAGE_OUT,
                                         "total_tokens": USAGE_IN + USAGE_OUT}}
                self._send(200, payload, {})

            def _send(self, status: int, payload: dict, headers: dict) -> None:
                data = json.dumps(payload).encode()
                self.send_response(status)
                self.send_header("content-type", "application/json")
                self.send_header("content-length", str(len(data)))
                for k, v in headers.items():
                    self.send_header(k, v)
                self.end_headers()
                try:
                    self.wfile.write(data)
                except BrokenPipeError:
                    pass  # the client was killed while this reply was held back

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}"

    def __enter__(self) -> FakeModel:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()
