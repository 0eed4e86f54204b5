"""Throughput and one-way latency of the loopback CAN hub between two processes.

    python benchmarks/can_hub.py [--frames 50000] [--latency-frames 3000]

Three processes: ``econav bus`` (the hub), a sender, and this script as the receiver, all
using python-can's stock socketcand client (tcp_tune on). Phase 1 sends ``--frames`` frames
as fast as the sender can; the receiver reports frames/s between the first and last arrival.
Phase 2 sends at 1,000 frames/s with the sender's CLOCK_MONOTONIC time in the payload (one
clock for every process on the machine) and reports the one-way latency sender -> hub ->
receiver. Targets: >= 20,000 frames/s; p99 <= 1 ms at 1,000 frames/s.
"""

from __future__ import annotations

import argparse
import logging
import socket
import struct
import subprocess
import sys
import textwrap
import time

import numpy as np

from econav.protocol.bus import hub_client

SENDER = textwrap.dedent(
    """
    import logging, struct, sys, time, can
    logging.getLogger("can").setLevel(logging.ERROR)
    port, n, m = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0", tcp_tune=True)
    time.sleep(0.5)
    for i in range(n):
        bus.send(can.Message(arbitration_id=0x100, data=struct.pack("<Q", i), is_extended_id=False))
    time.sleep(1.0)
    start = time.monotonic_ns()
    for i in range(m):
        due = start + i * 1_000_000
        ahead = due - time.monotonic_ns()
        if ahead > 300_000:
            time.sleep((ahead - 200_000) / 1e9)  # sleep most of the gap: a spinning sender steals a core
        while time.monotonic_ns() < due:
            pass
        stamp = struct.pack("<Q", time.monotonic_ns())
        bus.send(can.Message(arbitration_id=0x200, data=stamp, is_extended_id=False))
    time.sleep(0.5)
    bus.shutdown()
    """
)


def main() -> None:
    parser = argparse.ArgumentParser(description="CAN hub throughput and latency")
    parser.add_argument("--frames", type=int, default=50_000)
    parser.add_argument("--latency-frames", type=int, default=3_000)
    args = parser.parse_args()
    logging.getLogger("can").setLevel(logging.ERROR)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    hub = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "econav",
            "bus",
            "--port",
            str(port),
            "--max-seconds",
            "300",
            "--status-every",
            "0",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        for _ in range(200):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.1).close()
                break
            except OSError:
                time.sleep(0.05)
        rx = hub_client(port)
        sender = subprocess.Popen(
            [sys.executable, "-c", SENDER, str(port), str(args.frames), str(args.latency_frames)]
        )
        first = last = None
        count = 0
        latencies = []
        while True:
            m = rx.recv(3.0)
            if m is None:
                break
            now = time.monotonic_ns()
            if m.arbitration_id == 0x100:
                count += 1
                first = first or time.perf_counter()
                last = time.perf_counter()
            else:
                latencies.append((now - struct.unpack("<Q", bytes(m.data))[0]) / 1e3)
        sender.wait(30)
        rx.shutdown()
    finally:
        hub.terminate()
        hub.wait(10)
    rate = (count - 1) / (last - first) if count > 1 and last and first else 0.0
    lat = np.array(latencies)
    print(f"throughput: {count}/{args.frames} frames received, {rate:,.0f} frames/s (target >= 20,000)")
    if lat.size:
        print(
            f"latency at 1,000 frames/s over {lat.size} frames: p50 {np.percentile(lat, 50):.0f} us, "
            f"p99 {np.percentile(lat, 99):.0f} us, max {lat.max():.0f} us (target p99 <= 1,000 us)"
        )


if __name__ == "__main__":
    main()
