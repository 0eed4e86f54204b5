"""A loopback CAN hub that speaks the socketcand ASCII protocol (DESIGN.md, "The CAN bus").

python-can's stock ``socketcand`` interface connects to it; every frame a client sends goes
to every *other* client in raw mode on the same channel, stamped with the hub's clock.

Protocol (each reply its own write, as python-can compares one read exactly):

    server: < hi >
    client: < open vcan0 >          server: < ok >
    client: < rawmode >             server: < ok >
    client: < send 123 4 11 22 33 44 >
    server (to the others): < frame 123 1234.567890 11223344 >

Three hex digits are a standard id, eight an extended one. A client receives frames from
RAW_MODE_DELAY_S (50 ms) after its rawmode reply, so that reply arrives alone, as python-can
requires; it may send at once. The hub binds 127.0.0.1 only and
never sends socketcand's UDP beacon. Faults for tests (drop, delay, corrupt) are decided per
frame from one seeded generator, so a run with one seed and one frame order repeats exactly.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import re
import signal
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from econav.errors import ProtocolError
from econav.protocol.bus import HUB_HOST, HUB_PORT, LOOPBACK_HOSTS

log = logging.getLogger("econav.bus")

MAX_TOKEN = 256
"""Longest command accepted between < and > [characters]."""
RAW_MODE_DELAY_S = 0.05
"""Pause between the rawmode reply and the first frame forwarded to that client [s]."""
MAX_CLIENT_BACKLOG = 1 << 20
"""Unsent bytes queued for one client before the hub drops its frames [bytes]."""


@dataclass(frozen=True)
class Faults:
    """Fault injection applied to every frame the hub forwards."""

    drop: float = 0.0
    """Probability a frame is not delivered to anyone [0..1]."""
    delay_ms: float = 0.0
    """Extra delivery delay [ms]."""
    corrupt: float = 0.0
    """Probability one random bit of the payload is flipped [0..1]."""
    burst_every_s: float = 0.0
    """With > 0 the delay applies only in bursts: the first ``burst_s`` of every ``burst_every_s``
    seconds of the hub's clock, counted from its start [s]."""
    burst_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        if not self.delay_ms >= 0.0:
            raise ValueError(f"delay must be >= 0 ms, got {self.delay_ms}")
        if self.burst_every_s < 0 or self.burst_s < 0 or self.burst_s > self.burst_every_s:
            raise ValueError(
                f"delay bursts need 0 <= length <= period, got {self.burst_s} in {self.burst_every_s}"
            )


@dataclass
class HubStats:
    """Counters of the hub, printed by its status line."""

    clients: int = 0
    frames_in: int = 0
    deliveries: int = 0
    dropped: int = 0
    corrupted: int = 0
    bad_commands: int = 0
    backlog_drops: int = 0

    def line(self, elapsed: float) -> str:
        rate = self.frames_in / elapsed if elapsed > 0 else 0.0
        return (
            f"clients {self.clients}  frames in {self.frames_in} ({rate:.0f}/s)  "
            f"delivered {self.deliveries}  dropped {self.dropped}  corrupted {self.corrupted}  "
            f"bad commands {self.bad_commands}  backlog drops {self.backlog_drops}"
        )


_ID = re.compile(r"[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8}")
_HEX = re.compile(r"[0-9A-Fa-f]{1,2}")


def parse_send(token: str) -> tuple[int, bool, bytes]:
    """``< send ID DLC B... >`` -> (arbitration id, extended, data). Raises ProtocolError.

    The id is 3 hex digits (standard) or 8 (extended); DLC and bytes are 1-2 hex digits.
    """
    parts = token[1:-1].split()
    if len(parts) < 3 or parts[0] != "send":
        raise ProtocolError(f"not a send command: {token!r}")
    id_text, dlc_text, data_text = parts[1], parts[2], parts[3:]
    if not _ID.fullmatch(id_text) or not all(_HEX.fullmatch(x) for x in (dlc_text, *data_text)):
        raise ProtocolError(f"bad number in {token!r}")
    can_id = int(id_text, 16)
    dlc = int(dlc_text, 16)
    data = bytes(int(b, 16) for b in data_text)
    extended = len(id_text) > 3
    if can_id > (0x1FFFFFFF if extended else 0x7FF):
        raise ProtocolError(f"id {id_text} out of range")
    if not 0 <= dlc <= 8 or dlc != len(data):
        raise ProtocolError(f"dlc {dlc_text} does not match {len(data)} data bytes")
    return can_id, extended, data


