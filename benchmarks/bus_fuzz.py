"""Fuzz the bus during real drives: hub, sim, controller and an attacker as separate processes.

    python benchmarks/bus_fuzz.py [--min-frames 200000] [--rate 400] [--max-drives 40]

Alternates the two fuzzers of :mod:`econav.sil.attacks` over the desert drive, a new seed each
drive: ``fuzz`` (every kind of frame, valid-CRC sensor frames with forged values among them: the
controller stops for good, "bus under attack") and ``fuzz_drive`` (no deliberately valid CRC:
the rover drives on under it), until at least --min-frames hostile frames were sent. Prints per
drive the frames sent, the outcome and its reason, and the checks that failed; then the frames
by kind, crashes (a Traceback in any process's output, or a controller that wrote no summary),
accepted forgeries (attacker's wheel commands the driver accepted), false goals and collisions.
Target: 0 crashes, 0 accepted forgeries, 0 collisions, 0 false goals over >= 200,000 frames.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter
from pathlib import Path

from econav.protocol.codec import PROTECTED, FrameId
from econav.sil import Expect, Scenario, ScenarioFaults, run_scenario


def kind_of(can_id: int) -> str:
    if can_id == FrameId.SYNC:
        return "SYNC"
    if can_id == FrameId.WHEEL_COMMAND:
        return "wheel command"
    if can_id == FrameId.NMT_COMMAND:
        return "NMT"
    if can_id in PROTECTED:
        return "E2E sensor/driver frames"
    if 0x700 <= can_id < 0x780:
        return "heartbeat range"
    if can_id in {int(f) for f in FrameId}:
        return "other known"
    return "unknown id"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--min-frames", type=int, default=200_000)
    p.add_argument("--rate", type=int, default=400, help="attacker frames per SYNC")
    p.add_argument("--max-drives", type=int, default=40)
    args = p.parse_args()
    by_kind: Counter[str] = Counter()
    totals = Counter()
    outcomes: Counter[str] = Counter()
    start = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.max_drives):
            if totals["frames"] >= args.min_frames:
                break
            attack = ("fuzz", "fuzz_drive")[i % 2]
            scn = Scenario(
                name=f"{attack}-{i}",
                world="desert",
                faults=ScenarioFaults(attack=attack, attack_seed=i, attack_rate=args.rate),
                expect=Expect(outcome=["goal", "stopped"]),
            )
            out = Path(tmp) / scn.name
            s = run_scenario(scn, out, progress=None)
            sent = s["attack"]["sent"]
            for key, n in sent.items():
                if key != "frames":
                    by_kind[kind_of(int(key, 16))] += n
            crashed = any("Traceback" in f.read_text(errors="replace") for f in out.glob("*.out"))
            crashed |= s["outcome"].startswith("unknown")
            failed = [c["name"] for c in s["checks"] if not c["ok"] and not c["timing"]]
            totals["frames"] += sent.get("frames", 0)
            totals["crashes"] += crashed
            totals["forgeries"] += s["attack"]["forged_commands_accepted"]
            totals["collisions"] += s["outcome"] == "collision"
            totals["false goals"] += "truthful_goal" in failed
            totals["failed checks"] += bool(failed)
            outcomes[f"{s['outcome']} ({s['reason']})"] += 1
            flags = ("  CRASH" if crashed else "") + ("  failed: " + ", ".join(failed) if failed else "")
            print(f"drive {i:2d} {attack:10s} frames {sent.get('frames', 0):7,d}  "
                  f"{s['outcome']} ({s['reason']}) at {s['sim_time_s']:.1f} s{flags}")  # fmt: skip
    print(f"\n{totals['frames']:,} hostile frames in {sum(outcomes.values())} drives, "
          f"{time.monotonic() - start:.0f} s; rate {args.rate} per SYNC")  # fmt: skip
    for kind, n in by_kind.most_common():
        print(f"  {kind:26s} {n:8,d}")
    for key in ("crashes", "forgeries", "collisions", "false goals", "failed checks"):
        label = "accepted forgeries" if key == "forgeries" else key
        print(f"  {label:26s} {totals[key]:8d}")
    for outcome, n in outcomes.most_common():
        print(f"  outcome {outcome}: {n}")


if __name__ == "__main__":
    main()
