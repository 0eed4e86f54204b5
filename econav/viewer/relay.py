"""The live relay behind ``econav view``: a drive's Zenoh telemetry in, the Foxglove WebSocket
protocol out (the channels and schemas of the recording, :mod:`econav.viewer.scene`), and what
the web page needs to draw the drive so far (:class:`History`).

It runs in its own process, a Zenoh client of the recorder or the controller
(:mod:`econav.viewer.endpoint`): Zenoh delivers it samples best effort and never waits for it, so
however slow it or its browsers are, the controller's loop does not notice. The SDK's server
keeps a bounded queue per client and drops the oldest message for a slow one.

Foxglove shows a message only to a client subscribed when it was sent; the world, the rover's
model and the routes are sent once, so each is kept and sent again when a client subscribes to
its channel.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Final

from foxglove.websocket import ServerListener

from econav.viewer.scene import Message, Scene, channel_specs, sim_ns
from econav.viewer.world import TRUTH_TOPIC, WORLD_TOPIC, WorldView

log = logging.getLogger("econav.view")

KEPT: Final = (
    "/rover/model",
    "/world/terrain",
    "/world/heights",
    "/route/oracle",
    "/route/planned",
    "/route/driven",
)
"""Channels whose last message a newly subscribed client is sent."""
WORLD_RETRY_S: Final = 2.0
"""How often the relay asks for the world while it has none, or one without the oracle's route [s]."""
ORACLE_WAIT_S: Final = 30.0
"""How long the relay asks again for a world whose oracle's route is not planned yet [s] (a goal
with no route never gets one)."""
ENERGY_EVERY: Final = 5
"""Cycles between the energy samples the page's history keeps (0.1 s)."""
HISTORY_POINTS: Final = 20_000
"""Most points each of the page's histories keeps (the trails are thinned, the energy too)."""
NEW_RUN_CYCLES: Final = 50
"""A status cycle this far below the last one means a new drive started on the endpoint."""


@dataclass
class History:
    """The drive so far, for a page that opens in the middle of it (``/history.json``)."""

    trail: list[tuple[float, float]] = field(default_factory=list)
    """The estimated path [m], a point every 5 cm."""
    truth: list[tuple[float, float]] = field(default_factory=list)
    """The true path [m] (SIL only)."""
    energy: list[tuple[float, float, float]] = field(default_factory=list)
    """(t [s], ECEM [u], battery [J]) every 0.1 s."""
    events: list[tuple[float, str, str]] = field(default_factory=list)
    """(t [s], status, reason) at each change."""
    latest: dict[str, Any] = field(default_factory=dict)
    """The latest payload of each topic."""

    def to_json(self) -> str:
        return json.dumps(
            {"trail": self.trail, "truth": self.truth, "energy": self.energy, "events": self.events,
             "latest": self.latest},
            allow_nan=False,
        )  # fmt: skip


def _append(points: list[Any], p: Any) -> None:
    points.append(p)
    if len(points) > HISTORY_POINTS:
        del points[1::2]  # keep the whole path, half as dense


