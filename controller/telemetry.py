"""Telemetry on Zenoh: what the controller publishes each cycle, and the one way to connect.

Keys (``<robot>`` defaults to "rover1"); every payload is a UTF-8 JSON object with the cycle
index ``cycle`` (t = cycle * 20 ms) and the fields below (``state`` and a missing value: under
``value``):

| key                          | fields (units)                                                       |
|------------------------------|----------------------------------------------------------------------|
| econav/<robot>/status        | cycle, t [s], status, reason, goal_distance [m]                      |
| econav/<robot>/pose          | x, y [m], heading [rad], speed [m/s], yaw_rate [rad/s],             |
|                              | covariance (3x3 of x, y, heading)                                    |
| econav/<robot>/sensors       | gps (x, y) [m], altitude [m], heading [rad], ranges (l, r) [m],     |
|                              | bumper, wheels (FL, FR, RL, RR) [rad/s], proximity [-]               |
| econav/<robot>/state         | the Eq 11 state vector (8 values in [0, 1], controller.state.OBS_NAMES) |
| econav/<robot>/policy        | action, action_name, q_values (6)                                    |
| econav/<robot>/command       | mode, left, right [rad/s]                                            |
| econav/<robot>/energy        | estimated [u] (ECEM over the estimated path), path_length [m],       |
|                              | battery_j [J] (the battery ledger: the driver's bus volts x amps     |
|                              | integrated), battery_w [W] (its held reading; null before the first  |
|                              | and in a gap), battery_gaps (driver silences it did not integrate)   |
| econav/<robot>/loop          | compute_s [s], overruns                                              |
| econav/<robot>/navigation    | with a goal-conditioned policy: state (no goal, planning, following, |
|                              | refused), reason, plans, replans (by cause), marked_obstacles [m],  |
|                              | route_length_m, progress_m, remaining_m, off_route_m [m],            |
|                              | predicted_j [J] (the planner's battery energy of the route), route   |
|                              | ([x, y] every 0.5 m, each second and when it changes; else null)     |

One key goes the other way, to the controller:

| econav/<robot>/goal          | {"x": X, "y": Y} [m]: drive there (``econav goal X Y``); a goal-     |
|                              | conditioned controller plans a route or refuses it with the reason   |
|                              | (navigation); a payload that is not such an object is counted       |
|                              | (``Telemetry.bad_goals``) and logged, never raised                  |

Every field's JSON type, unit and meaning is declared once, in :data:`SCHEMA` below (the table
above is its summary); the viewer and the recorder generate each channel's JSON Schema from it
(:mod:`econav.viewer.schemas`).

Connection (DESIGN.md): peer mode, multicast and gossip scouting off, explicit endpoints. The
controller *listens* on ``tcp/127.0.0.1:7447`` by default and viewers (``econav telemetry``)
*connect* to it; a recorder that must miss nothing (``econav demo``) listens first and the
controller connects to it (``econav run --telemetry-connect``). Nothing else is ever reached.
Viewers open their session in Zenoh *client* mode: the peer they connect to (the controller or
the recorder) routes every sample to its clients, where a peer routes nothing between two other
peers connected to it (:mod:`econav.viewer.endpoint`).

Zenoh must never delay the loop: :meth:`Telemetry.publish` puts the cycle's dict on a bounded
queue and returns; a background thread serialises and publishes; a full queue drops the
oldest cycle and counts it. If Zenoh cannot be opened the controller runs without telemetry
and says so.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import queue
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from econav.jsonout import dumps as json_dumps

log = logging.getLogger("econav.telemetry")

DEFAULT_ENDPOINT: Final[str] = "tcp/127.0.0.1:7447"
DEFAULT_ROBOT: Final[str] = "rover1"
TOPICS: Final[tuple[str, ...]] = (
    "status", "pose", "sensors", "state", "policy", "command", "energy", "loop", "navigation",
)  # fmt: skip
GOAL_TOPIC: Final[str] = "goal"
"""The key a goal comes in on: econav/<robot>/goal."""
MAX_GOAL_BYTES: Final[int] = 256
"""Longest goal payload read [bytes]."""
QUEUE_CYCLES: Final[int] = 100
"""Cycles of telemetry the queue holds (2 s at 50 Hz) before it drops the oldest."""


@dataclass(frozen=True)
class Field:
    """One field of a topic's payload: its name, JSON type, unit and meaning."""

    name: str
    type: str
    """``number``, ``integer``, ``string``, ``boolean``; ``number[N]`` (N numbers), ``number[N][M]``
    (N rows of M), ``number[]`` (any count), ``xy[]`` (a list of [x, y] points [m]); ``counts`` (an
    object of name -> count)."""
    unit: str = "-"
    doc: str = ""
    nullable: bool = False
    """The value may be null (not yet known, or not measured this cycle)."""
    values: tuple[str, ...] = ()
    """The strings a ``string`` field takes (empty: any)."""


