"""Where a viewer finds a drive's telemetry, and how it attaches without disturbing it.

A drive's recorder (``econav demo``, ``econav sil``) listens on :data:`DEFAULT_ENDPOINT`
(tcp/127.0.0.1:7447, where a lone ``econav run`` listens too) when that port is free, else on a
free port, and prints which (:func:`watch_line`), so ``econav telemetry`` and ``econav view``
attach to a running demo without flags. The controller connects to the recorder.

A viewer's session is a Zenoh *client*: the peer it connects to routes every sample of its other
peers (the controller) to it. Two *peers* connected to one peer see nothing of each other's
samples (with scouting off they never meet; the peer in the middle routes only for its clients):
a viewer opened as a peer beside the controller saw nothing. Still loopback only, scouting off.
A client cannot open before its peer listens, so :func:`open_client` retries until it does; once
open, it reconnects by itself to the next drive on the same endpoint.
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable
from typing import Any, Final

from econav.controller.telemetry import DEFAULT_ENDPOINT, zenoh_config

RETRY_S: Final = 0.5
"""Wait between a viewer's attempts to reach its endpoint [s]."""


def endpoint_of(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def listen_candidates() -> list[str]:
    """The endpoints a recorder tries, in order: the default, then a free port."""
    return [DEFAULT_ENDPOINT, endpoint_of(free_port())]


def check_viewer_target(robot: str, connect: str) -> None:
    """A viewer's --robot and --connect (``econav view``, ``econav telemetry``): CommandError
    naming the flag at fault."""
    from econav.controller.telemetry import check_robot
    from econav.errors import CommandError

    try:
        check_robot(robot)
    except ValueError as e:
        raise CommandError(f"--robot: {e}") from None
    if not connect.startswith(("tcp/127.0.0.1:", "tcp/localhost:", "tcp/[::1]:")):
        raise CommandError(f"--connect {connect!r}: a loopback TCP endpoint, e.g. tcp/127.0.0.1:7447")


def watch_line(endpoint: str, robot: str = "rover1") -> str:
    """The line a drive prints so that a user can watch it."""
    flags = "" if endpoint == DEFAULT_ENDPOINT else f" --connect {endpoint}"
    if robot != "rover1":
        flags += f" --robot {robot}"
    return (
        f"telemetry on {endpoint}: watch it with `econav view{flags}` (browser) or `econav telemetry{flags}`"
    )


def client_config(connect: str) -> Any:
    """A Zenoh client configuration that reaches only ``connect`` (loopback, scouting off)."""
    c = zenoh_config(connect=[connect])
    c.insert_json5("mode", json.dumps("client"))
    return c


def open_client(
    connect: str,
    timeout_s: float | None = None,
    waiting: Callable[[], None] | None = None,
    stop: Callable[[], bool] = lambda: False,
) -> Any:
    """A Zenoh client session on ``connect``, retried every :data:`RETRY_S` until the endpoint
    answers; ``waiting()`` is called once, when the first attempt fails. Raises TimeoutError after
    ``timeout_s`` (None: never) or when ``stop()`` becomes true."""
    import zenoh

    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    told = False
    while True:
        try:
            return zenoh.open(client_config(connect))
        except zenoh.ZError:
            if not told and waiting is not None:
                waiting()
            told = True
        if stop() or (deadline is not None and time.monotonic() >= deadline):
            raise TimeoutError(f"nothing answers on {connect}")
        time.sleep(RETRY_S)


def subscribe_on(session: Any, robot: str, callback: Callable[[str, dict[str, Any]], None]) -> Any:
    """callback(topic, payload) for each JSON object sample below econav/<robot>/ on an open
    session (a client's); returns the subscriber."""
    prefix = f"econav/{robot}/"

    def on_sample(sample: Any) -> None:
        try:
            payload = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if isinstance(payload, dict):
            callback(str(sample.key_expr).removeprefix(prefix), payload)

    return session.declare_subscriber(f"{prefix}**", on_sample)
