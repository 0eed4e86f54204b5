"""Throughput and one-way latency of the loopback CAN hub between two processes.

    python benchmarks/can_hub.py [--frames 50000] [--latency-frames 3000] [--flood-mib 9]

Three processes: ``econav bus`` (the hub), a sender, and this script as the receiver, all
using python-can's stock socketcand client (tcp_tune on). Phase 1 sends ``--frames`` frames
as fast as the sender can; the receiver reports frames/s between the first and last arrival.
Phase 2 sends at 1,000 frames/s with the sender's CLOCK_MONOTONIC time in the payload (one
clock for every process on the machine) and reports the one-way latency sender -> hub ->
receiver. Phase 3 repeats phase 2 while a fourth process, a client that never reads, sends
``--flood-mib`` MiB of commands the hub answers (errors, ok, echo); it reports the latency
meanwhile, the hub's peak RSS growth (VmRSS) and whether the hub dropped the flooder.
Targets: >= 20,000 frames/s; p99 <= 1 ms at 1,000 frames/s; phase 3 as phase 2, RSS flat.
"""

from __future__ import annotations

import argparse
import logging
import socket
import struct
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import can
import numpy as np

from econav.protocol.bus import hub_client

SENDER = textwrap.dedent(
    """
    import logging, struct, sys, time, can
    logging.getLogger("can").setLevel(logging.ERROR)
    port, n, m, flood = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "1"
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0", tcp_tune=True)
    time.sleep(0.5)
    for i in range(n):
        bus.send(can.Message(arbitration_id=0x100, data=struct.pack("<Q", i), is_extended_id=False))
    time.sleep(1.0)

    def paced(frame_id):
        start = time.monotonic_ns()
        for i in range(m):
            due = start + i * 1_000_000
            ahead = due - time.monotonic_ns()
            if ahead > 300_000:
                time.sleep((ahead - 200_000) / 1e9)  # sleep most of the gap: a spinning sender steals a core
            while time.monotonic_ns() < due:
                pass
            stamp = struct.pack("<Q", time.monotonic_ns())
            bus.send(can.Message(arbitration_id=frame_id, data=stamp, is_extended_id=False))
        time.sleep(0.5)

    paced(0x200)
    if flood:
        while (go := bus.recv(30.0)) is not None and go.arbitration_id != 0x3FF:
            pass
        paced(0x300)
    bus.shutdown()
    """
)

FLOODER = textwrap.dedent(
    """
    import socket, sys, time
    port, total = int(sys.argv[1]), int(sys.argv[2])
    block = (b"< send 123 1 00 >" + b"<x>" * 10 + b"< echo >junk") * 1200  # ~8 reply bytes per byte
    s = socket.create_connection(("127.0.0.1", port))
    s.recv(16)  # < hi >; from here on it never reads
    print("ready", flush=True)
    sent = 0
    try:
        while sent < total:
            s.sendall(block)
            sent += len(block)
    except OSError:
        pass  # dropped by the hub
    print(f"sent {sent}", flush=True)
    time.sleep(float(sys.argv[3]))
    """
)


def vm_rss_mib(pid: int) -> float:
    """Resident memory of process ``pid`` (VmRSS in /proc/<pid>/status) [MiB]."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def percentiles(lat: list[float]) -> str:
    a = np.array(lat)
    return f"p50 {np.percentile(a, 50):.0f} us, p99 {np.percentile(a, 99):.0f} us, max {a.max():.0f} us"


def one_way_us(m: can.Message, now_ns: int) -> float:
    """Latency of a frame that carries the sender's CLOCK_MONOTONIC time [us]."""
    sent_ns: int = struct.unpack("<Q", bytes(m.data))[0]
    return (now_ns - sent_ns) / 1e3