CYCLE: Final = Field("cycle", "integer", "-", "the controller's cycle index k (t = k * 20 ms)")
STATUSES: Final = ("starting", "driving", "stopped", "goal", "collision")
"""controller.loop.Status values."""
NAV_STATES: Final = ("no goal", "planning", "following", "refused")
"""controller.navigator.NavState values."""
MODES: Final = ("disable", "enable", "stop", "fault_reset")
"""protocol.codec.DriveMode names, lower case."""

SCHEMA: Final[dict[str, tuple[Field, ...]]] = {
    "status": (
        CYCLE,
        Field("t", "number", "s", "sim time of the cycle, cycle * period"),
        Field("status", "string", "-", "the controller's status", values=STATUSES),
        Field("reason", "string", "-", "why (a stop's cause, what it waits for)"),
        Field("goal", "number[2]", "m", "the goal (x, y)", nullable=True),
        Field("goal_distance", "number", "m", "estimated planar distance to the goal", nullable=True),
    ),
    "pose": (
        CYCLE,
        Field("x", "number", "m", "estimated east position"),
        Field("y", "number", "m", "estimated north position"),
        Field("heading", "number", "rad", "estimated heading, counter-clockwise from east"),
        Field("speed", "number", "m/s", "estimated forward speed"),
        Field("yaw_rate", "number", "rad/s", "estimated yaw rate"),
        Field("covariance", "number[3][3]", "m, rad", "the estimate's covariance of (x, y, heading)"),
    ),
    "sensors": (
        CYCLE,
        Field("gps", "number[2]", "m", "the latest GPS fix (x, y)", nullable=True),
        Field("altitude", "number", "m", "the latest GPS altitude", nullable=True),
        Field("heading", "number", "rad", "the latest compass heading", nullable=True),
        Field("ranges", "number[2]", "m", "the latest left and right range readings", nullable=True),
        Field("bumper", "boolean", "-", "bumper contact"),
        Field("wheels", "number[4]", "rad/s", "encoder wheel speeds (FL, FR, RL, RR)", nullable=True),
        Field("proximity", "number[2]", "-", "proximity of the ranges, 0 far to 1 near", nullable=True),
    ),
    "state": (
        CYCLE,
        Field("value", "number[]", "-", "the policy's state vector, each in [0, 1]", nullable=True),
    ),
    "policy": (
        CYCLE,
        Field("action", "integer", "-", "the action index (Eq 12)", nullable=True),
        Field("action_name", "string", "-", "the action's name", nullable=True),
        Field("q_values", "number[6]", "-", "the Q-value of each action", nullable=True),
    ),
    "command": (
        CYCLE,
        Field("mode", "string", "-", "the wheel command's mode", values=MODES),
        Field("left", "number", "rad/s", "left wheel speed command"),
        Field("right", "number", "rad/s", "right wheel speed command"),
    ),
    "energy": (
        CYCLE,
        Field("estimated", "number", "u", "ECEM energy over the estimated path (1 u = 1 J)"),
        Field("path_length", "number", "m", "length of the estimated path"),
        Field("battery_j", "number", "J", "the battery ledger: bus volts x amps integrated"),
        Field("battery_w", "number", "W", "the held battery power reading", nullable=True),
        Field("battery_gaps", "integer", "-", "driver silences the ledger did not integrate"),
    ),
    "loop": (
        CYCLE,
        Field("compute_s", "number", "s", "the cycle's compute time"),
        Field("overruns", "integer", "-", "cycles so far that overran their period"),
    ),
    "navigation": (
        CYCLE,
        Field("state", "string", "-", "the navigator's state", values=NAV_STATES),
        Field("reason", "string", "-", "why it has no route", nullable=True),
        Field("requested", "number[2]", "m", "the goal last requested (x, y)", nullable=True),
        Field("plans", "integer", "-", "routes planned"),
        Field("replans", "counts", "-", "replans by cause"),
        Field("recoveries", "integer", "-", "manoeuvres driven to free the stuck rover"),
        Field("recovering", "boolean", "-", "whether such a manoeuvre is under way"),
        Field("guarded", "integer", "-", "policy actions the collision guard replaced with a spin"),
        Field("marked_obstacles", "xy[]", "m", "obstacles seen that the map lacks"),
        Field("route_length_m", "number", "m", "length of the route", nullable=True),
        Field("progress_m", "number", "m", "distance along the route so far", nullable=True),
        Field("remaining_m", "number", "m", "distance along the route still to go", nullable=True),
        Field("off_route_m", "number", "m", "the rover's distance from the route", nullable=True),
        Field("predicted_j", "number", "J", "the planner's battery energy of the route", nullable=True),
        Field("route", "xy[]", "m", "the route every 0.5 m, each second and when it changes", nullable=True),
    ),
}
"""Each topic's payload fields. A payload that is not an object (``state``, and ``pose`` before
the first estimate or ``navigation`` without a navigator, which are null) is sent as
``{"cycle": k, "value": v}``."""
OPTIONAL_TOPICS: Final[frozenset[str]] = frozenset({"pose", "navigation"})
"""Topics whose payload may be ``{"cycle": k, "value": null}`` instead of their fields."""


