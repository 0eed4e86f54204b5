"""CPU cost of the onboard controller's 50 Hz cycle, in process: no bus, no threads, no hub.

    python benchmarks/cycle_cost.py [--cycles 5000] [--policy policies/desert.onnx] [--profile]
                                    [--codec] [--no-telemetry]

An OnboardController with the shipped policy (through the validating loader) is fed the frames
the simulated rover sends each cycle, in its order (econav.firmware_sim.rover_sim: encoders,
compass, range every cycle, GPS position and altitude at 5 Hz, the driver's state and heartbeat
at 10 Hz, the driver's diagnostics and the other nodes' heartbeats at 1 Hz, then a signed SYNC),
for a rover driving a 4 m circle round the desert world's start with sensor noise (seeded), so
the estimator fuses every measurement and the policy decides every fifth cycle. The frames are
made before the timed loop; each frame is handed to ``receive`` with the cycle index a runner in
sync mode gives it (the last accepted SYNC's), SYNC to ``on_sync``, and then
``cycle(k, k)`` runs and its frames are wrapped in ``can.Message`` for a bus that drops them.

Timed with time.perf_counter_ns and the garbage collector handled as ControllerRunner.run does
(gc.freeze, gc.disable, gc.collect(0) every GC_EVERY cycles outside the timing). Prints, over
the cycles after ``--warmup``, p50 / p99 / max [ms] of

* compute: ``cycle()`` plus wrapping its frames, what ControllerRunner records as compute, also
  split into the cycles that ran the policy (every fifth) and the others;
* receive per frame, by frame, and on_sync per SYNC;
* loop CPU per cycle: compute plus every receive and on_sync of that cycle;
* telemetry: building the cycle's telemetry dict (the runner does it after sending, with a sink).

``--profile`` adds a cProfile top-20 (by own time) of the whole loop; ``--codec`` adds, per
frame, cantools' own decode_message and Message.encode against the codec's decode and encode in
this process, a same-run ratio that a loaded machine does not skew. Target (controller issue
16): compute p50 <= 0.1 ms, p99 <= 0.3 ms on a quiet machine.

To time another version of the code with this file, put a tree of it first on the path and run
from outside the repository (the editable install maps ``econav`` to the working tree):
``cd /tmp && PYTHONPATH=<tree with econav/> python /path/to/benchmarks/cycle_cost.py --policy ...``,
the tree laid out as .ci/typecheck lays it out.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import math
import pstats
import sys
import time
from collections import defaultdict

import can
import numpy as np

from econav.controller.loop import LoopConfig, OnboardController, Status
from econav.controller.policy import OnnxPolicy
from econav.controller.runner import GC_EVERY
from econav.protocol.codec import FrameEncoder, FrameId, NmtState, NodeId, database, decode, heartbeat_id
from econav.protocol.secoc import DEVELOPMENT_KEY
from econav.protocol.sync import encode_sync
from econav.protocol.timing import CONTROL_DT, GPS_EVERY, HEARTBEAT_EVERY, SLOW_EVERY
from econav.protocol.vehicle import VEHICLE

RADIUS_M = 4.0
"""Radius of the circle the fed rover drives [m]."""
SPEED = 0.5
"""Its ground speed [m/s]."""
Frames = list[tuple[int, bytes]]


def stream(cycles: int, start: tuple[float, float], yaw: float, seed: int = 0) -> list[tuple[Frames, bytes]]:
    """Per cycle: the rover's frames in the order rover_sim sends them, and the SYNC payload."""
    rng = np.random.default_rng(seed)
    enc = FrameEncoder()
    omega = SPEED / RADIUS_M
    cx, cy = start[0] - RADIUS_M * math.sin(yaw), start[1] + RADIUS_M * math.cos(yaw)  # left turn
    r, half_track = VEHICLE.wheel_radius, VEHICLE.track / 2
    w_left, w_right = (SPEED - omega * half_track * 2) / r, (SPEED + omega * half_track * 2) / r
    out = []
    for k in range(cycles):
        t = k * CONTROL_DT
        psi = yaw + omega * t
        x, y = cx + RADIUS_M * math.sin(psi), cy - RADIUS_M * math.cos(psi)
        wl, wr = w_left + rng.normal(0, 0.05), w_right + rng.normal(0, 0.05)
        near = 0.6 + 1.4 * abs(math.sin(0.2 * t))  # something passes in front now and then
        frames = [
            (FrameId.MOTOR_STATUS, {"SpeedFL": wl, "SpeedFR": wr, "SpeedRL": wl, "SpeedRR": wr}),
            (FrameId.COMPASS, {"Heading": min((psi + rng.normal(0, 0.03)) % (2 * math.pi), 6.2831)}),
            (FrameId.RANGE, {"Bumper": 0, "RangeLeft": min(near, 2.0), "RangeRight": 2.0}),
        ]
        if k % GPS_EVERY == 0:
            gx, gy = x + rng.normal(0, 0.05), y + rng.normal(0, 0.05)
            frames += [
                (FrameId.GPS_POSITION, {"Fix": 1, "PosX": gx, "PosY": gy}),
                (FrameId.GPS_ALTITUDE, {"Satellites": 12, "Altitude": 0.05 * x + rng.normal(0, 0.02)}),
            ]
        if k % HEARTBEAT_EVERY == 0:
            state = {"State": 3, "FaultWatchdog": 0, "FaultOvercurrent": 0, "FaultUndervoltage": 0,
                     "FaultNotOperational": 0, "FaultAuthentication": 0, "BusVoltage": 12.4,
                     "Current": 2.0 + rng.normal(0, 0.1), "CommandAge": 20}  # fmt: skip
            frames += [(FrameId.DRIVER_STATE, state), (heartbeat_id(NodeId.DRIVER), {"NmtState": 5})]
        if k % SLOW_EVERY == 0:
            diag = {"RejectedCrc": 0, "RejectedCounter": 0, "RejectedMac": 0, "RejectedReplay": 0,
                    "RejectedMalformed": 0, "WatchdogTrips": 0, "Accepted": k % 65536}  # fmt: skip
            frames.append((FrameId.DRIVER_DIAG, diag))
            for node in (NodeId.SIM, NodeId.GPS, NodeId.COMPASS, NodeId.RANGE):
                frames.append((heartbeat_id(node), {"NmtState": int(NmtState.OPERATIONAL)}))
        out.append(([(fid, enc.encode(fid, sig)) for fid, sig in frames], encode_sync(DEVELOPMENT_KEY, k)))
    return out


