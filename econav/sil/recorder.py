"""The SIL's telemetry recorder: a Zenoh subscriber that writes every sample to MCAP, serves the
drive's world to viewers and republishes the plant's truth, and keeps the latest value per topic
and the estimated and raw poses per cycle for the summary.

- The MCAP holds the channels of :mod:`econav.viewer.scene`: each telemetry topic as JSON with
  its schema generated from the telemetry declaration, and the rover's true and estimated pose,
  the terrain, the oracle's and the driven route, GPS fixes and range readings in Foxglove's
  well-known schemas; log time = sim time (cycle x 20 ms), publish time = the wall clock.
- It listens on tcp/127.0.0.1:7447 when that is free, else on a free port (:attr:`Recorder.endpoint`,
  :func:`econav.viewer.endpoint.watch_line`); viewers attach there as Zenoh clients.
- Given the scenario, it answers econav/<robot>/sil/world (:mod:`econav.viewer.world`) and plans
  the oracle's route in the background; given the sim's truth.csv, it reads each row as the sim
  flushes it (every second of sim time) and republishes it on econav/<robot>/sil/truth.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from econav.sil.scenario import Scenario
    from econav.viewer.world import WorldView

log = logging.getLogger("econav.recorder")

TRUTH_POLL_S = 0.2
"""How often the recorder looks for new rows in truth.csv [s]."""


class Recorder:
    """Zenoh telemetry -> MCAP (:mod:`econav.viewer.scene`'s channels) and the latest value per topic.

    ``listen``: the endpoint to listen on (default: 7447 when free, else a free port);
    ``scenario``: the drive's world, start and goal (for the terrain, the oracle's route and the
    world queryable); ``truth``: the sim's truth.csv to follow (default, given a scenario: the
    truth.csv beside ``path``, where the SIL's sim writes it)."""

    def __init__(
        self,
        path: Path,
        robot: str,
        listen: str | None = None,
        scenario: Scenario | None = None,
        truth: Path | None = None,
    ) -> None:
        import zenoh

        from econav.controller.telemetry import TOPICS, key, subscribe
        from econav.viewer.endpoint import listen_candidates
        from econav.viewer.mcapsink import McapSink
        from econav.viewer.scene import Scene, channel_specs
        from econav.viewer.world import TRUTH_TOPIC, WORLD_TOPIC

        self.robot = robot
        self._topics = set(TOPICS)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.latest: dict[str, Any] = {}
        self.samples = 0
        self.poses: dict[int, tuple[float, float, float]] = {}
        """cycle -> estimated (x, y, heading)."""
        self.raw: dict[int, tuple[float, float, float]] = {}
        """cycle -> raw (GPS x, GPS y, compass heading) the controller held."""
        self.truth_rows = 0
        self._closed = False
        self.world = None if scenario is None else _world_of(scenario, f"{path.parent.name}-{time.time_ns()}")
        self.scene = Scene(robot, self.world)
        self._sink = McapSink(path, channel_specs(robot))
        self._sink.write(self.scene.static())
        errors = []
        for endpoint in [listen] if listen else listen_candidates():
            try:
                self._session, self._sub = subscribe(robot, self._on, listen=endpoint)
                break
            except zenoh.ZError as e:
                errors.append(f"{endpoint}: {e}")
        else:
            self._sink.close()
            raise OSError(f"the recorder cannot listen: {'; '.join(errors)}")
        self.endpoint: str = endpoint
        """Where the recorder listens: the controller and viewers connect here."""
        self._truth_pub = self._session.declare_publisher(key(robot, TRUTH_TOPIC))
        self._world_q = self._session.declare_queryable(key(robot, WORLD_TOPIC), self._on_world_query)
        self._threads = []
        if scenario is not None:
            self._threads.append(threading.Thread(target=self._plan_oracle, args=(scenario,), daemon=True))
        if truth is None and scenario is not None:
            truth = path.with_name("truth.csv")
        self._truth_path = truth
        self._truth_reader: _TruthTail | None = None
        if truth is not None:
            self._truth_reader = _TruthTail(truth)
            self._threads.append(threading.Thread(target=self._follow_truth, daemon=True))
        for t in self._threads:
            t.start()

    # ---- telemetry ---------------------------------------------------------------------------
    def _on(self, topic: str, payload: Any) -> None:
        now = time.time_ns()
        with self._lock:
            if self._closed or topic not in self._topics or not isinstance(payload, dict):
                return
            self.latest[topic] = payload
            if topic == "pose" and payload.get("x") is not None:
                self.poses[payload["cycle"]] = (payload["x"], payload["y"], payload["heading"])
            elif topic == "sensors" and payload.get("gps") and payload.get("heading") is not None:
                self.raw[payload["cycle"]] = (*payload["gps"], payload["heading"])
            self._sink.write(self.scene.telemetry(topic, payload), now)
            self.samples += 1

    def put(self, key_expr: str, payload: str) -> None:
        """Publish ``payload`` on ``key_expr`` from the recorder's session (a goal to the controller)."""
        self._session.put(key_expr, payload)

    # ---- the world and the truth -------------------------------------------------------------
    def _on_world_query(self, query: Any) -> None:
        if self.world is not None:
            query.reply(query.key_expr, self.world.to_json())

    def _plan_oracle(self, scn: Scenario) -> None:
        """The oracle's minimum-energy route, planned at the lowest priority (it takes 0.2-3 s)."""
        from econav.errors import NoRouteError
        from econav.firmware_sim.worldgen import make_world
        from econav.training.oracle import plan

        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        assert self.world is not None and self.world.goal is not None
        try:
            route = plan(make_world(scn.world, scn.world_seed), self.world.start, self.world.goal).min_energy
        except NoRouteError:
            return
        points = tuple((float(x), float(y)) for x, y, *_ in route.points)
        with self._lock:
            if self._closed:
                return
            self.world = self.world.with_oracle(points)
            self.scene.world = self.world
            if (m := self.scene.oracle()) is not None:
                self._sink.write([m])

    def _follow_truth(self) -> None:
        while not self._stop.wait(TRUTH_POLL_S):
            self._read_truth()

    def _read_truth(self) -> None:
        assert self._truth_reader is not None
        rows = self._truth_reader.rows()
        if not rows:
            return
        now = time.time_ns()
        with self._lock:
            if self._closed:
                return
            for row in rows:
                self._sink.write(self.scene.truth(row), now)
                self.truth_rows += 1
        for row in rows:
            with contextlib.suppress(Exception):  # a closing session must not stop the reader
                self._truth_pub.put(json.dumps(row))

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        if self._truth_reader is not None:
            with contextlib.suppress(OSError):
                self._read_truth()  # the rows the sim wrote since the last look
            self._truth_reader.close()
        with self._lock:
            self._closed = True
        self._session.close()
        with self._lock:
            self._sink.write([self.scene.driven()])
            self._sink.close()