ROBOT_ID: Final = re.compile(r"[A-Za-z0-9_-]{1,64}")
"""A robot id: one Zenoh key chunk of letters, digits, '_' and '-' (no '/', '*', '$')."""


def check_robot(robot: str) -> str:
    """``robot`` if it is a valid robot id (:data:`ROBOT_ID`), else ValueError naming it."""
    if not ROBOT_ID.fullmatch(robot):
        raise ValueError(f"robot id {robot!r}: must be 1-64 letters, digits, '_' or '-' (one key chunk)")
    return robot


def key(robot: str, topic: str) -> str:
    return f"econav/{check_robot(robot)}/{topic}"


def zenoh_config(listen: list[str] | None = None, connect: list[str] | None = None) -> Any:
    """A peer configuration with scouting off and only the given loopback endpoints."""
    import zenoh

    for ep in (listen or []) + (connect or []):
        if not ep.startswith(("tcp/127.0.0.1:", "tcp/localhost:", "tcp/[::1]:")):
            raise ValueError(f"zenoh endpoint {ep!r} is not a loopback TCP endpoint")
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen or []))
    c.insert_json5("connect/endpoints", json.dumps(connect or []))
    return c


def split(telemetry: dict[str, Any]) -> dict[str, Any]:
    """One cycle's telemetry dict -> payload per topic; every object payload carries ``cycle``."""
    parts = {
        "status": {k: telemetry.get(k) for k in ("cycle", "t", "status", "reason", "goal", "goal_distance")},
        "pose": telemetry.get("pose"),
        "sensors": telemetry.get("sensors"),
        "state": telemetry.get("state"),
        "policy": telemetry.get("policy"),
        "command": telemetry.get("command"),
        "energy": telemetry.get("energy"),
        "loop": telemetry.get("loop"),
        "navigation": telemetry.get("navigation"),
    }
    k = telemetry.get("cycle")
    return {
        t: ({"cycle": k, **v} if isinstance(v, dict) else {"cycle": k, "value": v}) for t, v in parts.items()
    }


