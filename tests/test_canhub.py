import signal
import socket
import subprocess
import sys
import textwrap
import time

import can
import pytest
from canproc import client, hub, hub_output, hub_process

from econav.cli import main
from econav.errors import ProtocolError
from econav.firmware_sim.canhub import Faults, format_frame, parse_send


def test_parse_send_and_format_frame():
    assert parse_send("< send 123 4 11 22 33 44 >") == (0x123, False, bytes([0x11, 0x22, 0x33, 0x44]))
    assert parse_send("< send 1234ABCD 1 a >") == (0x1234ABCD, True, b"\x0a")
    assert parse_send("< send 080 0 >") == (0x80, False, b"")
    assert format_frame(0x123, False, b"\x11\x22", 1234.5678901) == b"< frame 123 1234.567890 1122 >"
    assert format_frame(0x1ABCDEF, True, b"", 1.0) == b"< frame 01ABCDEF 1.000000  >"


@pytest.mark.parametrize(
    "token",
    [
        "< send 123 5 11 >",
        "< send 800 1 00 >",
        "< send zz 1 00 >",
        "< send 123 9 " + "0 " * 9 + ">",
        "< sned >",
    ],
)
def test_parse_send_refuses_bad_commands(token):
    with pytest.raises(ProtocolError):
        parse_send(token)


def test_faults_are_checked():
    with pytest.raises(ValueError, match="drop"):
        Faults(drop=1.5)
    with pytest.raises(ValueError, match="delay"):
        Faults(delay_ms=-1)


SENDER = textwrap.dedent(
    """
    import sys, can
    port = int(sys.argv[1])
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0", tcp_tune=True)
    for i in range(100):
        bus.send(can.Message(arbitration_id=0x200 + (i % 3), data=[i, 0xAA], is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x18FF00AA, data=[1, 2, 3], is_extended_id=True))
    bus.shutdown()
    """
)


def receive_all(bus, n, timeout=5.0):
    got = []
    while len(got) < n:
        m = bus.recv(timeout)
        if m is None:
            break
        got.append(m)
    return got


@pytest.mark.parametrize("log_name", ["traffic.log", "traffic.asc", "traffic.blf"])
def test_frames_reach_every_other_client_across_processes(tmp_path, log_name):
    log = tmp_path / log_name
    with hub(tmp_path, "--log", str(log)) as port:
        a, b = client(port), client(port)
        other_channel = client(port, channel="vcan1")
        try:
            subprocess.run([sys.executable, "-c", SENDER, str(port)], check=True, timeout=30)
            for bus in (a, b):
                got = receive_all(bus, 101)
                assert len(got) == 101
                assert [m.data[0] for m in got[:100]] == list(range(100))
                assert [m.arbitration_id for m in got[:3]] == [0x200, 0x201, 0x202]
                assert got[100].is_extended_id and got[100].arbitration_id == 0x18FF00AA
            a.send(can.Message(arbitration_id=0x300, data=[7], is_extended_id=False))
            assert b.recv(2.0).arbitration_id == 0x300
            assert a.recv(0.3) is None  # a sender never hears itself
            assert other_channel.recv(0.3) is None  # channels are separate
        finally:
            for bus in (a, b, other_channel):
                bus.shutdown()
    logged = list(can.LogReader(str(log)))
    assert len(logged) == 102


def test_drop_and_corrupt_faults(tmp_path):
    with hub(tmp_path, "--drop", "1.0") as port:
        a, b = client(port), client(port)
        try:
            for i in range(20):
                a.send(can.Message(arbitration_id=0x10, data=[i], is_extended_id=False))
            assert b.recv(0.5) is None
        finally:
            a.shutdown()
            b.shutdown()
    with hub(tmp_path, "--corrupt", "1.0", "--seed", "3") as port:
        a, b = client(port), client(port)
        try:
            sent = bytes([0x00, 0xFF, 0x55, 0xAA])
            for _ in range(20):
                a.send(can.Message(arbitration_id=0x10, data=sent, is_extended_id=False))
            got = receive_all(b, 20)
            assert len(got) == 20
            for m in got:
                flipped = sum(bin(x ^ y).count("1") for x, y in zip(sent, m.data, strict=True))
                assert flipped == 1
        finally:
            a.shutdown()
            b.shutdown()


def test_delay_bursts_never_reorder_the_frames_of_one_id(tmp_path):
    # 200 ms bursts every 0.4 s, 100 ms delay: frames sent just after a burst ends would overtake
    # the held ones; on a CAN bus a held frame holds back the later ones of its id
    with hub(tmp_path, "--delay", "100", "--delay-bursts", "0.4", "0.2") as port:
        a, b = client(port), client(port)
        try:
            for i in range(100):
                a.send(can.Message(arbitration_id=0x10 + i % 2, data=[i], is_extended_id=False))
                time.sleep(0.01)  # 1 s of traffic: several burst edges
            got = receive_all(b, 100)
            assert len(got) == 100
            for fid in (0x10, 0x11):
                seq = [m.data[0] for m in got if m.arbitration_id == fid]
                assert seq == sorted(seq) and len(seq) == 50
        finally:
            a.shutdown()
            b.shutdown()


