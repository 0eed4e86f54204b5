"""A loopback CAN hub that speaks the socketcand ASCII protocol (DESIGN.md, "The CAN bus").

python-can's stock ``socketcand`` interface connects to it; every frame a client sends goes
to every *other* client in raw mode on the same channel, stamped with the hub's clock.

Protocol (python-can sends one command and compares its next read with the reply exactly, so
each reply to a lone command is its own write; replies to commands that arrive together are
written together):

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

Every client is treated as possibly hostile, and what it can cost the hub is bounded:

- input: a command longer than MAX_TOKEN bytes is refused whole; the hub holds at most
  MAX_TOKEN bytes of an unfinished command and reads at most READ_CHUNK bytes at a time
  before the other clients get their turn;
- output: at most MAX_CLIENT_BACKLOG unsent bytes are queued for a client, frames and replies
  alike; a line that does not fit is not sent (a backlog drop), and the hub reads nothing
  more from that client until its queue is down to a quarter. A client whose queue is still
  at least half full MAX_CLIENT_STALL_S after the first line it could not take does not read:
  the hub disconnects it and logs one warning naming it and the bound.

On SIGINT or SIGTERM (or :meth:`CanHub.stop`, or ``max_seconds``) the hub stops accepting
clients but keeps forwarding and logging for up to ``grace_s`` (SHUTDOWN_GRACE_S), ending
early once every client has closed or on a second signal, so a controller's final STOP sent
in that window reaches the others and the log; then it closes the log.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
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
"""Longest command accepted, ``<`` and ``>`` included [bytes]; longer ones are refused whole."""
READ_CHUNK = 2048
"""Most bytes read from one client before the other clients get their turn [bytes]."""
RAW_MODE_DELAY_S = 0.05
"""Pause between the rawmode reply and the first frame forwarded to that client [s]."""
MAX_CLIENT_BACKLOG = 1 << 20
"""Most unsent bytes queued for one client, frames and replies together [bytes]."""
MAX_CLIENT_STALL_S = 1.0
"""How long a client's queue may stay at least half full, counted from the first line it could
not take, before the hub disconnects the client [s]."""
SHUTDOWN_GRACE_S = 1.0
"""After SIGINT or SIGTERM, how long the hub keeps forwarding and logging while clients remain [s]."""


@dataclass(frozen=True)
class Faults:
    """Fault injection applied to every frame the hub forwards."""

    drop: float = 0.0
    """Probability a frame is not delivered to anyone [0..1]."""
    delay_ms: float = 0.0
    """Extra delivery delay [ms]. A delayed frame holds back the later frames of its id on its
    channel, as a CAN controller's transmit queue does: delay never reorders one id's frames
    (the controller takes a counter that steps back for a second sender)."""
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
        if not (math.isfinite(self.delay_ms) and self.delay_ms >= 0.0):
            raise ValueError(f"delay must be >= 0 ms and finite, got {self.delay_ms}")
        bursts = (self.burst_every_s, self.burst_s)
        if not all(math.isfinite(v) and v >= 0 for v in bursts) or self.burst_s > self.burst_every_s:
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
    """Lines (frames or replies) not sent because the client's queue was full."""
    stalled_clients: int = 0
    """Clients disconnected because they did not read (MAX_CLIENT_STALL_S)."""

    def line(self, elapsed: float) -> str:
        rate = self.frames_in / elapsed if elapsed > 0 else 0.0
        return (
            f"clients {self.clients}  frames in {self.frames_in} ({rate:.0f}/s)  "
            f"delivered {self.deliveries}  dropped {self.dropped}  corrupted {self.corrupted}  "
            f"bad commands {self.bad_commands}  backlog drops {self.backlog_drops}  "
            f"stalled clients {self.stalled_clients}"
        )


_ID = re.compile(r"[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8}")
_HEX = re.compile(r"[0-9A-Fa-f]{1,2}")
_CHANNEL = re.compile(r"[A-Za-z0-9_.:-]{1,32}")
"""A channel name a client may open (written into the traffic log as is)."""


