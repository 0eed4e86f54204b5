"""CAN bus options shared by every command that joins the bus (``econav sim``, ``econav run``).

With none of the flags, python-can's own configuration applies (``CAN_INTERFACE``,
``CAN_CHANNEL``, ``CAN_CONFIG``, ``can.rc``); when that names no interface either, the
loopback hub (:mod:`econav.protocol.bus`: 127.0.0.1:29536, channel vcan0). On Linux with vcan
(``ip link add dev vcan0 type vcan && ip link set up vcan0``) use
``--can-interface socketcan --can-channel vcan0``.
"""

from __future__ import annotations

import argparse
import contextlib
from typing import Any

from econav.protocol.bus import CHANNEL, HUB_HOST, HUB_INTERFACE, HUB_PORT, LOOPBACK_HOSTS


def add_can_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("CAN bus (default: python-can's configuration, else the loopback hub)")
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


def _parse_value(text: str) -> Any:
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def open_bus(args: argparse.Namespace) -> Any:
    """Open the bus the flags name; a clear CommandError when it cannot be reached."""
    import can

    from econav.errors import CommandError

    try:
        config = bus_config(args)
    except ValueError as e:
        raise CommandError(str(e)) from e
    where = ", ".join(f"{k}={v}" for k, v in config.items())
    if config.get("interface") == "socketcand":
        # python-can retries a refused connection for 10 s; find out at once
        import socket

        try:
            socket.create_connection((config["host"], int(config["port"])), timeout=2.0).close()
        except OSError as e:
            raise CommandError(f"cannot open the CAN bus ({where}): {e} (is `econav bus` running?)") from e
    try:
        return can.Bus(**config)
    except (can.CanError, OSError, ValueError, TypeError) as e:
        hint = " (is `econav bus` running?)" if config.get("interface") == "socketcand" else ""
        raise CommandError(f"cannot open the CAN bus ({where}): {e}{hint}") from e
