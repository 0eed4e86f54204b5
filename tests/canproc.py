"""Helpers that run the hub and the sim as separate processes for tests (each stops by itself)."""

from __future__ import annotations

import contextlib
import logging
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can

from econav.protocol.bus import CHANNEL, hub_client

logging.getLogger("can").setLevel(logging.ERROR)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, proc: subprocess.Popen, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"process exited early: {proc.args}")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port}")


@contextlib.contextmanager
def process(args: list[str], log_path: Path) -> Iterator[subprocess.Popen]:
    with open(log_path, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "econav", *args], stdout=out, stderr=subprocess.STDOUT)
        try:
            yield proc
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@contextlib.contextmanager
def hub(tmp_path: Path, *extra: str, max_seconds: float = 120.0) -> Iterator[int]:
    port = free_port()
    args = ["bus", "--port", str(port), "--max-seconds", str(max_seconds), "--status-every", "0", *extra]
    with process(args, tmp_path / f"bus-{port}.out") as proc:
        wait_for_port(port, proc)
        yield port


def client(port: int, channel: str = CHANNEL) -> can.BusABC:
    """Exactly the stock python-can client the README documents, once it receives frames."""
    from econav.firmware_sim.canhub import RAW_MODE_DELAY_S

    bus = hub_client(port, channel)
    time.sleep(2 * RAW_MODE_DELAY_S)  # the hub starts forwarding to a new client after this
    return bus


@contextlib.contextmanager
def hub_process(
    tmp_path: Path, *extra: str, max_seconds: float = 120.0
) -> Iterator[tuple[int, subprocess.Popen]]:
    """As :func:`hub`, also yielding the ``econav bus`` process; its output is :func:`hub_output`."""
    port = free_port()
    args = ["bus", "--port", str(port), "--max-seconds", str(max_seconds), "--status-every", "0", *extra]
    with process(args, tmp_path / f"bus-{port}.out") as proc:
        wait_for_port(port, proc)
        yield port, proc


def hub_output(tmp_path: Path, port: int) -> str:
    """What the hub on ``port`` started by :func:`hub` or :func:`hub_process` printed so far."""
    return (tmp_path / f"bus-{port}.out").read_text()


def rss_mib(pid: int) -> float:
    """Resident memory of process ``pid`` (VmRSS in /proc/<pid>/status) [MiB]."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024  # kB
    raise RuntimeError(f"no VmRSS for process {pid}")


def raw_socket(port: int, channel: str | None = CHANNEL, rawmode: bool = True) -> socket.socket:
    """A bare TCP client of the hub, handshaken as far as asked (``channel`` None: only ``< hi >``)."""
    from econav.firmware_sim.canhub import RAW_MODE_DELAY_S

    s = socket.create_connection(("127.0.0.1", port), timeout=5.0)
    assert s.recv(16) == b"< hi >"
    if channel is not None:
        s.sendall(f"< open {channel} >".encode())
        assert s.recv(16) == b"< ok >"
        if rawmode:
            s.sendall(b"< rawmode >")
            assert s.recv(16) == b"< ok >"
            time.sleep(2 * RAW_MODE_DELAY_S)
    return s