def parse_send(token: str) -> tuple[int, bool, bytes]:
    """``< send ID DLC B... >`` -> (arbitration id, extended, data). Raises ProtocolError.

    The id is 3 hex digits (standard, <= 0x7FF) or 8 (extended, <= 0x1FFFFFFF); DLC and bytes
    are 1-2 hex digits, DLC 0..8 and equal to the number of bytes.
    """
    if not (token.startswith("<") and token.endswith(">")):
        raise ProtocolError(f"not a command between < and >: {token[:MAX_TOKEN]!r}")
    parts = token[1:-1].split()
    if len(parts) < 3 or parts[0] != "send":
        raise ProtocolError(f"not a send command: {token[:MAX_TOKEN]!r}")
    id_text, dlc_text, data_text = parts[1], parts[2], parts[3:]
    if len(data_text) > 8:
        raise ProtocolError(f"{len(data_text)} data bytes, a classic CAN frame holds at most 8")
    if not _ID.fullmatch(id_text) or not all(_HEX.fullmatch(x) for x in (dlc_text, *data_text)):
        raise ProtocolError(f"bad number in {token[:MAX_TOKEN]!r}")
    can_id = int(id_text, 16)
    dlc = int(dlc_text, 16)
    data = bytes(int(b, 16) for b in data_text)
    extended = len(id_text) > 3
    if can_id > (0x1FFFFFFF if extended else 0x7FF):
        raise ProtocolError(f"id {id_text} out of range")
    if not 0 <= dlc <= 8 or dlc != len(data):
        raise ProtocolError(f"dlc {dlc_text} does not match {len(data)} data bytes")
    return can_id, extended, data


@dataclass
class CommandSplitter:
    """Splits one client's byte stream into ``< ... >`` commands, whatever the chunking.

    A command runs from a ``<`` to the next ``>``; bytes outside commands are ignored. A
    command longer than MAX_TOKEN bytes is refused whole (counted in ``refused``), so at most
    MAX_TOKEN bytes of an unfinished command are held between chunks. Feeding a stream in any
    chunks gives the same commands and count as feeding it at once.
    """

    refused: int = 0
    """Commands refused for length so far."""
    _rest: bytes = b""
    """The unfinished command carried to the next chunk (< MAX_TOKEN bytes)."""
    _skipping: bool = False
    """Inside a refused command: discard up to its ``>``."""

    @property
    def held(self) -> int:
        """Bytes of an unfinished command held for the next chunk."""
        return len(self._rest)

    def feed(self, chunk: bytes) -> list[str]:
        """The complete commands in ``chunk`` (with what came before), ASCII-decoded."""
        buf = self._rest + chunk if self._rest else chunk
        self._rest = b""
        pos = 0
        if self._skipping:
            end = buf.find(b">")
            if end < 0:
                return []
            self._skipping = False
            pos = end + 1
        commands: list[str] = []
        while True:
            start = buf.find(b"<", pos)
            if start < 0:
                return commands
            end = buf.find(b">", start)
            if end < 0:
                if len(buf) - start >= MAX_TOKEN:  # can no longer end within MAX_TOKEN
                    self.refused += 1
                    self._skipping = True
                else:
                    self._rest = buf[start:]
                return commands
            if end - start < MAX_TOKEN:
                commands.append(buf[start : end + 1].decode("ascii", "replace"))
            else:
                self.refused += 1
            pos = end + 1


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
    full_since: float | None = None
    """When its queue first could not take a line, until it drains (time.monotonic) [s]."""
    dropped: bool = False
    """Disconnected by the hub for not reading."""

    @property
    def transport(self) -> asyncio.WriteTransport:
        return self.writer.transport