def format_frame(can_id: int, extended: bool, data: bytes, stamp: float) -> bytes:
    """The ``< frame ... >`` line a client receives."""
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    return f"< frame {ident} {stamp:.6f} {data.hex().upper()} >".encode("ascii")


@dataclass(eq=False)
class _Client:
    writer: asyncio.StreamWriter
    peer: str
    channel: str | None = None
    raw: bool = False
    """In raw mode: may send frames."""
    receiving: bool = False
    """Gets frames: set RAW_MODE_DELAY_S after the rawmode reply."""


@dataclass
class CanHub:
    """The hub. ``await hub.serve()`` runs it until :meth:`stop` or ``max_seconds``."""

    host: str = HUB_HOST
    port: int = HUB_PORT
    faults: Faults = field(default_factory=Faults)
    log_file: str | None = None
    clock: Callable[[], float] = time.time
    stats: HubStats = field(default_factory=HubStats)

    def __post_init__(self) -> None:
        if self.host not in LOOPBACK_HOSTS:
            raise ValueError(f"the hub binds loopback only, not {self.host!r}")
        self._clients: set[_Client] = set()
        self._rng = random.Random(self.faults.seed)
        self._t0 = self.clock()
        self._logger: can.Listener | None = None
        self._server: asyncio.Server | None = None
        self._stopped = asyncio.Event()
        self.bound_port: int | None = None

    async def serve(self, max_seconds: float | None = None, status_every: float | None = None) -> None:
        """Listen until stopped. ``max_seconds`` makes the hub stop by itself (tests use it)."""
        if self.log_file:
            self._logger = can.Logger(self.log_file)
        self._server = await asyncio.start_server(self._handle, self.host, self.port)
        sock = self._server.sockets[0]
        self.bound_port = sock.getsockname()[1]
        log.info("econav bus listening on %s:%d", self.host, self.bound_port)
        start = time.monotonic()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, self.stop)  # stop cleanly: the log is closed, not cut
        tasks = [asyncio.create_task(self._flush_log())]
        if status_every:
            tasks.append(asyncio.create_task(self._status(status_every, start)))
        try:
            if max_seconds is None:
                await self._stopped.wait()
            else:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stopped.wait(), max_seconds)
        finally:
            for t in tasks:
                t.cancel()
            self._server.close()
            for c in list(self._clients):
                c.writer.close()
            with contextlib.suppress(Exception):
                await self._server.wait_closed()
            if self._logger is not None:
                self._logger.stop()
            log.info("econav bus stopped: %s", self.stats.line(time.monotonic() - start))

    def stop(self) -> None:
        self._stopped.set()

    async def _flush_log(self) -> None:
        """Flush the traffic log twice a second, so a killed hub loses at most 0.5 s of it."""
        while True:
            await asyncio.sleep(0.5)
            file = getattr(self._logger, "file", None)
            if file is not None and hasattr(file, "flush"):
                with contextlib.suppress(ValueError):
                    file.flush()

    async def _status(self, every: float, start: float) -> None:
        while True:
            await asyncio.sleep(every)
            log.info("%s", self.stats.line(time.monotonic() - start))

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(writer, str(writer.get_extra_info("peername")))
        self._clients.add(client)
        self.stats.clients = len(self._clients)
        buffer = b""
        try:
            writer.write(b"< hi >")
            while True:
                chunk = await reader.read(65536)
                if not chunk:
                    break
                buffer += chunk
                while True:
                    start = buffer.find(b"<")
                    if start < 0:
                        buffer = b""
                        break
                    end = buffer.find(b">", start)
                    if end < 0:
                        if len(buffer) - start > MAX_TOKEN:
                            self.stats.bad_commands += 1
                            buffer = b""
                        else:
                            buffer = buffer[start:]
                        break
                    token = buffer[start : end + 1].decode("ascii", "replace")
                    buffer = buffer[end + 1 :]
                    self._command(client, token)
        except (ConnectionError, asyncio.IncompleteReadError, asyncio.CancelledError):
            pass  # the client left, or the hub is shutting down
        finally:
            self._clients.discard(client)
            self.stats.clients = len(self._clients)
            writer.close()

    def _command(self, client: _Client, token: str) -> None:
        words = token[1:-1].split()
        if not words:
            self.stats.bad_commands += 1
            return
        verb = words[0]
        if verb == "open" and len(words) == 2:
            client.channel = words[1]
            client.writer.write(b"< ok >")
        elif verb == "rawmode" and client.channel is not None:
            client.raw = True
            client.writer.write(b"< ok >")
            # python-can compares its next read with "< ok >" exactly: let that read happen
            # before any frame can follow the reply into the same TCP segment
            asyncio.get_running_loop().call_later(RAW_MODE_DELAY_S, setattr, client, "receiving", True)
        elif verb == "send" and client.raw:
            try:
                can_id, extended, data = parse_send(token)
            except ProtocolError as e:
                self.stats.bad_commands += 1
                log.debug("client %s: %s", client.peer, e)
                return
            self._forward(client, can_id, extended, data)
        elif verb == "echo":
            client.writer.write(b"< echo >")
        else:
            self.stats.bad_commands += 1
            if not client.raw:  # in raw mode python-can would read an error reply as a frame
                client.writer.write(b"< error unknown or out-of-order command >")

    def _forward(self, sender: _Client, can_id: int, extended: bool, data: bytes) -> None:
        self.stats.frames_in += 1
        f = self.faults
        if f.drop and self._rng.random() < f.drop:
            self.stats.dropped += 1
            return
        if f.corrupt and data and self._rng.random() < f.corrupt:
            bit = self._rng.randrange(len(data) * 8)
            mutable = bytearray(data)
            mutable[bit // 8] ^= 1 << (bit % 8)
            data = bytes(mutable)
            self.stats.corrupted += 1
        stamp = self.clock()
        bursting = not f.burst_every_s or (stamp - self._t0) % f.burst_every_s < f.burst_s
        if f.delay_ms and bursting:
            loop = asyncio.get_running_loop()
            loop.call_later(f.delay_ms / 1000.0, self._deliver, sender, can_id, extended, data, stamp)
        else:
            self._deliver(sender, can_id, extended, data, stamp)

    def _deliver(self, sender: _Client, can_id: int, extended: bool, data: bytes, stamp: float) -> None:
        line = format_frame(can_id, extended, data, stamp)
        for c in self._clients:
            if c is sender or not c.receiving or c.channel != sender.channel:
                continue
            if c.writer.transport.get_write_buffer_size() > MAX_CLIENT_BACKLOG:
                self.stats.backlog_drops += 1
                continue
            c.writer.write(line)
            self.stats.deliveries += 1
        if self._logger is not None:
            self._logger(
                can.Message(
                    timestamp=stamp,
                    arbitration_id=can_id,
                    is_extended_id=extended,
                    data=data,
                    channel=sender.channel,
                )
            )


def run_hub(
    port: int = HUB_PORT,
    faults: Faults | None = None,
    log_file: str | None = None,
    max_seconds: float | None = None,
    status_every: float | None = None,
) -> HubStats:
    """Run a hub in this thread until Ctrl-C or ``max_seconds``; returns its counters."""
    hub = CanHub(port=port, faults=faults or Faults(), log_file=log_file)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(hub.serve(max_seconds=max_seconds, status_every=status_every))
    return hub.stats
