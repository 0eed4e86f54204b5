"""SYNC -> wheel command latency on SocketCAN (vcan0) beside the loopback hub, on one machine.

The nominal lockstep drive runs alternately over the SIL's own hub and over vcan0 (no hub:
the SIL's own reader logs the bus), ``--rounds`` times each, cut short after ``--cycles``. For
every SYNC in a drive's can.log the time to the next wheel command is the latency the rover
would see: the SYNC's trip to the controller, its cycle, and the command's trip back, as
stamped by the bus (the hub's clock on receipt; on vcan0 the kernel's receive timestamps).

Needs vcan0 (a Linux host with vcan, or the VM: under software emulation the absolute figures
say nothing about a board, so the result is the ratio vcan0 / hub):

    python3 hil_tests/vcan/vm.py run -- .venv/bin/python benchmarks/vcan_latency.py
    python benchmarks/vcan_latency.py --logs HUB/can.log VCAN/can.log   # two runs' first cycles
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from econav.protocol.codec import FrameId

VCAN0 = {"interface": "socketcan", "channel": "vcan0"}
NOMINAL = Path(__file__).resolve().parent.parent / "hil_tests" / "scenarios" / "nominal.toml"


def sync_to_command_ms(log: Path) -> np.ndarray:
    """For each SYNC in a python-can log, the time to the next wheel command [ms]."""
    import can

    t_sync: float | None = None
    lat = []
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            if msg.is_error_frame:
                continue
            if msg.arbitration_id == FrameId.SYNC:
                t_sync = msg.timestamp
            elif msg.arbitration_id == FrameId.WHEEL_COMMAND and t_sync is not None:
                lat.append(msg.timestamp - t_sync)
                t_sync = None
    return np.array(lat) * 1e3


def figures(a: np.ndarray) -> dict[str, float]:
    return {
        "n": len(a),
        "p50_ms": float(np.median(a)),
        "p90_ms": float(np.percentile(a, 90)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


def drive(bus: dict[str, str] | None, out: Path, cycles: int) -> np.ndarray:
    from econav.sil import load_scenario, run_scenario

    scn = load_scenario(NOMINAL)
    slow = os.environ.get("ECONAV_IN_VCAN_VM") == "1"
    scn = replace(scn, max_cycles=cycles, expect=replace(scn.expect, outcome=["driving", "goal"]))
    if slow:
        scn = replace(scn, start_timeout_s=600.0, max_seconds=1500.0, lockstep_timeout_s=5.0)
    summary = run_scenario(scn, out, progress=None, bus=bus)
    if not summary["passed"]:
        failed = [c for c in summary["checks"] if not c["ok"]]
        raise SystemExit(f"{out}: the drive failed its checks: {failed}")
    return sync_to_command_ms(out / "can.log")


def report(results: dict[str, list[np.ndarray]]) -> dict[str, object]:
    table: dict[str, object] = {}
    for name, arrays in results.items():
        f = figures(np.concatenate(arrays))
        table[name] = f
        line = f"  {name:5s} {f['n']:6d} pairs  p50 {f['p50_ms']:7.3f}  p90 {f['p90_ms']:7.3f}  "
        line += f"p99 {f['p99_ms']:7.3f}  max {f['max_ms']:8.3f} ms"
        print(line)
    if {"hub", "vcan0"} <= table.keys():
        hub, vc = table["hub"], table["vcan0"]
        assert isinstance(hub, dict) and isinstance(vc, dict)
        ratio = {k: vc[k] / hub[k] for k in ("p50_ms", "p90_ms", "p99_ms")}
        table["ratio_vcan0_to_hub"] = ratio
        print("  vcan0 / hub: " + "  ".join(f"{k[:3]} {v:.2f}x" for k, v in ratio.items()))
    return table


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=1, help="drives over each bus, alternating")
    p.add_argument("--cycles", type=int, default=600, help="cut each drive after this many cycles")
    p.add_argument("--logs", nargs=2, type=Path, metavar=("HUB.log", "VCAN0.log"), help="figures of two runs")
    p.add_argument("--json", type=Path, help="write the figures here")
    args = p.parse_args()
    results: dict[str, list[np.ndarray]] = {"hub": [], "vcan0": []}
    if args.logs:
        hub, vc = sync_to_command_ms(args.logs[0]), sync_to_command_ms(args.logs[1])
        n = min(len(hub), len(vc))  # the same cycles of both (a drive cut short, another not)
        results = {"hub": [hub[:n]], "vcan0": [vc[:n]]}
        print(f"SYNC -> wheel command, the first {n} cycles of {args.logs[0]} (hub), {args.logs[1]} (vcan0):")
    else:
        started = time.monotonic()
        with tempfile.TemporaryDirectory() as tmp:
            for r in range(args.rounds):
                for name, bus in (("hub", None), ("vcan0", VCAN0)):
                    results[name].append(drive(bus, Path(tmp) / f"{name}-{r}", args.cycles))
        print(f"SYNC -> wheel command, nominal lockstep drive, {args.rounds} x {args.cycles} cycles per bus, "
              f"{time.monotonic() - started:.0f} s:")  # fmt: skip
    table = report(results)
    if args.json:
        args.json.write_text(json.dumps(table, indent=2) + "\n")


if __name__ == "__main__":
    main()
