"""The SIL's telemetry recorder: a Zenoh subscriber that writes every sample to MCAP (one JSON
channel per key, for Foxglove) and keeps the latest value per topic and the estimated and raw
poses per cycle for the summary."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any


class Recorder:
    """Zenoh telemetry -> MCAP (one JSON channel per key) and the latest value per topic."""

    def __init__(self, path: Path, robot: str, listen: str) -> None:
        from mcap.writer import Writer

        from econav.controller.telemetry import TOPICS, key, subscribe

        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="econav")
        schema = self._writer.register_schema(
            "econav.Telemetry", "jsonschema", b'{"type": ["object", "array", "null"]}'
        )
        self._channels = {t: self._writer.register_channel(key(robot, t), "json", schema) for t in TOPICS}
        self._lock = threading.Lock()
        self.latest: dict[str, Any] = {}
        self.samples = 0
        self.poses: dict[int, tuple[float, float, float]] = {}
        """cycle -> estimated (x, y, heading)."""
        self.raw: dict[int, tuple[float, float, float]] = {}
        """cycle -> raw (GPS x, GPS y, compass heading) the controller held."""
        self._closed = False
        self._session, self._sub = subscribe(robot, self._on, listen=listen)

    def _on(self, topic: str, payload: Any) -> None:
        now = time.time_ns()
        with self._lock:
            if self._closed or topic not in self._channels:
                return
            self.latest[topic] = payload
            if topic == "pose" and payload.get("x") is not None:
                self.poses[payload["cycle"]] = (payload["x"], payload["y"], payload["heading"])
            elif topic == "sensors" and payload.get("gps") and payload.get("heading") is not None:
                self.raw[payload["cycle"]] = (*payload["gps"], payload["heading"])
            self._writer.add_message(self._channels[topic], now, json.dumps(payload).encode(), now)
            self.samples += 1

    def put(self, key_expr: str, payload: str) -> None:
        """Publish ``payload`` on ``key_expr`` from the recorder's session (a goal to the controller)."""
        self._session.put(key_expr, payload)

    def close(self) -> None:
        with self._lock:
            self._closed = True
        self._session.close()
        with self._lock:
            self._writer.finish()  # type: ignore[no-untyped-call]  # mcap ships no annotation here
            self._file.close()