@dataclass
class CanHub:
    """The hub. ``await hub.serve()`` runs it until :meth:`stop` or ``max_seconds``."""

    host: str = HUB_HOST
    port: int = HUB_PORT
    faults: Faults = field(default_factory=Faults)
    log_file: str | None = None
    clock: Callable[[], float] = time.time
    stats: HubStats = field(default_factory=HubStats)
    grace_s: float = SHUTDOWN_GRACE_S
    """Forwarding time left to clients once stopped, while any remain [s]."""

    def __post_init__(self) -> None:
        if self.host not in LOOPBACK_HOSTS:
            raise ValueError(f"the hub binds loopback only, not {self.host!r}")
        if not (math.isfinite(self.grace_s) and self.grace_s >= 0):
            raise ValueError(f"grace must be >= 0 s, got {self.grace_s}")
        self._clients: set[_Client] = set()
        self._rng = random.Random(self.faults.seed)
        self._pending: dict[tuple[str | None, int, bool], float] = {}
        """(channel, id, extended) -> loop time of the latest delayed delivery of that id, while
        one is in flight (so it holds only ids with frames in flight)."""
        self._t0 = self.clock()
        self._logger: can.Listener | None = None
        self._server: asyncio.Server | None = None
        self._stopped = asyncio.Event()
        self._grace_over = asyncio.Event()
        """Set once stopped and every client has gone, or on a second stop."""
        self._stop_reason = "max-seconds"
        self.bound_port: int | None = None

    async def serve(self, max_seconds: float | None = None, status_every: float | None = None) -> None:
        """Listen until stopped. ``max_seconds`` makes the hub stop by itself (tests use it).

        The hub owns the process's SIGINT and SIGTERM while it serves (each starts the shutdown
        grace); when it returns they are ignored, since the process is closing."""
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):  # before listening: a client may signal at once
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, self.stop, sig.name)
        if self.log_file:
            self._logger = can.Logger(self.log_file)
        self._server = await asyncio.start_server(self._handle, self.host, self.port)
        sock = self._server.sockets[0]
        self.bound_port = sock.getsockname()[1]
        log.info("econav bus listening on %s:%d", self.host, self.bound_port)
        start = time.monotonic()
        tasks = [asyncio.create_task(self._flush_log())]
        if status_every:
            tasks.append(asyncio.create_task(self._status(status_every, start)))
        try:
            if max_seconds is None:
                await self._stopped.wait()
            else:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stopped.wait(), max_seconds)
            self._stopped.set()
            await self._grace(self._server)
        finally:
            for sig in (signal.SIGTERM, signal.SIGINT):  # closing: a late signal changes nothing, and
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):  # must not
                    loop.remove_signal_handler(sig)  # hit the loop's wakeup fd once it is closed
                    signal.signal(sig, signal.SIG_IGN)
            for t in tasks:
                t.cancel()
            self._server.close()
            await self._close_clients()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)
            if self._logger is not None:
                self._logger.stop()
            log.info("econav bus stopped: %s", self.stats.line(time.monotonic() - start))

    def stop(self, reason: str = "stop") -> None:
        """Begin the shutdown: stop accepting clients, forward for ``grace_s``; a second call
        ends the grace at once."""
        if self._stopped.is_set():
            self._grace_over.set()
            return
        self._stop_reason = reason
        self._stopped.set()

    async def _grace(self, server: asyncio.Server) -> None:
        """Refuse new clients; forward and log for the remaining ones for up to ``grace_s``."""
        server.close()
        if not self._clients:
            log.info("econav bus stopping (%s)", self._stop_reason)
            return
        log.info(
            "econav bus stopping (%s): no new clients; forwarding for up to %.1f s while %d remain",
            self._stop_reason,
            self.grace_s,
            len(self._clients),
        )
        began = time.monotonic()
        if self.grace_s > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._grace_over.wait(), self.grace_s)
        waited = time.monotonic() - began
        if self._clients:
            log.info("econav bus: grace over after %.2f s, closing %d clients", waited, len(self._clients))
        else:
            log.info("econav bus: every client closed after %.2f s", waited)

    async def _close_clients(self) -> None:
        """Close every connection and give the handlers up to 1 s to end by themselves."""
        for c in list(self._clients):
            if c.transport.get_write_buffer_size():
                c.transport.abort()  # a client that does not read would hold the close for ever
            else:
                c.writer.close()
        for _ in range(100):
            if not self._clients:
                return
            await asyncio.sleep(0.01)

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
        # the transport tells the writer when the queue passes half the bound and when it is
        # back under a quarter: reading pauses in between (drain)
        writer.transport.set_write_buffer_limits(MAX_CLIENT_BACKLOG // 2, MAX_CLIENT_BACKLOG // 4)
        splitter = CommandSplitter()
        try:
            self._send(client, b"< hi >")
            while not writer.is_closing():  # closed by the hub: dropped, or the hub stops
                chunk = await reader.read(READ_CHUNK)
                if not chunk or writer.is_closing():
                    break
                refused = splitter.refused
                replies = [r for token in splitter.feed(chunk) if (r := self._command(client, token))]
                self.stats.bad_commands += splitter.refused - refused
                if replies:  # one write for the chunk's replies: a flood of commands costs few syscalls
                    self._send(client, b"".join(replies), len(replies))
                if client.full_since is not None:
                    # its queue is full: read no more of what it sends until it reads (or is dropped)
                    await writer.drain()
                    client.full_since = None
                elif len(chunk) == READ_CHUNK:
                    await asyncio.sleep(0)  # more may wait: let the other clients have their turn
        except OSError:
            pass  # the client left, or its connection broke
        except asyncio.CancelledError:
            pass  # the loop ends: end quietly (3.11's stream callback reports a cancelled handler)
        finally:
            self._remove(client)
            writer.close()

    def _remove(self, client: _Client) -> None:
        self._clients.discard(client)
        self.stats.clients = len(self._clients)
        if not self._clients and self._stopped.is_set():
            self._grace_over.set()

    def _send(self, client: _Client, data: bytes, lines: int = 1) -> bool:
        """Queue ``data`` (``lines`` lines) for ``client`` unless its queue would pass
        MAX_CLIENT_BACKLOG."""
        transport = client.transport
        if transport.get_write_buffer_size() + len(data) <= MAX_CLIENT_BACKLOG:
            transport.write(data)
            return True
        self.stats.backlog_drops += lines
        if client.full_since is None and not client.dropped:
            client.full_since = since = time.monotonic()
            asyncio.get_running_loop().call_later(MAX_CLIENT_STALL_S, self._check_stalled, client, since)
        return False

    def _check_stalled(self, client: _Client, since: float) -> None:
        """MAX_CLIENT_STALL_S after its queue filled at ``since``: disconnect the client unless
        it has drained since."""
        if client.dropped or client not in self._clients or client.full_since != since:
            return  # gone, or it drained (and perhaps filled again: that has its own check)
        pending = client.transport.get_write_buffer_size()
        if pending < MAX_CLIENT_BACKLOG // 2:
            client.full_since = None  # it reads
            return
        log.warning(
            "dropped client %s: it does not read (%d bytes unsent for %.1f s; bound %d bytes)",
            client.peer,
            pending,
            time.monotonic() - client.full_since,
            MAX_CLIENT_BACKLOG,
        )
        client.dropped = True
        self.stats.stalled_clients += 1
        self._remove(client)
        client.transport.abort()  # frees its queue now; close() would wait for it to drain

    def _command(self, client: _Client, token: str) -> bytes:
        """Act on one command from ``client``; returns the reply to send it (b"" for none)."""
        words = token[1:-1].split()
        if not words:
            self.stats.bad_commands += 1
            return b""
        verb = words[0]
        if verb == "send" and client.raw:
            try:
                can_id, extended, data = parse_send(token)
            except ProtocolError as e:
                self.stats.bad_commands += 1
                log.debug("client %s: %s", client.peer, e)
                return b""
            self._forward(client, can_id, extended, data)
            return b""
        if verb == "open" and len(words) == 2 and _CHANNEL.fullmatch(words[1]):
            client.channel = words[1]
            return b"< ok >"
        if verb == "rawmode" and client.channel is not None:
            client.raw = True
            # python-can compares its next read with "< ok >" exactly: let that read happen
            # before any frame can follow the reply into the same TCP segment
            asyncio.get_running_loop().call_later(RAW_MODE_DELAY_S, self._start_receiving, client)
            return b"< ok >"
        if verb == "echo":
            return b"< echo >"
        self.stats.bad_commands += 1
        # in raw mode python-can would read an error reply as a frame
        return b"" if client.raw else b"< error unknown or out-of-order command >"

    @staticmethod
    def _start_receiving(client: _Client) -> None:
        client.receiving = True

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
        key = (sender.channel, can_id, extended)
        held = self._pending.get(key)
        if (f.delay_ms and bursting) or held is not None:
            loop = asyncio.get_running_loop()
            now = loop.time()
            when = now + f.delay_ms / 1000.0 if f.delay_ms and bursting else now
            if held is not None and held >= now:  # behind a delayed frame of its id: after it
                when = max(when, held + 1e-6)
            if when > now:
                self._pending[key] = when
                loop.call_at(when, self._deliver_held, key, when, sender, can_id, extended, data, stamp)
                return
            self._pending.pop(key, None)
        self._deliver(sender, can_id, extended, data, stamp)

    def _deliver_held(
        self,
        key: tuple[str | None, int, bool],
        when: float,
        sender: _Client,
        can_id: int,
        extended: bool,
        data: bytes,
        stamp: float,
    ) -> None:
        """A delayed frame's delivery; the last one in flight of its id clears the id's hold."""
        if self._pending.get(key) == when:
            del self._pending[key]
        self._deliver(sender, can_id, extended, data, stamp)

    def _deliver(self, sender: _Client, can_id: int, extended: bool, data: bytes, stamp: float) -> None:
        line = format_frame(can_id, extended, data, stamp)
        for c in self._clients:
            if c is sender or not c.receiving or c.channel != sender.channel:
                continue
            if self._send(c, line):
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
    grace_s: float = SHUTDOWN_GRACE_S,
) -> HubStats:
    """Run a hub in this thread until Ctrl-C or ``max_seconds``; returns its counters."""
    hub = CanHub(port=port, faults=faults or Faults(), log_file=log_file, grace_s=grace_s)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(hub.serve(max_seconds=max_seconds, status_every=status_every))
    return hub.stats
