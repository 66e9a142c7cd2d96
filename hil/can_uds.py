"""A CAN bus between processes of this machine only: python-can interface ``uds``.

python-can's ``virtual`` bus lives inside one process; the SIGKILL test needs the service
and the simulated drive in two. ``udp_multicast`` would put frames on the network, so this
is a Unix-domain-socket bus instead: a ``UdsHub`` listens on a socket path (the channel)
and relays every frame to every other connected bus, like the wire of a real CAN bus.
SOCK_SEQPACKET keeps frame boundaries and tells the hub at once when a process dies.

``can.Bus(interface="uds", channel="/tmp/x.sock")`` works once this module is imported
(it registers itself) or through the ``can.interface`` entry point in pyproject.toml.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import struct
import threading
import time

import can
from can import BusABC, Message

_FRAME = struct.Struct("<IBB2x8sd")  # id, flags, dlc, data, timestamp
_EXT, _RTR, _ERR = 1, 2, 4


def encode(msg: Message) -> bytes:
    flags = (_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0) | (_ERR if msg.is_error_frame else 0)
    return _FRAME.pack(msg.arbitration_id, flags, msg.dlc, bytes(msg.data).ljust(8, b"\0"), msg.timestamp or time.time())


def decode(raw: bytes, channel: str) -> Message | None:
    if len(raw) != _FRAME.size:
        return None
    cid, flags, dlc, data, ts = _FRAME.unpack(raw)
    if dlc > 8:
        return None
    return Message(arbitration_id=cid, is_extended_id=bool(flags & _EXT), is_remote_frame=bool(flags & _RTR),
                   is_error_frame=bool(flags & _ERR), dlc=dlc, data=data[:dlc], timestamp=ts, channel=channel)


class UdsBus(BusABC):
    """One node's connection to a ``UdsHub``."""

    def __init__(self, channel: str, receive_own_messages: bool = False, **kwargs) -> None:
        self.channel_info = f"uds {channel}"
        self.channel = channel
        self._own = receive_own_messages
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._sock.connect(channel)
        except OSError as exc:
            self._sock.close()
            raise can.CanInitializationError(f"no CAN hub at {channel}: {exc.strerror}") from None
        self._loopback: list[Message] = []
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: Message, timeout: float | None = None) -> None:
        try:
            self._sock.send(encode(msg))
        except OSError as exc:
            raise can.CanOperationError(f"uds bus {self.channel}: {exc.strerror}") from None
        if self._own:
            self._loopback.append(msg)

    def _recv_internal(self, timeout: float | None):
        if self._loopback:
            return self._loopback.pop(0), False
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None, False
            raw = self._sock.recv(64)
        except (OSError, ValueError) as exc:
            raise can.CanOperationError(f"uds bus {self.channel}: {exc}") from None
        if not raw:
            raise can.CanOperationError(f"uds bus {self.channel}: hub gone")
        return decode(raw, self.channel), False

    def shutdown(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.close()
        super().shutdown()


class UdsHub:
    """The wire: relays every frame from one connected bus to all the others."""

    def __init__(self, path: str) -> None:
        self.path = path
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        self._server = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._server.bind(path)
        self._server.listen(16)
        self._server.setblocking(False)
        self._clients: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="can-uds-hub", daemon=True)
        self.frames = 0
        self.overruns = 0

    def start(self) -> UdsHub:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._server, *self._clients], [], [], 0.05)
            except (OSError, ValueError):
                self._clients = [c for c in self._clients if c.fileno() >= 0]
                continue
            for s in ready:
                if s is self._server:
                    self._accept_all()
                    continue
                try:
                    raw = s.recv(64)
                except OSError:
                    raw = b""
                if not raw:  # that process closed or died
                    self._drop(s)
                    continue
                self.frames += 1
                for c in list(self._clients):
                    if c is not s:
                        try:
                            c.send(raw, socket.MSG_DONTWAIT)
                        except BlockingIOError:
                            self.overruns += 1  # that reader is not keeping up: it loses the frame
                        except OSError:
                            self._drop(c)

    def _accept_all(self) -> None:
        # every node that has connected joins before the next frame is relayed
        while True:
            try:
                conn, _ = self._server.accept()
            except (BlockingIOError, InterruptedError):
                return
            self._clients.append(conn)

    def _drop(self, s: socket.socket) -> None:
        if s in self._clients:
            self._clients.remove(s)
        with contextlib.suppress(OSError):
            s.close()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for c in list(self._clients):
            self._drop(c)
        self._server.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

    def __enter__(self) -> UdsHub:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


# Register with python-can at import (the entry point does the same for a fresh process).
can.interfaces.BACKENDS.setdefault("uds", ("endolock.hil.can_uds", "UdsBus"))
with contextlib.suppress(AttributeError, TypeError):
    can.interfaces.VALID_INTERFACES = frozenset(set(can.interfaces.VALID_INTERFACES) | {"uds"})
