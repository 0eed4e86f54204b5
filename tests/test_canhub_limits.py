"""The hub against hostile clients: any bytes parse or are refused, memory stays bounded,
a client that does not read is dropped, and the others keep being served."""

import contextlib
import random
import threading
import time

import can
from canproc import client, hub_output, hub_process, raw_socket, rss_mib
from hypothesis import given, settings
from hypothesis import strategies as st

from econav.errors import ProtocolError
from econav.firmware_sim.canhub import MAX_CLIENT_BACKLOG, MAX_TOKEN, CommandSplitter, parse_send

RSS_GROWTH_BOUND_MIB = 20.0
"""Most the hub's resident memory may grow while a client that never reads floods it [MiB]."""


def check_parse(token: str) -> tuple[int, bool, bytes] | None:
    """parse_send's frame, checked valid, or None where it raised ProtocolError (anything else fails)."""
    try:
        can_id, extended, data = parse_send(token)
    except ProtocolError:
        return None
    assert isinstance(data, bytes) and len(data) <= 8
    assert 0 <= can_id <= (0x1FFFFFFF if extended else 0x7FF)
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    again = f"< send {ident} {len(data)} {' '.join(f'{b:02X}' for b in data)} >"
    assert parse_send(again) == (can_id, extended, data)
    return can_id, extended, data


def hex_or_junk(n: int) -> st.SearchStrategy[str]:
    """``n`` as hex of any width, or decimal, or negative, or anything at all."""
    return st.one_of(
        st.integers(0, 8).map(lambda width: f"{n:0{width}X}" if n >= 0 else f"-{-n:0{width}x}"),
        st.just(str(n)),
        st.text(max_size=12),
    )


@st.composite
def send_commands(draw: st.DrawFn) -> str:
    """``< send ID LEN BYTES... >`` with any id (standard, extended, negative, huge), any length
    0..64, any payload; each number well written or not (hex of any width, decimal, junk)."""
    can_id = draw(
        st.one_of(
            st.integers(0, 0x7FF),
            st.integers(0, 0x1FFFFFFF),
            st.integers(-(2**40), 2**40),
            st.sampled_from([0x7FF, 0x800, 0xFFF, 0x1FFFFFFF, 0x20000000, 0xFFFFFFFF]),
        )
    )
    clean = draw(st.booleans())  # half the commands are well formed but for the id's range
    if clean:
        payload = draw(st.lists(st.integers(0, 255), max_size=8))
        length = len(payload)
    else:
        payload = draw(st.lists(st.integers(-300, 300), max_size=draw(st.sampled_from([8, 64]))))
        length = draw(st.one_of(st.just(len(payload)), st.integers(-3, 70)))

    def number(n: int, width: int) -> str:
        well_written = f"{n:0{width}X}" if n >= 0 else f"-{-n:0{width}X}"
        return well_written if clean else draw(st.one_of(st.just(well_written), hex_or_junk(n)))

    words = [number(can_id, 3 if 0 <= can_id <= 0xFFF else 8), number(length, 1)]
    words += [number(b, 2) for b in payload]
    end = " >" if clean else draw(st.sampled_from([" >", ">", "", " > trailing", "\x00>"]))
    return f"< send {' '.join(words)}{end}"


@settings(max_examples=400, deadline=None)
@given(
    st.one_of(
        send_commands(),
        st.text(),
        st.text().map(lambda t: f"<{t}>"),
        st.text().map(lambda t: f"< send {t} >"),
    )
)
def test_any_send_command_parses_to_a_valid_frame_or_a_protocol_error(token):
    check_parse(token)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 0x1FFFFFFF), st.booleans(), st.binary(max_size=8))
def test_every_valid_frame_parses_back(can_id, extended, data):
    if not extended:
        can_id &= 0x7FF
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    token = f"< send {ident} {len(data):X} {' '.join(f'{b:x}' for b in data)} >"
    assert check_parse(token) == (can_id, extended, data)


stream_pieces = st.one_of(
    st.binary(max_size=40),
    st.sampled_from([b"<", b">", b"< send 123 1 00 >", b"< open vcan0 >", b"<" + b"x" * MAX_TOKEN]),
    send_commands().map(lambda s: s.encode("utf-8", "replace")),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(stream_pieces, max_size=30), st.lists(st.integers(1, 300), min_size=1, max_size=10))
def test_any_byte_stream_splits_into_bounded_commands_whatever_the_chunking(pieces, cuts):
    stream = b"".join(pieces)
    whole = CommandSplitter()
    at_once = whole.feed(stream)
    chunked = CommandSplitter()
    got: list[str] = []
    pos, i = 0, 0
    while pos < len(stream):
        step = cuts[i % len(cuts)]
        got += chunked.feed(stream[pos : pos + step])
        assert chunked.held < MAX_TOKEN  # what it holds between chunks stays bounded
        pos, i = pos + step, i + 1
    assert got == at_once and chunked.refused == whole.refused
    for token in at_once:
        assert token.startswith("<") and token.endswith(">") and len(token) <= MAX_TOKEN
        assert ">" not in token[:-1]
        check_parse(token)


def test_a_command_longer_than_max_token_is_refused_whole():
    s = CommandSplitter()
    assert s.feed(b"<" + b"x" * (MAX_TOKEN - 2) + b">") == ["<" + "x" * (MAX_TOKEN - 2) + ">"]
    assert s.feed(b"< send 123 1 00 " + b"0 " * MAX_TOKEN) == []
    assert s.feed(b"< send 124 1 00 > < send 125 1 01 >") == [
        "< send 125 1 01 >"
    ]  # the first ends the long one
    assert s.refused == 1


