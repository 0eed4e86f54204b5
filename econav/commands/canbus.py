"""CAN bus options shared by every command that joins the bus (``econav sim``, ``econav run``)
and by those that start a drive (``econav demo``, ``econav sil``).

With none of the flags, python-can's own configuration applies (``CAN_INTERFACE``,
``CAN_CHANNEL``, ``CAN_CONFIG``, ``can.rc``); when that names no interface either, the
loopback hub (:mod:`econav.protocol.bus`: 127.0.0.1:29536, channel vcan0). On Linux with vcan
(``ip link add dev vcan0 type vcan && ip link set up vcan0``) use
``--can-interface socketcan --can-channel vcan0``. ``econav demo`` and ``econav sil`` start
their own hub unless a flag names a bus (:func:`explicit_bus_config`); then they start none
and pass the same flags to the controller and the sim (:func:`bus_arguments`).

A SocketCAN socket's receive buffer is raised to :data:`SOCKETCAN_RCVBUF`: a reader that
falls behind a burst loses what its buffer cannot hold.
"""

from __future__ import annotations

import argparse
import contextlib
from typing import Any

from econav.protocol.bus import CHANNEL, HUB_HOST, HUB_INTERFACE, HUB_PORT, LOOPBACK_HOSTS

SOCKETCAN_RCVBUF = 4 << 20
"""Receive buffer asked of each SocketCAN socket [bytes]; the kernel doubles it for its
bookkeeping and charges each classic frame ~770 bytes of it, so ~10,900 frames can wait (the
kernel's default, 212,992, holds ~270). Capped by net.core.rmem_max unless the process may
force it (CAP_NET_ADMIN)."""

CAN_FLAGS = ("can_interface", "can_channel", "can_host", "can_port", "can_option")
"""The attributes :func:`add_can_arguments` adds to the parsed arguments."""


def add_can_arguments(
    p: argparse.ArgumentParser,
    title: str = "CAN bus (default: python-can's configuration, else the loopback hub)",
) -> None:
    g = p.add_argument_group(title)
    g.add_argument("--can-interface", help="python-can interface, e.g. socketcand or socketcan")
    g.add_argument("--can-channel", help="channel, e.g. vcan0")
    g.add_argument("--can-host", help="socketcand host (loopback only here)")
    g.add_argument("--can-port", type=int, help="socketcand port")
    g.add_argument(
        "--can-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra keyword for the interface (repeatable), e.g. --can-option bitrate=500000",
    )


def bus_config(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments for ``can.Bus`` that the flags (or python-can's config) ask for.

    Raises:
        ValueError: a malformed --can-option.
    """
    import can.util

    explicit: dict[str, Any] = {}
    for flag, key in (("can_interface", "interface"), ("can_channel", "channel"), ("can_host", "host")):
        if getattr(args, flag, None):
            explicit[key] = getattr(args, flag)
    if getattr(args, "can_port", None) is not None:
        if not 1 <= args.can_port <= 65535:
            raise ValueError(f"--can-port must be a TCP port in [1, 65535], got {args.can_port}")
        explicit["port"] = args.can_port
    for item in getattr(args, "can_option", []) or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--can-option must be KEY=VALUE, got {item!r}")
        explicit[key] = _parse_value(value)
    config: dict[str, Any] = {"interface": HUB_INTERFACE, "channel": CHANNEL}
    if not explicit:
        with contextlib.suppress(can.CanInterfaceNotImplementedError):  # nothing configured: the hub
            config = dict(can.util.load_config())
    config.update(explicit)
    if config.get("interface") == "socketcand":
        for key, default in (("host", HUB_HOST), ("port", HUB_PORT), ("channel", CHANNEL)):
            if config.get(key) is None:  # python-can's config reports unset keys as None
                config[key] = default
        config.setdefault("tcp_tune", True)  # TCP_NODELAY: without it Nagle adds ~40 ms per frame
        if config["host"] not in LOOPBACK_HOSTS:
            raise ValueError(
                f"--can-host {config['host']}: econav talks to a socketcand hub on loopback only "
                f"({', '.join(LOOPBACK_HOSTS)})"
            )
    return config


def explicit_bus_config(args: argparse.Namespace) -> dict[str, Any] | None:
    """The bus the flags name, or None when none was given (a drive then starts its own hub;
    python-can's own configuration is not consulted for that).

    Raises:
        ValueError: a malformed flag.
    """
    if not any(getattr(args, flag, None) not in (None, []) for flag in CAN_FLAGS):
        return None
    return bus_config(args)


def bus_arguments(config: dict[str, Any]) -> list[str]:
    """The command-line flags that name ``config`` (what bus_config returns) for a child process."""
    out: list[str] = []
    flags = {
        "interface": "--can-interface",
        "channel": "--can-channel",
        "host": "--can-host",
        "port": "--can-port",
    }
    for key, value in config.items():
        if value is None:
            continue
        if key in flags:
            out += [flags[key], str(value)]
        else:
            text = str(value).lower() if isinstance(value, bool) else str(value)
            out += ["--can-option", f"{key}={text}"]
    return out


def describe(config: dict[str, Any]) -> str:
    """One line naming a bus config, e.g. ``socketcan vcan0``."""
    where = f" {config['host']}:{config['port']}" if config.get("interface") == HUB_INTERFACE else ""
    return f"{config.get('interface')} {config.get('channel')}{where}"


def _parse_value(text: str) -> Any:
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def open_bus(args: argparse.Namespace) -> Any:
    """Open the bus the flags name; a clear CommandError when it cannot be reached."""
    from econav.errors import CommandError

    try:
        config = bus_config(args)
    except ValueError as e:
        raise CommandError(str(e)) from e
    return open_config(config)


def open_config(config: dict[str, Any]) -> Any:
    """``can.Bus(**config)`` (a SocketCAN socket's receive buffer raised); a clear CommandError
    when it cannot be reached."""
    import can

    from econav.errors import CommandError

    where = ", ".join(f"{k}={v}" for k, v in config.items())
    if config.get("interface") == "socketcand":
        # python-can retries a refused connection for 10 s; find out at once
        import socket

        try:
            socket.create_connection((config["host"], int(config["port"])), timeout=2.0).close()
        except OSError as e:
            raise CommandError(f"cannot open the CAN bus ({where}): {e} (is `econav bus` running?)") from e
    try:
        bus = can.Bus(**config)
    except (can.CanError, OSError, ValueError, TypeError) as e:
        hint = " (is `econav bus` running?)" if config.get("interface") == "socketcand" else ""
        if config.get("interface") == "socketcan":
            channel = config.get("channel")
            hint = f" (is {channel} up? `ip link add dev {channel} type vcan && ip link set up {channel}`)"
        raise CommandError(f"cannot open the CAN bus ({where}): {e}{hint}") from e
    raise_rcvbuf(bus)
    return bus


def raise_rcvbuf(bus: Any, size: int = SOCKETCAN_RCVBUF) -> int | None:
    """Ask ``size`` bytes of receive buffer for a SocketCAN bus's socket (SO_RCVBUFFORCE where
    permitted, else SO_RCVBUF up to rmem_max); the size granted, None for other interfaces."""
    import socket

    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket) or sock.family != getattr(socket, "AF_CAN", None):
        return None
    force = getattr(socket, "SO_RCVBUFFORCE", 33)
    try:
        sock.setsockopt(socket.SOL_SOCKET, force, size)
    except OSError:  # not CAP_NET_ADMIN: as far as rmem_max allows
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