def _world_of(scn: Scenario, run: str) -> WorldView:
    from econav.firmware_sim.world import EXTRA_OBSTACLE_HEIGHT_M
    from econav.firmware_sim.worldgen import make_world
    from econav.viewer.world import WorldView

    extra = tuple((x, y, r, EXTRA_OBSTACLE_HEIGHT_M) for x, y, r in scn.faults.extra_obstacles)
    return WorldView.from_world(make_world(scn.world, scn.world_seed), scn.start, scn.goal, extra, run)


class _TruthTail:
    """The rows of a growing truth.csv (``econav sim --truth``) not read yet, as
    :data:`econav.viewer.schemas.TRUTH_FIELDS` dicts. A file left by an earlier drive in the same
    folder is skipped until the sim rewrites it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._stale = _identity(path)
        self._file: io.TextIOWrapper | None = None
        self._columns: list[str] | None = None
        self._partial = ""

    def rows(self) -> list[dict[str, Any]]:
        if self._file is None:
            ident = _identity(self.path)
            if ident is None or ident == self._stale:
                return []
            self._file = open(self.path, newline="")  # noqa: SIM115 - closed in close()
        text = self._partial + self._file.read()
        lines = text.split("\n")
        self._partial = lines.pop()  # an unfinished line waits for the rest
        out = []
        for fields in csv.reader(lines):
            if not fields:
                continue
            if self._columns is None:
                self._columns = fields
                continue
            with contextlib.suppress(ValueError, KeyError, IndexError):
                out.append(_truth_row(dict(zip(self._columns, fields, strict=False))))
        return out

    def close(self) -> None:
        if self._file is not None:
            self._file.close()


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns


def _truth_row(r: dict[str, str]) -> dict[str, Any]:
    return {
        "cycle": int(r["cycle"]),
        "t": float(r["t"]),
        "x": float(r["x"]),
        "y": float(r["y"]),
        "z": float(r["z"]),
        "yaw": float(r["yaw"]),
        "wheels": [float(r[c]) for c in ("wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr")],
        "bumper": r["bumper"] == "1",
        "freewheel": int(r["freewheel"]),
        "battery_j": float(r["battery_j"]),
    }
