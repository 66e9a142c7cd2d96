"""The operator's mailbox: commands from other threads (the HTTP API, a UI) to the loop.

The loop drains it once per cycle, in its read stage, so every object the loop owns stays
single-threaded; the loop publishes a status snapshot after each cycle, which readers take
without locks (one reference swap).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Lock:
    x_px: float
    y_px: float
    radius_px: float


@dataclass(frozen=True)
class Release:
    pass


@dataclass(frozen=True)
class EStop:
    pass


@dataclass(frozen=True)
class ClearEStop:
    pass


Command = Lock | Release | EStop | ClearEStop


class OperatorMailbox:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: list[Command] = []
        self._status: dict[str, Any] = {"state": "starting", "holding": "", "notice": "", "target": None}
        self._view: tuple[Any, Any] | None = None  # (frame, observation) for the live view
        self.stop = threading.Event()

    def send(self, command: Command) -> None:
        with self._lock:
            self._pending.append(command)

    def drain(self) -> list[Command]:
        with self._lock:
            out, self._pending = self._pending, []
        return out

    def publish(self, status: dict[str, Any]) -> None:
        self._status = status

    @property
    def status(self) -> dict[str, Any]:
        return self._status

    def publish_view(self, frame: Any, observation: Any) -> None:
        """The newest frame and what the tracker made of it; encoding is the reader's job,
        so the loop pays one reference swap."""
        if frame is not None:
            self._view = (frame, observation)

    @property
    def view(self) -> tuple[Any, Any] | None:
        return self._view