class Telemetry:
    """Non-blocking publisher (see the module docstring)."""

    def __init__(
        self,
        robot: str = DEFAULT_ROBOT,
        listen: str | None = DEFAULT_ENDPOINT,
        connect: str | None = None,
        every: int = 1,
    ) -> None:
        import zenoh

        self.robot = robot
        self.every = max(1, every)
        self.dropped = 0
        self.published = 0
        self.bad_goals = 0
        """Goal payloads refused (:func:`parse_goal`)."""
        self._goal_sub: Any = None
        self._queue: queue.Queue[dict[str, Any] | None] = queue.Queue(maxsize=QUEUE_CYCLES)
        self.session = zenoh.open(zenoh_config([listen] if listen else None, [connect] if connect else None))
        self._pubs = {t: self.session.declare_publisher(key(robot, t)) for t in TOPICS}
        self._n = 0
        self._thread = threading.Thread(target=self._worker, name="econav-telemetry", daemon=True)
        self._thread.start()

    def on_goal(self, callback: Callable[[float, float], None]) -> None:
        """Call ``callback(x, y)`` [m] for each valid goal on econav/<robot>/goal (Zenoh's thread);
        an invalid payload is counted in ``bad_goals`` and logged."""

        def on_sample(sample: Any) -> None:
            try:
                goal = parse_goal(sample.payload.to_bytes())
            except ValueError as e:
                self.bad_goals += 1
                log.warning("ignored a goal on %s: %s", key(self.robot, GOAL_TOPIC), e)
                return
            callback(*goal)

        self._goal_sub = self.session.declare_subscriber(key(self.robot, GOAL_TOPIC), on_sample)

    def publish(self, telemetry: dict[str, Any]) -> None:
        self._n += 1
        if self._n % self.every:
            return
        try:
            self._queue.put_nowait(telemetry)
        except queue.Full:
            self.dropped += 1
            try:
                self._queue.get_nowait()
                self._queue.put_nowait(telemetry)
            except (queue.Empty, queue.Full):
                pass

    def _worker(self) -> None:
        while (item := self._queue.get()) is not None:
            try:
                for topic, payload in split(item).items():
                    self._pubs[topic].put(json_dumps(payload))
                self.published += 1
            except Exception as e:  # a broken session must not kill the controller
                log.warning("telemetry publish failed: %s", e)

    def close(self) -> None:
        with contextlib.suppress(queue.Full):
            self._queue.put(None, timeout=1.0)
        self._thread.join(timeout=2.0)
        self.session.close()  # type: ignore[no-untyped-call]


def parse_goal(payload: bytes) -> tuple[float, float]:
    """A goal payload, ``{"x": X, "y": Y}`` in UTF-8 JSON [m], as (x, y); ValueError naming the fault."""
    if len(payload) > MAX_GOAL_BYTES:
        raise ValueError(f"payload of {len(payload)} bytes; a goal is at most {MAX_GOAL_BYTES}")

    def unique(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        keys = [k for k, _ in pairs]
        if len(set(keys)) != len(keys):
            raise ValueError(f"a key appears twice in {keys}")
        return dict(pairs)

    try:
        doc = json.loads(payload.decode("utf-8"), object_pairs_hook=unique)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"not UTF-8 JSON ({e})") from None
    if not isinstance(doc, dict) or set(doc) != {"x", "y"}:
        raise ValueError('a goal is {"x": X, "y": Y} in metres')
    x, y = doc["x"], doc["y"]
    for name, v in (("x", x), ("y", y)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"goal {name} must be a finite number, got {v!r}")
    return float(x), float(y)


def subscribe(
    robot: str,
    callback: Callable[[str, dict[str, Any]], None],
    connect: str | None = None,
    listen: str | None = None,
    topics: str = "**",
) -> tuple[Any, Any]:
    """Connect to a controller's telemetry; callback(topic, payload) per sample of ``topics``
    (a key expression below econav/<robot>/, every topic by default).

    Returns (session, subscriber); close the session when done."""
    import zenoh

    check_robot(robot)
    session = zenoh.open(zenoh_config([listen] if listen else None, [connect] if connect else None))
    prefix = f"econav/{robot}/"

    def on_sample(sample: Any) -> None:
        k = str(sample.key_expr)
        try:
            payload = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        callback(k.removeprefix(prefix), payload)

    sub = session.declare_subscriber(f"econav/{robot}/{topics}", on_sample)
    return session, sub