class NullBus:
    """Takes the frames a cycle sends and drops them."""

    def send(self, msg: can.Message) -> None:
        pass


def run(
    controller: OnboardController, feed: list[tuple[Frames, bytes]], telemetry: bool, warmup: int
) -> dict[str, list[int]]:
    """Feed every cycle to the controller; per-call times [ns] by what was timed (the compute of
    the cycles that ran the policy, and of the others, from cycle ``warmup`` on)."""
    clock = time.perf_counter_ns
    bus = NullBus()
    times: dict[str, list[int]] = defaultdict(list)
    names = {int(f): f.name for f in FrameId}
    recv = {fid: times[f"receive {name}"] for fid, name in names.items()}
    compute, loop, sync_t, tele = times["compute"], times["loop"], times["on_sync"], times["telemetry"]
    deciding: list[tuple[int, int]] = []
    other: list[tuple[int, int]] = []
    sync_k: int | None = None
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for n, (frames, sync) in enumerate(feed):
            spent = 0
            k_now = sync_k if sync_k is not None else 0
            for fid, data in frames:
                t0 = clock()
                controller.receive(fid, data, k_now)
                dt = clock() - t0
                recv[fid].append(dt)
                spent += dt
            t0 = clock()
            k = controller.on_sync(sync, n * CONTROL_DT)
            dt = clock() - t0
            sync_t.append(dt)
            spent += dt
            if k is None:
                raise RuntimeError(f"SYNC {n} refused: {controller.counters.rejected}")
            sync_k = k
            decisions = controller.counters.decisions
            t0 = clock()
            out = controller.cycle(k, k)
            for frame_id, data in out.frames:
                bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
            dt = clock() - t0
            compute.append(dt)
            (deciding if controller.counters.decisions != decisions else other).append((n, dt))
            loop.append(spent + dt)
            if telemetry:
                t0 = clock()
                out.telemetry  # noqa: B018 - built for its cost
                tele.append(clock() - t0)
            if (n + 1) % GC_EVERY == 0:
                gc.collect(0)
    finally:
        gc.enable()
        gc.unfreeze()
    times["compute, deciding"] = [dt for n, dt in deciding if n >= warmup]
    times["compute, not deciding"] = [dt for n, dt in other if n >= warmup]
    return times


def row(label: str, ns: list[int] | np.ndarray) -> str:
    a = np.asarray(ns, dtype=np.float64) / 1e6
    return (f"{label:<30} {len(a):>7} {np.median(a):>9.4f} {np.percentile(a, 99):>9.4f} "
            f"{a.max():>9.4f}")  # fmt: skip


def report(times: dict[str, list[int]], warmup: int, per_cycle: dict[str, int]) -> None:
    """The table; per-frame rows skip the frames of the warm-up cycles."""
    print(f"{'[ms]':<30} {'n':>7} {'p50':>9} {'p99':>9} {'max':>9}")
    for key in ("compute", "compute, deciding", "compute, not deciding", "loop", "on_sync", "telemetry"):
        if times.get(key):
            label = {"loop": "loop CPU per cycle", "compute": "compute (cycle + send)"}.get(key, key)
            print(row(label, times[key] if key.startswith("compute,") else times[key][warmup:]))
    frames: list[int] = []
    for key in sorted(k for k in times if k.startswith("receive ")):
        skip = warmup * per_cycle[key] // max(1, per_cycle["cycles"])
        v = times[key][skip:]
        if v:
            frames += v
            print(row(key, v))
    print(row("receive, every frame", frames))


