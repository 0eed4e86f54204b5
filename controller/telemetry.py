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

Connection (DESIGN.md): peer mode, multicast and gossip scouting off, explicit endpoints. The
controller *listens* on ``tcp/127.0.0.1:7447`` by default and viewers (``econav telemetry``)
*connect* to it; a recorder that must miss nothing (``econav demo``) listens first and the
controller connects to it (``econav run --telemetry-connect``). Nothing else is ever reached.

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
