"""Where the CAN bus is: the loopback hub's address and channel, declared once.

Without kernel CAN the bus is a hub that speaks the socketcand ASCII protocol on loopback
(DESIGN.md, "The CAN bus without kernel CAN"); python-can's stock ``socketcand`` interface
connects to it. On Linux with the vcan module the same channel name is a SocketCAN interface.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Final

if TYPE_CHECKING:
    import can

HUB_HOST: Final[str] = "127.0.0.1"
"""The loopback hub's address: loopback only, never another host."""

HUB_PORT: Final[int] = 29536
"""The loopback hub's TCP port (socketcand's registered port)."""

CHANNEL: Final[str] = "vcan0"
"""The bus's channel: the hub's one channel, and the SocketCAN interface on Linux."""

HUB_INTERFACE: Final[str] = "socketcand"
"""python-can's interface name for the hub."""

LOOPBACK_HOSTS: Final[tuple[str, ...]] = ("127.0.0.1", "::1", "localhost")
"""Hosts a socketcand client may name: the network rule allows loopback only."""


def hub_client(port: int = HUB_PORT, channel: str = CHANNEL) -> can.BusABC:
    """python-can's stock socketcand client of the loopback hub on ``HUB_HOST``:``port``."""
    import can

    return can.Bus(interface=HUB_INTERFACE, host=HUB_HOST, port=port, channel=channel, tcp_tune=True)