def flood_phase(
    rx: can.BusABC, hub: subprocess.Popen[bytes], port: int, mib: float
) -> tuple[list[float], str]:
    """Phase 3: start the flooder, tell the sender to go, collect latencies; returns them and
    a line with what the flooder sent and the hub's peak RSS growth meanwhile."""
    flooder = subprocess.Popen(
        [sys.executable, "-c", FLOODER, str(port), str(int(mib * 2**20)), "10"],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert flooder.stdout is not None
    flooder.stdout.readline()  # ready
    base = peak = vm_rss_mib(hub.pid)
    done = threading.Event()

    def sample() -> None:
        nonlocal peak
        while not done.is_set():
            peak = max(peak, vm_rss_mib(hub.pid))
            time.sleep(0.01)

    sampler = threading.Thread(target=sample)
    sampler.start()
    latencies = []
    try:
        rx.send(can.Message(arbitration_id=0x3FF, data=[], is_extended_id=False))  # go
        while (m := rx.recv(3.0)) is not None:
            if m.arbitration_id == 0x300:
                latencies.append(one_way_us(m, time.monotonic_ns()))
    finally:
        done.set()
        sampler.join()
        said = flooder.stdout.readline().split()
        flooder.kill()
        flooder.wait(10)
    sent = int(said[-1]) / 2**20 if said[:1] == ["sent"] else float("nan")
    return latencies, f"{sent:.1f} MiB sent; hub RSS {base:.1f} -> peak {peak:.1f} MiB (+{peak - base:.1f})"


def main() -> None:
    parser = argparse.ArgumentParser(description="CAN hub throughput and latency")
    parser.add_argument("--frames", type=int, default=50_000)
    parser.add_argument("--latency-frames", type=int, default=3_000)
    parser.add_argument("--flood-mib", type=float, default=9.0, help="phase 3's flood [MiB] (0 = skip it)")
    args = parser.parse_args()
    logging.getLogger("can").setLevel(logging.ERROR)
    flood = args.flood_mib > 0
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    hub_cmd = ["-m", "econav", "bus", "--port", str(port), "--max-seconds", "300", "--status-every", "0"]
    with tempfile.TemporaryFile("w+") as hub_out:
        hub = subprocess.Popen([sys.executable, *hub_cmd], stdout=hub_out, stderr=subprocess.STDOUT)
        try:
            for _ in range(200):
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=0.1).close()
                    break
                except OSError:
                    time.sleep(0.05)
            rx = hub_client(port)
            sender_args = [str(port), str(args.frames), str(args.latency_frames), "1" if flood else "0"]
            sender = subprocess.Popen([sys.executable, "-c", SENDER, *sender_args])
            first = last = None
            count = 0
            latencies = []
            while (m := rx.recv(3.0)) is not None:
                now = time.monotonic_ns()
                if m.arbitration_id == 0x100:
                    count += 1
                    first = first or time.perf_counter()
                    last = time.perf_counter()
                else:
                    latencies.append(one_way_us(m, now))
            if flood:
                flood_latencies, flood_line = flood_phase(rx, hub, port, args.flood_mib)
            sender.wait(30)
            rx.shutdown()
        finally:
            hub.terminate()
            hub.wait(10)
        hub_out.seek(0)
        drops = [line.split(": ", 1)[1] for line in hub_out.read().splitlines() if "does not read" in line]
    rate = (count - 1) / (last - first) if count > 1 and last and first else 0.0
    print(f"throughput: {count}/{args.frames} frames received, {rate:,.0f} frames/s (target >= 20,000)")
    if latencies:
        print(
            f"latency at 1,000 frames/s over {len(latencies)} frames: {percentiles(latencies)} "
            "(target p99 <= 1,000 us)"
        )
    if flood:
        print(
            f"latency at 1,000 frames/s over {len(flood_latencies)} frames while a client that never "
            f"reads floods the hub: {percentiles(flood_latencies) if flood_latencies else '-'}"
        )
        print(f"flood: {flood_line}; {drops[0] if drops else 'the flooder was NOT dropped'}")


if __name__ == "__main__":
    main()