def codec_ratio(feed: list[tuple[Frames, bytes]], repeats: int = 2000) -> None:
    """cantools' decode_message / Message.encode against the codec's decode / FrameEncoder.encode
    (which adds the E2E counter and CRC of a protected frame), per frame, in blocks taken in turn
    in this process (the same machine state for all four)."""
    db = database()
    clock = time.perf_counter_ns
    seen: dict[int, bytes] = {}
    for frames, sync in feed[: SLOW_EVERY + 1]:
        for fid, data in [*frames, (FrameId.SYNC, sync)]:
            seen.setdefault(fid, data)
    print(f"\n{'frame [us per call, median]':<28} {'cantools dec':>12} {'decode':>8} {'ratio':>6} "
          f"{'cantools enc':>12} {'encode':>8} {'ratio':>6}")  # fmt: skip
    total = np.zeros(4)
    for fid, data in sorted(seen.items()):
        msg = db.get_message_by_frame_id(fid)
        values = decode(fid, data)
        enc = FrameEncoder()
        raw = {k: int(v) if float(v).is_integer() else v for k, v in values.items()}
        fns = (
            lambda: db.decode_message(fid, data, decode_choices=False, scaling=True),  # noqa: B023
            lambda: decode(fid, data),  # noqa: B023
            lambda: msg.encode(raw, scaling=True, strict=True),  # noqa: B023
            lambda: enc.encode(fid, raw),  # noqa: B023
        )
        blocks: list[list[float]] = [[] for _ in fns]
        for _ in range(5):  # the four in turn, five times over
            for fn, block in zip(fns, blocks, strict=True):
                t0 = clock()
                for _ in range(repeats // 5):
                    fn()
                block.append((clock() - t0) / (repeats // 5))
        med = [float(np.median(b)) / 1e3 for b in blocks]
        total += med
        name = FrameId(fid).name
        print(f"{name:<28} {med[0]:>12.2f} {med[1]:>8.2f} {med[0] / med[1]:>6.1f} "
              f"{med[2]:>12.2f} {med[3]:>8.2f} {med[2] / med[3]:>6.1f}")  # fmt: skip
    print(f"{'sum over the frames':<28} {total[0]:>12.2f} {total[1]:>8.2f} {total[0] / total[1]:>6.1f} "
          f"{total[2]:>12.2f} {total[3]:>8.2f} {total[2] / total[3]:>6.1f}")  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=5000, help="timed cycles (after the warm-up)")
    p.add_argument("--warmup", type=int, default=200, help="cycles run first and left out of the figures")
    p.add_argument("--policy", default="policies/desert.onnx")
    p.add_argument("--profile", action="store_true", help="also print a cProfile top-20 of the loop")
    p.add_argument("--codec", action="store_true", help="also time cantools against the codec per frame")
    p.add_argument("--no-telemetry", action="store_true", help="do not build telemetry each cycle")
    args = p.parse_args()
    policy = OnnxPolicy(args.policy)
    world = policy.metadata.world
    if world is None:
        raise SystemExit(f"{args.policy} is goal-conditioned; this benchmark drives a fixed-goal policy")
    total = args.warmup + args.cycles
    feed = stream(total, world.start, world.start_yaw)
    per_cycle: dict[str, int] = defaultdict(int, cycles=total)
    for frames, _ in feed:
        for fid, _ in frames:
            per_cycle[f"receive {FrameId(fid).name}"] += 1

    def controller() -> OnboardController:
        config = LoopConfig(goal=world.goal, obs_spec=policy.metadata.obs_spec)
        return OnboardController(policy, DEVELOPMENT_KEY, config)

    c = controller()
    times = run(c, feed, not args.no_telemetry, args.warmup)
    print(f"cycle_cost: {args.cycles} cycles after {args.warmup} warm-up, {args.policy}, "
          f"python {sys.version.split()[0]}")  # fmt: skip
    print(f"  controller: status {c.status.value} ({c.reason}), {c.counters.decisions} decisions, "
          f"{c.counters.frames} frames, rejected {c.counters.rejected or 'none'}, "
          f"estimator gates {c.estimator.counts}")  # fmt: skip
    if c.status is not Status.DRIVING or c.counters.rejected:
        raise SystemExit("the fed rover must be driving with no frame refused: the figures would mislead")
    report(times, args.warmup, per_cycle)
    if args.profile:
        prof = cProfile.Profile()
        c = controller()
        prof.enable()
        run(c, feed, not args.no_telemetry, args.warmup)
        prof.disable()
        print(f"\ncProfile of the same {total} cycles (receive, on_sync, cycle, telemetry), by own time:")
        pstats.Stats(prof).sort_stats("tottime").print_stats(20)
    if args.codec:
        codec_ratio(feed)


if __name__ == "__main__":
    main()
