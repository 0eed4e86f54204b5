"""The rover's telemetry as Foxglove channels: what the MCAP recording holds and what the live
relay serves, one conversion for both.

| channel                     | schema                   | what                                        |
|-----------------------------|--------------------------|---------------------------------------------|
| econav/<robot>/<topic>      | econav.telemetry.<topic> | each telemetry topic as JSON (status,       |
|                             |                          | energy: ECEM and battery ...), plottable    |
| econav/<robot>/sil/truth    | econav.sil.truth         | the plant's truth each cycle, JSON (SIL)    |
| /tf/estimated               | foxglove.FrameTransform  | map -> base_link, the estimated pose        |
| /tf/truth                   | foxglove.FrameTransform  | map -> truth, the true pose (SIL)           |
| /rover/model                | foxglove.SceneUpdate     | the rover's body in base_link, a ghost in truth |
| /world/terrain              | foxglove.SceneUpdate     | the terrain mesh, obstacles, start and goal |
| /world/heights              | foxglove.Grid            | the terrain heights (float32 "height")      |
| /route/oracle               | foxglove.SceneUpdate     | the oracle's minimum-energy route (SIL)     |
| /route/planned              | foxglove.SceneUpdate     | the navigator's route, the obstacles it marked |
| /route/driven               | foxglove.SceneUpdate     | the true and estimated path so far, each second |
| /gps                        | foxglove.LocationFix     | each new GPS fix (ENU about :data:`DATUM`)  |
| /ranges/left, /ranges/right | foxglove.LaserScan       | the range readings, a beam from each mount  |
| /log                        | foxglove.Log             | each change of status and reason (stops)    |

Times: a message's log time is its sim time, cycle x 20 ms (the controller's clock, so a replay
runs at the drive's pace), and the header timestamps inside the messages are the same; the world
and the rover's model are logged at time 0. Frames: ``map`` is the world's ENU frame (x east,
y north, z up); ``base_link`` and ``truth`` sit on the terrain under the rover's centre,
x forward.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    Grid,
    LaserScan,
    LinePrimitive,
    LocationFix,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector2,
    Vector3,
)

from econav.controller.telemetry import TOPICS, key
from econav.protocol.timing import CONTROL_DT
from econav.protocol.vehicle import RANGE_SENSORS, VEHICLE
from econav.viewer import schemas
from econav.viewer.world import TRUTH_TOPIC, WorldView

DATUM: Final = (35.0, -116.0)
"""Latitude, longitude [deg] of the map frame's origin for GPS fixes: an arbitrary place (the
generated worlds lie nowhere on Earth)."""
EARTH_RADIUS_M: Final = 6_371_000.0
MESH_SIDE: Final = 101
"""Most vertices a side of the terrain mesh."""
TRAIL_SPACING_M: Final = 0.05
"""A driven path keeps a point each time the rover has moved this far [m]."""
TRAIL_EVERY: Final = 50
"""Cycles between /route/driven messages (1 s of sim time)."""
TRAIL_MAX_POINTS: Final = 1000
"""Most points a driven path keeps: beyond, every other one goes (the spacing doubles), so a long
drive's /route/driven stays under ~60 kB a message (a 10-minute patrol of 300 m: 0.6 m apart)."""
BODY_HEIGHT_M: Final = 0.25
"""Height of the box drawn for the rover's body [m]."""


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: its topic, message encoding and schema."""

    topic: str
    encoding: str
    """``json`` or ``protobuf``."""
    schema_name: str
    schema_encoding: str
    """``jsonschema`` or ``protobuf`` (a FileDescriptorSet)."""
    schema: bytes


Message = tuple[str, int, bytes]
"""(channel topic, log time [ns], encoded message)."""

_WELL_KNOWN: Final[dict[str, type]] = {
    "/tf/estimated": FrameTransform,
    "/tf/truth": FrameTransform,
    "/rover/model": SceneUpdate,
    "/world/terrain": SceneUpdate,
    "/world/heights": Grid,
    "/route/oracle": SceneUpdate,
    "/route/planned": SceneUpdate,
    "/route/driven": SceneUpdate,
    "/gps": LocationFix,
    "/ranges/left": LaserScan,
    "/ranges/right": LaserScan,
    "/log": Log,
}


def channel_specs(robot: str) -> list[ChannelSpec]:
    """Every channel of the table above, for ``robot``."""
    specs = [
        ChannelSpec(
            key(robot, t),
            "json",
            schemas.SCHEMA_PREFIX + t,
            "jsonschema",
            _json_bytes(schemas.topic_schema(t)),
        )
        for t in TOPICS
    ]
    specs.append(
        ChannelSpec(
            key(robot, TRUTH_TOPIC),
            "json",
            schemas.TRUTH_SCHEMA_NAME,
            "jsonschema",
            _json_bytes(schemas.truth_schema()),
        )
    )
    for topic, cls in _WELL_KNOWN.items():
        s = cls.get_schema()  # type: ignore[attr-defined]
        specs.append(ChannelSpec(topic, "protobuf", s.name, s.encoding, bytes(s.data)))
    return specs


def _json_bytes(doc: Any) -> bytes:
    return json.dumps(doc, allow_nan=False).encode()


def sim_ns(cycle: int) -> int:
    """Sim time of a cycle [ns]."""
    return round(cycle * CONTROL_DT * 1e9)


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _yaw(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_yaw(yaw))


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r, g=g, b=b, a=a)


def _line(entity: str, points: list[Point3], color: Color, thickness: float, ns: int) -> SceneEntity:
    return SceneEntity(
        timestamp=_stamp(ns),
        frame_id="map",
        id=entity,
        lines=[
            LinePrimitive(pose=_pose(), thickness=thickness, scale_invariant=True, points=points, color=color)
        ],
    )


class Scene:
    """Telemetry samples in, encoded Foxglove messages out (see the module docstring). Keeps what
    a message needs from earlier samples: the last GPS fix, status and route, the paths so far."""

    def __init__(self, robot: str, world: WorldView | None) -> None:
        self.robot = robot
        self.world = world
        self._json = {key(robot, t): t for t in TOPICS}
        self._status: tuple[Any, Any] | None = None
        self._gps: Any = None
        self._route: Any = None
        self._marks: Any = None
        self.trails: dict[str, list[tuple[float, float]]] = {"truth": [], "estimated": []}
        self._spacing = dict.fromkeys(self.trails, TRAIL_SPACING_M)
        self._last_trail_k = -TRAIL_EVERY
        self._last_k = 0

    # ---- the world, at time 0 --------------------------------------------------------------
    def static(self) -> list[Message]:
        """The rover's model and, given a world, the terrain, its grid and the oracle's route."""
        out: list[Message] = [("/rover/model", 0, self._model().encode())]
        if self.world is not None:
            out.append(("/world/terrain", 0, self._terrain(self.world).encode()))
            out.append(("/world/heights", 0, self._grid(self.world).encode()))
            if (m := self.oracle()) is not None:
                out.append(m)
        return out

    def oracle(self) -> Message | None:
        w = self.world
        if w is None or not w.oracle:
            return None
        points = [self._point(x, y, 0.06) for x, y in w.oracle]
        line = _line("oracle", points, _rgba(1.0, 1.0, 1.0, 0.9), 3.0, 0)
        return ("/route/oracle", 0, SceneUpdate(entities=[line]).encode())

    def _z(self, x: float, y: float) -> float:
        return 0.0 if self.world is None else self.world.height(x, y)

    def _point(self, x: float, y: float, lift: float = 0.0) -> Point3:
        return Point3(x=x, y=y, z=self._z(x, y) + lift)

    def _model(self) -> SceneUpdate:
        size = Vector3(x=VEHICLE.body_length, y=VEHICLE.body_width, z=BODY_HEIGHT_M)
        body = _pose(z=BODY_HEIGHT_M / 2 + 0.05)
        nose = _pose(x=VEHICLE.body_length / 2, z=BODY_HEIGHT_M + 0.06)
        rover = SceneEntity(
            frame_id="base_link",
            id="rover",
            frame_locked=True,
            cubes=[CubePrimitive(pose=body, size=size, color=_rgba(0.85, 0.1, 0.75))],
            spheres=[
                SpherePrimitive(pose=nose, size=Vector3(x=0.12, y=0.12, z=0.12), color=_rgba(1, 1, 0.2))
            ],
        )
        ghost = SceneEntity(
            frame_id="truth",
            id="truth",
            frame_locked=True,
            cubes=[CubePrimitive(pose=body, size=size, color=_rgba(1.0, 1.0, 1.0, 0.35))],
        )
        return SceneUpdate(entities=[rover, ghost])

    def _terrain(self, w: WorldView) -> SceneUpdate:
        h = w.heights
        step = max(1, math.ceil((max(h.shape) - 1) / (MESH_SIDE - 1)))
        rows = list(range(0, h.shape[0], step))
        cols = list(range(0, h.shape[1], step))
        rows[-1], cols[-1] = h.shape[0] - 1, h.shape[1] - 1  # the mesh reaches the grid's edges
        sub = h[np.ix_(rows, cols)]
        lo, hi = float(sub.min()), float(sub.max())
        points, colors = [], []
        for jj, j in enumerate(rows):
            for ii, i in enumerate(cols):
                z = float(sub[jj, ii])
                points.append(Point3(x=w.x_min + i * w.resolution, y=w.y_min + j * w.resolution, z=z))
                colors.append(_terrain_colour((z - lo) / (hi - lo) if hi > lo else 0.5))
        nx = len(cols)
        indices: list[int] = []
        for jj in range(len(rows) - 1):
            for ii in range(nx - 1):
                a = jj * nx + ii
                indices += [a, a + 1, a + nx + 1, a, a + nx + 1, a + nx]
        mesh = TriangleListPrimitive(pose=_pose(), points=points, colors=colors, indices=indices)
        cylinders = [
            CylinderPrimitive(
                pose=_pose(x, y, self._z(x, y) + height / 2),
                size=Vector3(x=2 * r, y=2 * r, z=height),
                bottom_scale=1.0,
                top_scale=1.0,
                color=_rgba(0.35, 0.22, 0.12),
            )
            for x, y, r, height in w.obstacles
        ]
        marks = [("start", w.start, _rgba(0.1, 0.8, 0.2))]
        if w.goal is not None:
            marks.append(("goal", w.goal, _rgba(0.9, 0.1, 0.1)))
        for _, (x, y), colour in marks:
            cylinders.append(
                CylinderPrimitive(
                    pose=_pose(x, y, self._z(x, y) + 0.02),
                    size=Vector3(x=0.6, y=0.6, z=0.04),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=colour,
                )
            )
        texts = [
            TextPrimitive(
                pose=_pose(x, y, self._z(x, y) + 0.6),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=colour,
                text=name,
            )
            for name, (x, y), colour in marks
        ]
        terrain = SceneEntity(
            frame_id="map", id="terrain", triangles=[mesh], cylinders=cylinders, texts=texts
        )
        return SceneUpdate(entities=[terrain])

    def _grid(self, w: WorldView) -> Grid:
        nx = w.heights.shape[1]
        half = w.resolution / 2
        return Grid(
            frame_id="map",
            pose=_pose(w.x_min - half, w.y_min - half),
            column_count=nx,
            cell_size=Vector2(x=w.resolution, y=w.resolution),
            row_stride=4 * nx,
            cell_stride=4,
            fields=[PackedElementField(name="height", offset=0, type=PackedElementFieldNumericType.Float32)],
            data=w.heights.astype("<f4").tobytes(),
        )

    # ---- telemetry ---------------------------------------------------------------------------
    def telemetry(self, topic: str, payload: dict[str, Any]) -> list[Message]:
        """The messages of one telemetry sample (``topic`` below econav/<robot>/)."""
        k = payload.get("cycle")
        if not isinstance(k, int):
            return []
        ns = sim_ns(k)
        self._last_k = max(self._last_k, k)
        out: list[Message] = [(key(self.robot, topic), ns, _json_bytes(schemas.record(topic, payload)))]
        if topic == "status":
            out += self._log(payload, ns)
        elif topic == "pose" and _finite(payload.get("x"), payload.get("y"), payload.get("heading")):
            x, y, heading = payload["x"], payload["y"], payload["heading"]
            out.append(("/tf/estimated", ns, self._transform("base_link", x, y, heading, ns)))
            self._extend("estimated", x, y)
            out += self._trail(k)
        elif topic == "sensors":
            out += self._sensors(payload, ns)
        elif topic == "navigation":
            out += self._navigation(payload, ns)
        return out

    def truth(self, row: dict[str, Any]) -> list[Message]:
        """The messages of one row of the plant's truth (:data:`schemas.TRUTH_FIELDS`)."""
        k = row["cycle"]
        ns = sim_ns(k)
        self._last_k = max(self._last_k, k)
        out: list[Message] = [(key(self.robot, TRUTH_TOPIC), ns, _json_bytes(row))]
        if _finite(row["x"], row["y"], row["yaw"]):
            out.append(("/tf/truth", ns, self._transform("truth", row["x"], row["y"], row["yaw"], ns)))
            self._extend("truth", row["x"], row["y"])
        return out

    def driven(self) -> Message:
        """/route/driven now: the true and the estimated path so far."""
        ns = sim_ns(self._last_k)
        entities = []
        for name, colour in (("truth", _rgba(1.0, 0.95, 0.3)), ("estimated", _rgba(1.0, 0.45, 0.0))):
            pts = self.trails[name]
            if len(pts) > 1:
                entities.append(_line(name, [self._point(x, y, 0.05) for x, y in pts], colour, 2.5, ns))
        return ("/route/driven", ns, SceneUpdate(entities=entities).encode())

    def _trail(self, k: int) -> list[Message]:
        if k - self._last_trail_k < TRAIL_EVERY:
            return []
        self._last_trail_k = k
        return [self.driven()]

    def _extend(self, name: str, x: float, y: float) -> None:
        pts = self.trails[name]
        if not pts or math.dist(pts[-1], (x, y)) >= self._spacing[name]:
            pts.append((x, y))
            if len(pts) > TRAIL_MAX_POINTS:
                del pts[1:-1:2]  # the start and the latest point stay
                self._spacing[name] *= 2  # the points to come as far apart as the thinned ones

    def _transform(self, child: str, x: float, y: float, heading: float, ns: int) -> bytes:
        return FrameTransform(
            timestamp=_stamp(ns),
            parent_frame_id="map",
            child_frame_id=child,
            translation=Vector3(x=x, y=y, z=self._z(x, y)),
            rotation=_yaw(heading),
        ).encode()

    def _log(self, st: dict[str, Any], ns: int) -> list[Message]:
        now = (st.get("status"), st.get("reason"))
        if now == self._status:
            return []
        self._status = now
        level = {"collision": LogLevel.Error, "stopped": LogLevel.Warning}.get(str(now[0]), LogLevel.Info)
        text = f"{now[0]}: {now[1]}" if now[1] else str(now[0])
        return [
            ("/log", ns, Log(timestamp=_stamp(ns), level=level, message=text, name="controller").encode())
        ]

    def _sensors(self, s: dict[str, Any], ns: int) -> list[Message]:
        out: list[Message] = []
        ranges = s.get("ranges")
        if ranges is not None and len(ranges) == 2:
            for side, r, (mx, my, mz, myaw) in zip(
                ("left", "right"), ranges, RANGE_SENSORS.poses, strict=True
            ):
                scan = LaserScan(
                    timestamp=_stamp(ns),
                    frame_id="base_link",
                    pose=_pose(mx, my, mz + 0.2, myaw),
                    start_angle=0.0,
                    end_angle=0.0,
                    ranges=[float(r)],
                )
                out.append((f"/ranges/{side}", ns, scan.encode()))
        gps = s.get("gps")
        if gps is not None and gps != self._gps and _finite(*gps):
            self._gps = gps
            lat0 = math.radians(DATUM[0])
            fix = LocationFix(
                timestamp=_stamp(ns),
                frame_id="map",
                latitude=DATUM[0] + math.degrees(gps[1] / EARTH_RADIUS_M),
                longitude=DATUM[1] + math.degrees(gps[0] / (EARTH_RADIUS_M * math.cos(lat0))),
                altitude=float(s["altitude"]) if s.get("altitude") is not None else 0.0,
            )
            out.append(("/gps", ns, fix.encode()))
        return out

    def _navigation(self, nav: dict[str, Any], ns: int) -> list[Message]:
        route, marks = nav.get("route"), nav.get("marked_obstacles")
        changed = (route is not None and route != self._route) or (marks is not None and marks != self._marks)
        if not changed:
            return []
        if route is not None:
            self._route = route
        if marks is not None:
            self._marks = marks
        entities = []
        if self._route:
            entities.append(
                _line(
                    "route", [self._point(x, y, 0.08) for x, y in self._route], _rgba(0.0, 0.9, 1.0), 3.0, ns
                )
            )
        if self._marks:
            cyl = [
                CylinderPrimitive(
                    pose=_pose(x, y, self._z(x, y) + 0.25),
                    size=Vector3(x=0.3, y=0.3, z=0.5),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=_rgba(1.0, 0.2, 0.2, 0.7),
                )
                for x, y in self._marks
            ]
            entities.append(SceneEntity(timestamp=_stamp(ns), frame_id="map", id="marked", cylinders=cyl))
        return [("/route/planned", ns, SceneUpdate(entities=entities).encode())]


def _finite(*vs: Any) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in vs)


def _terrain_colour(u: float) -> Color:
    """Height in [0, 1] -> a sand (low) to brown (high) colour."""
    lo, hi = (0.86, 0.78, 0.55), (0.45, 0.33, 0.2)
    return _rgba(*(a + (b - a) * u for a, b in zip(lo, hi, strict=True)))