class Relay:
    """Zenoh samples -> the Foxglove WebSocket server on ``host:port`` (0: any free port) and the
    page's :class:`History`. ``world``: the terrain to draw when no recorder serves one."""

    def __init__(
        self, robot: str, host: str = "127.0.0.1", port: int = 8765, world: WorldView | None = None
    ) -> None:
        import foxglove
        from foxglove.websocket import Capability

        self.robot = robot
        self._fallback_world = world
        self._lock = threading.RLock()
        self._ctx = foxglove.Context()
        self._channels = {
            s.topic: foxglove.Channel(
                s.topic,
                schema=foxglove.Schema(name=s.schema_name, encoding=s.schema_encoding, data=s.schema),
                message_encoding=s.encoding,
                context=self._ctx,
            )
            for s in channel_specs(robot)
        }
        self._kept: dict[str, tuple[int, bytes]] = {}
        self._resend: queue.Queue[str | None] = queue.Queue()
        self.server = foxglove.start_server(
            name="econav",
            host=host,
            port=port,
            capabilities=[Capability.Time],
            server_listener=_Listener(self._resend),
            context=self._ctx,
        )
        self._sender = threading.Thread(target=self._resend_kept, name="econav-view-resend", daemon=True)
        self._sender.start()
        self.samples = 0
        self.world: WorldView | None = None
        self.history = History()
        self._scene = Scene(robot, None)
        self._last_cycle = -1
        self._session: Any = None
        self._world_asked = 0.0
        self._world_since = time.monotonic()
        self._set_world(world)

    @property
    def port(self) -> int:
        return int(self.server.port)

    # ---- Zenoh in ----------------------------------------------------------------------------
    def attach(self, session: Any) -> None:
        """Subscribe to the robot's telemetry on an open Zenoh session (a client's)."""
        from econav.viewer.endpoint import subscribe_on

        self._session = session
        self._sub = subscribe_on(session, self.robot, self.on_sample)
        self.ask_world()

    def ask_world(self) -> None:
        """Ask the recorder for the drive's world (econav/<robot>/sil/world); the answer comes
        on Zenoh's thread."""
        if self._session is None:
            return
        self._world_asked = time.monotonic()

        def on_reply(reply: Any) -> None:
            try:
                w = WorldView.from_json(reply.ok.payload.to_bytes())
            except (ValueError, AttributeError) as e:
                log.warning("ignored a world answer: %s", e)
                return
            with self._lock:
                if self.world is None or w.run != self.world.run or (w.oracle and not self.world.oracle):
                    self._set_world(w)

        try:
            self._session.get(f"econav/{self.robot}/{WORLD_TOPIC}", on_reply, timeout=5.0)
        except Exception as e:  # zenoh's own errors: a closing session
            log.warning("cannot ask for the world: %s", e)

    def tick(self) -> None:
        """Periodic work (the command's loop calls it): ask again for a world not had yet."""
        w, now = self.world, time.monotonic()
        no_oracle = w is not None and not w.oracle and now - self._world_since < ORACLE_WAIT_S
        wanted = w is None or w is self._fallback_world or no_oracle
        if wanted and now - self._world_asked >= WORLD_RETRY_S:
            self.ask_world()

    def on_sample(self, topic: str, payload: dict[str, Any]) -> None:
        """One telemetry sample (``topic`` below econav/<robot>/)."""
        with self._lock:
            k = payload.get("cycle")
            if topic == "status" and isinstance(k, int):
                if k < self._last_cycle - NEW_RUN_CYCLES:
                    self._new_run()
                self._last_cycle = max(self._last_cycle, k)
                self.server.broadcast_time(sim_ns(k))
            if topic == TRUTH_TOPIC:
                try:
                    msgs = self._scene.truth(payload)
                except (KeyError, TypeError):
                    return
            else:
                msgs = self._scene.telemetry(topic, payload)
            self._log(msgs)
            self._remember(topic, payload)
            self.samples += 1

    # ---- out ---------------------------------------------------------------------------------
    def _log(self, msgs: list[Message]) -> None:
        for topic, ns, data in msgs:
            ch = self._channels.get(topic)
            if ch is None:
                continue
            if topic in KEPT:
                self._kept[topic] = (ns, data)
            ch.log(data, log_time=ns)

    def _resend_kept(self) -> None:
        while (topic := self._resend.get()) is not None:
            time.sleep(0.2)  # the subscription is in place by then
            with self._lock:
                kept = self._kept.get(topic)
                if kept is not None:
                    self._channels[topic].log(kept[1], log_time=kept[0])

    def _set_world(self, w: WorldView | None) -> None:
        with self._lock:
            if w is None or self.world is None or w.run != self.world.run:
                self._world_since = time.monotonic()
            self.world = w
            self._scene.world = w
            if w is not None:
                log.info("world: %s", w.name)
            self._log(self._scene.static())

    def _new_run(self) -> None:
        self.history = History()
        self._scene = Scene(self.robot, self._fallback_world)
        self.world = self._fallback_world
        self._last_cycle = -1
        self._kept.clear()
        self.server.clear_session()
        self._log(self._scene.static())
        threading.Thread(target=self.ask_world, daemon=True).start()

    def _remember(self, topic: str, p: dict[str, Any]) -> None:
        h = self.history
        h.latest[topic] = p
        k = p.get("cycle")
        if topic == "pose" and self._scene.trails["estimated"][-1:] != h.trail[-1:]:
            _append(h.trail, self._scene.trails["estimated"][-1])
        elif topic == TRUTH_TOPIC and self._scene.trails["truth"][-1:] != h.truth[-1:]:
            _append(h.truth, self._scene.trails["truth"][-1])
        elif topic == "energy" and isinstance(k, int) and k % ENERGY_EVERY == 0:
            e, b = p.get("estimated"), p.get("battery_j")
            if isinstance(e, int | float) and isinstance(b, int | float) and math.isfinite(e + b):
                _append(h.energy, (round(sim_ns(k) / 1e9, 3), e, b))
        elif topic == "status":
            now = (str(p.get("status")), str(p.get("reason") or ""))
            if not h.events or h.events[-1][1:] != now:
                _append(h.events, (round(sim_ns(k) / 1e9, 3) if isinstance(k, int) else 0.0, *now))

    def history_json(self) -> str:
        with self._lock:
            return self.history.to_json()

    def close(self) -> None:
        self._resend.put(None)
        self._sender.join(timeout=2.0)
        self.server.stop()


class _Listener(ServerListener):
    """Queues the channel of each new subscription for :meth:`Relay._resend_kept`."""

    def __init__(self, resend: queue.Queue[str | None]) -> None:
        self._resend = resend

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic in KEPT:
            self._resend.put(channel.topic)