def garbage(rng: random.Random, n: int) -> bytes:
    """``n`` bytes of mixed noise, broken commands and valid ones."""
    pieces = [
        lambda: rng.randbytes(rng.randrange(1, 64)),
        lambda: b"<" + rng.randbytes(rng.randrange(0, 20)) + b">",
        lambda: (
            f"< send {rng.getrandbits(rng.choice([4, 12, 29, 33])):X} {rng.randrange(-2, 66)} 00 >".encode()
        ),
        lambda: b"< send 123 1 00 >",
        lambda: b"< rawmode >< open vcan0 >< echo >",
        lambda: b"<" * rng.randrange(1, 600),
        lambda: b"\xff\xfe<\x00send\x00>",
    ]
    out = bytearray()
    while len(out) < n:
        out += rng.choice(pieces)()
    return bytes(out)


def test_garbage_on_a_socket_never_stops_the_hub_serving_others(tmp_path):
    rng = random.Random(7)
    with hub_process(tmp_path) as (port, proc):
        a, b = client(port), client(port)
        try:
            for handshake in ({"channel": None}, {"rawmode": False}, {}):  # before open, after, raw
                with raw_socket(port, **handshake) as s:
                    s.sendall(garbage(rng, 200_000))
                    s.settimeout(0.1)
                    while True:  # the hub answers what it answers; read it so nothing stalls
                        try:
                            if not s.recv(65536):
                                break
                        except TimeoutError:
                            break
                a.send(can.Message(arbitration_id=0x321, data=[len(handshake)], is_extended_id=False))
                heard = []  # the garbage's own valid sends (after its rawmode) come first
                while not heard or heard[-1].arbitration_id != 0x321:
                    m = b.recv(2.0)
                    assert m is not None, f"no frame after {len(heard)}"
                    heard.append(m)
                assert proc.poll() is None
        finally:
            a.shutdown()
            b.shutdown()
    out = hub_output(tmp_path, port)
    assert "Traceback" not in out and "bad commands" in out


def test_a_client_that_never_reads_is_dropped_and_memory_stays_flat(tmp_path):
    """>= 9 MiB of commands from clients that never read (each command answered with an error or
    ok), and a receiving client that never reads on a busy channel: each is dropped, the hub's
    RSS stays flat, and two readers on another channel keep exchanging frames throughout."""
    flood = 9 << 20  # [bytes]
    block = (b"< send 123 1 00 >" + b"<x>" * 10 + b"< echo >junk") * 1200  # ~8 reply bytes per byte
    frames = b"< send 456 8 01 02 03 04 05 06 07 08 >" * 2000
    with hub_process(tmp_path) as (port, proc):
        a, b = client(port), client(port)
        deaf = raw_socket(port, channel="vcan1")  # receives the busy channel, never reads
        busy = raw_socket(port, channel="vcan1")
        base = rss_mib(proc.pid)
        peak = [base]
        flooded = [0, 0]  # bytes sent, connections used
        done = threading.Event()

        def sample() -> None:
            while not done.is_set():
                peak[0] = max(peak[0], rss_mib(proc.pid))
                time.sleep(0.01)

        def flooder() -> None:  # reconnects if dropped before it has sent it all
            while flooded[0] < flood and not done.is_set():
                with raw_socket(port, channel=None) as s:  # not even open: every command is answered
                    flooded[1] += 1
                    try:
                        while flooded[0] < flood:
                            s.sendall(block)
                            flooded[0] += len(block)
                        done.wait(30)  # stay connected, never read, until the test ends
                    except OSError:
                        pass  # dropped by the hub

        def blaster() -> None:
            with contextlib.suppress(OSError):
                while not done.is_set():
                    busy.sendall(frames)

        threads = [threading.Thread(target=f) for f in (sample, flooder, blaster)]
        exchanged = 0
        try:
            for t in threads:
                t.start()
            deadline = time.monotonic() + 60.0  # a bound on the loop; the drain's pace follows the load
            while flooded[0] < flood or hub_output(tmp_path, port).count("does not read") < flooded[1] + 1:
                assert time.monotonic() < deadline, hub_output(tmp_path, port)
                a.send(can.Message(arbitration_id=0x10, data=[exchanged % 256], is_extended_id=False))
                got = b.recv(2.0)
                assert got is not None and got.data[0] == exchanged % 256  # nothing lost on vcan0
                exchanged += 1
                time.sleep(0.01)
        finally:
            done.set()
            busy.close()
            deaf.close()
            for t in threads:
                t.join(10)
            a.shutdown()
            b.shutdown()
        growth = peak[0] - base
        print(
            f"hub RSS {base:.1f} MiB -> peak {peak[0]:.1f} MiB (+{growth:.1f} MiB) while clients that "
            f"never read sent {flooded[0] / 2**20:.1f} MiB of commands over {flooded[1]} connection(s) "
            f"and a deaf receiver sat on a busy channel; {exchanged} frames exchanged meanwhile"
        )
        assert growth < RSS_GROWTH_BOUND_MIB
        drops = [line for line in hub_output(tmp_path, port).splitlines() if "does not read" in line]
        assert len(drops) == flooded[1] + 1
        assert all(f"bound {MAX_CLIENT_BACKLOG} bytes" in line for line in drops)
