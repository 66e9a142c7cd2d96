"""Per-cycle telemetry to an MCAP file: what the loop saw, decided and sent, and how long
each stage took. JSON-encoded messages (one channel per topic, each with a JSON schema),
readable with the ``mcap`` library, ``mcap cat --json`` or Foxglove.

Chunks are small, so a run that dies loses at most the last few cycles; ``mcap recover``
restores such a file's index.
"""

from __future__ import annotations

import json
from pathlib import Path

from endolock.errors import UserError

TOPICS = {
    "/loop/cycle": {"t_ns": "integer", "cycle": "integer", "holding": "string", "spans_ns": "object"},
    "/vision/target": {"t_capture_ns": "integer", "x_px": "number", "y_px": "number", "radius_px": "number",
                       "status": "string", "n_vectors": "integer"},
    "/drives/state": {"t_ns": "integer", "positions_rad": "array", "velocities_rad_s": "array", "fault": "string"},
    "/drives/setpoints": {"t_ns": "integer", "positions_rad": "array"},
    "/truth/target_px": {"t_ns": "integer", "x_px": "number", "y_px": "number"},
}


class McapRecorder:
    def __init__(self, path: str | Path) -> None:
        from mcap.writer import Writer

        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise UserError(f"--record {self.path}: cannot write: {exc.strerror}") from None
        self._writer = Writer(self._file, chunk_size=64 * 1024)
        self._writer.start(profile="", library="endolock")
        self._channels: dict[str, int] = {}
        for topic, props in TOPICS.items():
            schema = {"type": "object", "properties": {k: {"type": v} for k, v in props.items()}}
            sid = self._writer.register_schema(name=topic.strip("/").replace("/", "."), encoding="jsonschema",
                                               data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._seq = 0
        self._last_obs_t: int | None = None
        self.messages = 0

    def write(self, topic: str, t_ns: int, message: dict) -> None:
        self._seq += 1
        self._writer.add_message(self._channels[topic], log_time=t_ns, publish_time=t_ns,
                                 data=json.dumps(message).encode(), sequence=self._seq)
        self.messages += 1

    def observe(self, loop, system, truth=None):
        """An observer for ``Loop.observers``: records one cycle of a ``LockSystem``."""

        def on_cycle(t_ns: int) -> None:
            spans = {k: v for k, v in loop.spans.last_ns.items()}
            self.write("/loop/cycle", t_ns, {"t_ns": t_ns, "cycle": loop.stats.cycles,
                                             "holding": system.holding_reason, "spans_ns": spans})
            obs = system.observation
            if obs is not None and obs.t_capture_ns != self._last_obs_t:
                self._last_obs_t = obs.t_capture_ns
                self.write("/vision/target", t_ns, {"t_capture_ns": obs.t_capture_ns, "x_px": obs.x_px,
                                                    "y_px": obs.y_px, "radius_px": obs.radius_px,
                                                    "status": obs.status.value, "n_vectors": obs.n_vectors})
            if system.state is not None:
                st = system.state
                self.write("/drives/state", t_ns, {"t_ns": st.t_ns, "positions_rad": list(st.positions_rad),
                                                   "velocities_rad_s": list(st.velocities_rad_s),
                                                   "fault": st.fault.value})
            if system.setpoints is not None:
                self.write("/drives/setpoints", t_ns, {"t_ns": t_ns,
                                                       "positions_rad": list(system.setpoints.positions_rad)})
            if truth is not None:
                x, y = truth(t_ns)
                self.write("/truth/target_px", t_ns, {"t_ns": t_ns, "x_px": x, "y_px": y})

        return on_cycle

    def close(self) -> None:
        if self._file.closed:
            return
        try:
            self._writer.finish()
        finally:
            self._file.close()


def read_messages(path: str | Path, topic: str | None = None):
    """(topic, log_time_ns, message dict) for every recorded message, in file order."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(topics=[topic] if topic else None):
            yield channel.topic, message.log_time, json.loads(message.data)
