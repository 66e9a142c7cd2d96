"""A small JSON-over-HTTP API for the operator, on loopback by default.

GET  /                        → the operator's page: live view, drag a circle to lock
GET  /frame.jpg               → the newest frame with the target drawn on it
GET  /status                  → the loop's latest status snapshot
POST /lock    {"x_px", "y_px", "radius_px"} → lock that circle on the next frame
POST /release                 → stop servoing, hold the motors
POST /estop                   → disable the drives now; nothing moves until /estop/clear
POST /estop/clear
POST /stop                    → end the service cleanly

Bad requests get 400 and a one-line reason; the loop never sees them.
"""

from __future__ import annotations

import json
import math
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from endolock.operator import ClearEStop, EStop, Lock, OperatorMailbox, Release


class _Handler(BaseHTTPRequestHandler):
    mailbox: OperatorMailbox

    def log_message(self, *args) -> None:  # the service logs its own events
        pass

    def _reply(self, code: int, body: dict) -> None:
        data = json.dumps(body).encode()
        self.send_response(code)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def _send(self, code: int, content_type: str, data: bytes) -> None:
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self) -> None:
        if self.path == "/status":
            self._reply(200, self.mailbox.status)
        elif self.path in ("/", "/index.html"):
            from endolock.ui import PAGE

            self._send(200, "text/html; charset=utf-8", PAGE.encode())
        elif self.path.startswith("/frame.jpg"):
            from endolock.ui import render_view

            view = self.mailbox.view
            if view is None:
                self._reply(503, {"error": "no frame yet"})
            else:
                self._send(200, "image/jpeg", render_view(*view))
        else:
            self._reply(404, {"error": f"no such endpoint: GET {self.path}"})

    def do_POST(self) -> None:
        try:
            length = int(self.headers.get("Content-Length") or 0)
            if length > 65536:
                raise ValueError("request body too large")
            raw = self.rfile.read(length) if length else b"{}"
            body = json.loads(raw or b"{}")
            if not isinstance(body, dict):
                raise ValueError("expected a JSON object")
            command = self._command(body)
        except (ValueError, json.JSONDecodeError) as exc:
            self._reply(400, {"error": str(exc).splitlines()[0]})
            return
        if command is None:
            self._reply(404, {"error": f"no such endpoint: POST {self.path}"})
            return
        if command == "stop":
            self.mailbox.stop.set()
        else:
            self.mailbox.send(command)
        self._reply(202, {"accepted": self.path})

    def _command(self, body: dict):
        if self.path == "/lock":
            values = []
            for key in ("x_px", "y_px", "radius_px"):
                v = body.get(key)
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"{key}: expected a number, got {v!r}")
                values.append(float(v))
            if values[2] <= 0:
                raise ValueError(f"radius_px = {values[2]}: expected a positive number")
            return Lock(*values)
        return {"/release": Release(), "/estop": EStop(), "/estop/clear": ClearEStop(), "/stop": "stop"}.get(self.path)


class OperatorAPI:
    def __init__(self, mailbox: OperatorMailbox, host: str = "127.0.0.1", port: int = 0) -> None:
        handler = type("Handler", (_Handler,), {"mailbox": mailbox})
        self.server = ThreadingHTTPServer((host, port), handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, name="operator-api", daemon=True)

    @property
    def address(self) -> tuple[str, int]:
        return self.server.server_address[:2]

    def start(self) -> OperatorAPI:
        self.thread.start()
        return self

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=2)