def test_garbage_from_a_client_is_counted_not_fatal(tmp_path):
    import socket

    with hub(tmp_path) as port:
        b = client(port)
        try:
            with socket.create_connection(("127.0.0.1", port)) as raw:
                assert raw.recv(16) == b"< hi >"
                raw.sendall(b"< send 123 1 00 >")  # before open: refused
                assert raw.recv(64).startswith(b"< error")
                raw.sendall(b"< open vcan0 >")
                assert raw.recv(16) == b"< ok >"
                raw.sendall(b"< rawmode >")
                assert raw.recv(16) == b"< ok >"
                time.sleep(0.1)
                raw.sendall(b"junk < send 123 3 01 > < send 124 1 02 >" + b"<" + b"x" * 400)
            m = b.recv(2.0)
            assert m.arbitration_id == 0x124 and bytes(m.data) == b"\x02"
        finally:
            b.shutdown()


BLASTER = textwrap.dedent(
    """
    import sys, time, can
    port = int(sys.argv[1])
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0", tcp_tune=True)
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        bus.send(can.Message(arbitration_id=0x080, data=[1], is_extended_id=False))
        time.sleep(0.0002)
    bus.shutdown()
    """
)


def test_clients_can_join_a_busy_bus(tmp_path):
    # the rawmode reply must arrive alone even while frames stream: python-can compares it exactly
    with hub(tmp_path) as port:
        blaster = subprocess.Popen([sys.executable, "-c", BLASTER, str(port), "4"])
        try:
            time.sleep(0.5)
            for _ in range(30):
                bus = can.Bus(
                    interface="socketcand", host="127.0.0.1", port=port, channel="vcan0", tcp_tune=True
                )
                bus.shutdown()
        finally:
            blaster.wait(20)


def wait_until_refused(port: int, proc: subprocess.Popen) -> None:
    """Return once the hub on ``port`` refuses new clients (its shutdown has begun)."""
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        except ConnectionRefusedError:
            return
        except OSError:
            pass  # accepted just before the listener closed, then reset
        time.sleep(0.02)
    raise AssertionError("the hub still accepts clients after the signal")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_frame_sent_after_the_signal_is_still_forwarded_and_logged(tmp_path, sig):
    # a controller's final STOP goes out after the whole process group got Ctrl-C or SIGTERM
    log = tmp_path / "traffic.log"
    with hub_process(tmp_path, "--log", str(log), "--grace", "30") as (port, proc):
        controller, plant = client(port), client(port)
        try:
            controller.send(can.Message(arbitration_id=0x101, data=[6], is_extended_id=False))
            assert plant.recv(2.0).arbitration_id == 0x101
            proc.send_signal(sig)
            wait_until_refused(port, proc)
            controller.send(can.Message(arbitration_id=0x101, data=[0], is_extended_id=False))
            last = plant.recv(5.0)
            assert last is not None and last.arbitration_id == 0x101 and bytes(last.data) == b"\x00"
            assert proc.poll() is None
        finally:
            controller.shutdown()
            plant.shutdown()
        assert proc.wait(30) == 0  # it ends once both have closed, well before the 30 s grace
    out = hub_output(tmp_path, port)
    assert f"stopping ({sig.name})" in out and "every client closed" in out
    assert [bytes(m.data) for m in can.LogReader(str(log))] == [b"\x06", b"\x00"]


def test_a_second_signal_ends_the_grace(tmp_path):
    with hub_process(tmp_path, "--grace", "60") as (port, proc):
        idle = client(port)
        try:
            proc.send_signal(signal.SIGTERM)
            wait_until_refused(port, proc)
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(30) == 0
        finally:
            idle.shutdown()
    assert "grace over" in hub_output(tmp_path, port)


@pytest.mark.parametrize(
    ("flag", "value"),
    [
        ("--drop", "2.0"),
        ("--drop", "-0.1"),
        ("--corrupt", "nan"),
        ("--delay", "-1"),
        ("--delay", "inf"),
        ("--port", "70000"),
        ("--port", "-1"),
        ("--max-seconds", "0"),
        ("--max-seconds", "nan"),
        ("--status-every", "-1"),
        ("--grace", "-0.5"),
    ],
)
def test_bad_bus_flags_exit_2_naming_the_flag(flag, value, capsys):
    assert main(["bus", flag, value]) == 2
    err = capsys.readouterr().err
    assert err.startswith("econav bus: error:") and flag in err and value.lstrip("-") in err


def test_bad_delay_bursts_and_unparsable_flags_exit_2(capsys):
    assert main(["bus", "--delay-bursts", "1", "2"]) == 2
    assert "--delay-bursts LENGTH_S" in capsys.readouterr().err
    assert main(["bus", "--delay-bursts", "nan", "0"]) == 2
    assert "--delay-bursts EVERY_S" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["bus", "--drop", "abc"])
    assert e.value.code == 2 and "--drop" in capsys.readouterr().err


def test_a_bad_flag_prints_no_traceback():
    r = subprocess.run(
        [sys.executable, "-m", "econav", "bus", "--drop", "2.0"], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 2 and "--drop" in r.stderr and "Traceback" not in r.stderr
