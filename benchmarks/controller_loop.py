"""Onboard loop timing: period error and compute time at 50 Hz and 200 Hz, the other core loaded.

    python benchmarks/controller_loop.py [--seconds 60] [--policy policies/desert.onnx]

The controller (the shipped policy through the validating loader, the EKF, the ECEM ledger)
runs in timer mode pinned to core 0, connected to a loopback ``econav bus`` hub; a feeder
process plays a rover's sensor and driver frames at 50 Hz through the hub; the hub, the feeder
and a busy process that spins share core 1. Per
rate it prints the start error against the ideal start (p50, p99, max), the compute time per
cycle, and the overruns. Target (controller issue): p99 period error <= 1 ms and no overruns
at 50 Hz.

    python benchmarks/controller_loop.py --sync-log runs/.../can.log

instead reads a recorded real-time SIL run's CAN log and prints the end-to-end latency from each
SYNC to the wheel command answering it, as the hub timestamped both (target p99 <= 2 ms).

    python benchmarks/controller_loop.py --load [--seconds 60] [--rt-priority 50]

runs the loop in timer mode and SYNC-triggered while ordinary processes keep both cores busy
(a busy loop per core and a PyBullet env stepping random actions), first at normal priority,
then with its thread SCHED_FIFO at ``--rt-priority`` (:mod:`econav.controller.realtime`), nothing
pinned (in the real-time runs the hub and the feeder, standing in for the bus and the rover's
nodes, run SCHED_FIFO 10 below the loop: hardware no onboard process starves); for each it
prints overruns, period error, compute and SYNC -> command latency, and the
machine's steal time over the run (``/proc/stat``: time the host ran something else on our
vCPUs). Each priority's first row ("bare") is a 50 Hz Python timer loop that does nothing,
under the same load and scheduling: the floor the machine sets. Targets with real-time priority
under that load: 0 overruns at 50 Hz, period error p99 <= 0.2 ms, SYNC -> command p99 <= 1 ms.

With ``--goal-policy policies/goal.onnx`` it also runs the goal-conditioned controller at 50 Hz
on the default desert world's map, asking for a new goal every REPLAN_EVERY_S so that the
planner process (on core 1 with the hub) plans while the loop runs: the navigation issue's
target is these figures unchanged with planning on.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BARE_MAX_S = 60.0
"""Longest run of the --load benchmark's bare timer loop [s]."""
REPLAN_EVERY_S = 2.0
"""Seconds between the goals the goal-conditioned run asks for."""
CORES = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
"""The machine's cores, read before main() pins itself (children inherit the pinning)."""


def other_core() -> None:
    if len(CORES) > 1:
        os.sched_setaffinity(0, {CORES[-1]})


def spin(stop: mp.Event) -> None:  # type: ignore[valid-type]
    other_core()
    x = 0
    while not stop.is_set():  # type: ignore[attr-defined]
        x += 1


def pybullet_load(stop: mp.Event) -> None:  # type: ignore[valid-type]
    """A PyBullet env stepping random actions, as a training job would."""
    import numpy as np

    from econav.training.env import EconavEnv

    env = EconavEnv()
    rng = np.random.default_rng(0)
    try:
        env.reset(seed=0)
        while not stop.is_set():  # type: ignore[attr-defined]
            _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
            if term or trunc:
                env.reset()
    finally:
        env.close()


def busy(stop: mp.Event) -> None:  # type: ignore[valid-type]
    x = 0
    while not stop.is_set():  # type: ignore[attr-defined]
        x += 1


HARDWARE_BELOW = 10
"""With real-time priority, the hub and the feeder (the bus and the rover's nodes, which on a
rover are microcontrollers) run SCHED_FIFO this far below the loop thread."""


def hardware_fifo(pid: int, priority: int) -> None:
    """Every thread of process ``pid`` SCHED_FIFO at ``priority``."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))


def steal_s() -> float:
    """Steal time of all CPUs so far [s] (/proc/stat, USER_HZ ticks)."""
    with open("/proc/stat") as f:
        fields = f.readline().split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK")


def feeder(port: int, stop: mp.Event, sync: bool = False, pin: bool = True) -> None:  # type: ignore[valid-type]
    import can

    from econav.protocol.bus import hub_client
    from econav.protocol.codec import FrameEncoder, FrameId, NmtState, NodeId, heartbeat_id
    from econav.protocol.secoc import DEVELOPMENT_KEY
    from econav.protocol.sync import encode_sync

    if pin:
        other_core()
    bus = hub_client(port)
    enc = FrameEncoder()
    k, x, syncs = 0, -7.0, 0
    t0 = time.perf_counter()
    try:
        while not stop.is_set():  # type: ignore[attr-defined]
            x = -7.0 + (k * 0.6 * 0.02) % 14.0  # back and forth over the 20 m map
            frames = [
                (FrameId.MOTOR_STATUS, {"SpeedFL": 5.5, "SpeedFR": 5.5, "SpeedRL": 5.5, "SpeedRR": 5.5}),
                (FrameId.COMPASS, {"Heading": 0.27}),
                (FrameId.RANGE, {"Bumper": 0, "RangeLeft": 2.0, "RangeRight": 2.0}),
            ]
            if k % 10 == 0:
                frames += [(FrameId.GPS_POSITION, {"Fix": 1, "PosX": x, "PosY": -3.0}),
                           (FrameId.GPS_ALTITUDE, {"Satellites": 12, "Altitude": 0.3})]  # fmt: skip
            if k % 5 == 0:
                frames += [
                    (
                        FrameId.DRIVER_STATE,
                        {
                            "State": 3,
                            "FaultWatchdog": 0,
                            "FaultOvercurrent": 0,
                            "FaultUndervoltage": 0,
                            "FaultNotOperational": 0,
                            "FaultAuthentication": 0,
                            "BusVoltage": 12.0,
                            "Current": 1.0,
                            "CommandAge": 20,
                        },
                    ),
                    (heartbeat_id(NodeId.DRIVER), {"NmtState": int(NmtState.OPERATIONAL)}),
                ]
            payloads = [(fid, enc.encode(fid, sig)) for fid, sig in frames]
            if sync:  # the clock closes the cycle, as econav sim does
                payloads.append((FrameId.SYNC, encode_sync(DEVELOPMENT_KEY, syncs)))
                syncs += 1  # one more per SYNC sent: a skipped period skips no count
            for fid, data in payloads:
                bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            k += 1
            delay = t0 + k * 0.02 - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.02:  # late by a period or more: skip it, as a sensor node's timer does
                k = math.floor((time.perf_counter() - t0) / 0.02) + 1
    finally:
        bus.shutdown()


def loop_timing(
    policy_path: str,
    rate: float,
    seconds: float,
    log: Path | None = None,
    goal: bool = False,
    rt_priority: int | None = None,
    pin: bool = True,
) -> dict[str, object]:
    """Timer mode at ``rate``; with ``log``, sync mode (the feeder sends SYNC) and the hub logs;
    with ``goal``, a goal-conditioned policy planning on the desert map with a new goal every
    REPLAN_EVERY_S; with ``rt_priority``, the loop thread SCHED_FIFO; ``pin``: the hub and the
    feeder on the last core (else anywhere)."""
    import threading

    from econav.controller.loop import LoopConfig, OnboardController
    from econav.controller.policy import OnnxPolicy
    from econav.controller.realtime import RealtimeRequest
    from econav.controller.runner import ControllerRunner
    from econav.firmware_sim.canhub import RAW_MODE_DELAY_S
    from econav.protocol.bus import hub_client
    from econav.protocol.secoc import DEVELOPMENT_KEY
    from econav.sil import free_port, wait_port

    policy = OnnxPolicy(policy_path)
    m = policy.metadata
    sync = log is not None
    navigator = None
    if goal:
        navigator, config = goal_navigator(m.obs_spec, 1.0 / rate)
    else:
        assert m.world is not None
        config = LoopConfig(goal=m.world.goal, obs_spec=m.obs_spec, period_s=1.0 / rate)
    controller = OnboardController(policy, DEVELOPMENT_KEY, config, navigator=navigator)
    done = threading.Event()

    def ask_goals() -> None:
        goals = [(7.0, 3.0), (-7.0, 3.0)]  # off the fed rover's line y = -3: never reached
        n = 0
        while not done.wait(REPLAN_EVERY_S if n else 0.0):
            controller.request_goal(*goals[n % 2])
            n += 1

    port = free_port()
    hub = subprocess.Popen(
        [sys.executable, "-m", "econav", "bus", "--port", str(port), "--status-every", "0",
         "--max-seconds", str(seconds + 30), *(["--log", str(log)] if log else [])],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        preexec_fn=other_core if pin else None,
    )  # fmt: skip
    stop = mp.Event()
    feed = mp.Process(target=feeder, args=(port, stop, sync, pin), daemon=True)
    try:
        wait_port(port)
        bus = hub_client(port)
        time.sleep(2 * RAW_MODE_DELAY_S)
        feed.start()
        if rt_priority is not None:  # the bus and the rover's nodes: hardware nothing onboard starves
            for pid in (hub.pid, feed.pid):
                assert pid is not None
                hardware_fifo(pid, max(1, rt_priority - HARDWARE_BELOW))
        asker = threading.Thread(target=ask_goals, daemon=True)
        if navigator is not None:
            asker.start()
        try:
            runner = ControllerRunner(
                controller, bus, mode="sync" if sync else "timer", rate_hz=rate,
                realtime=RealtimeRequest(rt_priority),
            )  # fmt: skip
            steal0 = steal_s()
            stats = runner.run(max_seconds=seconds)
            steal = steal_s() - steal0
        finally:
            done.set()
            bus.shutdown()
            if navigator is not None:
                navigator.close()
    finally:
        stop.set()
        if feed.is_alive() or feed.exitcode is None:
            feed.join(5)
        hub.terminate()
        hub.wait(10)
    plans = {} if navigator is None else {"plans": navigator.plans, "goals": navigator.requested}
    extra = {"decisions": controller.counters.decisions, "steal_s": steal}
    return stats.summary() | extra | plans | {"rejected": dict(controller.counters.rejected)}


def goal_navigator(spec: object, period: float) -> tuple[object, object]:
    """A navigator on the default desert world's map, its planner process on the other core."""
    from econav.controller.battery_model import load as load_model
    from econav.controller.loop import LoopConfig
    from econav.controller.map_file import PLANNING_CLEARANCE_M
    from econav.controller.navigator import Navigator, PlannerProcess
    from econav.controller.state import ObservationSpec, area_spec
    from econav.firmware_sim.maps import survey
    from econav.firmware_sim.worldgen import make_world
    from econav.protocol.vehicle import VEHICLE

    assert isinstance(spec, ObservationSpec)
    m = survey(make_world("desert"))
    radius = VEHICLE.footprint_radius + PLANNING_CLEARANCE_M
    planner = PlannerProcess(m, load_model(), radius, VEHICLE.max_grade)
    if len(CORES) > 1:
        os.sched_setaffinity(planner.pid, {CORES[-1]})
    x0, x1, y0, y1 = m.bounds
    config = LoopConfig(goal=None, obs_spec=area_spec(x0, y0, x1 - x0, y1 - y0, spec), period_s=period)
    return Navigator(m, planner, radius, VEHICLE.max_grade), config


def sync_latency(log: Path) -> None:
    import can

    from econav.protocol.codec import FrameId

    t_sync: float | None = None
    lat = []
    for msg in can.LogReader(str(log)):
        t, fid = msg.timestamp, msg.arbitration_id
        if fid == FrameId.SYNC:
            t_sync = t
        elif fid == FrameId.WHEEL_COMMAND and t_sync is not None:
            lat.append(t - t_sync)
            t_sync = None
    a = np.array(lat) * 1e3
    print(f"{log}: {len(a)} SYNC -> wheel command pairs")
    print(f"  p50 {np.median(a):.3f} ms  p99 {np.percentile(a, 99):.3f} ms  max {a.max():.3f} ms")


def bare_timer_loop(seconds: float, priority: int | None) -> dict[str, object]:
    """The floor under the loop's figures: a 50 Hz Python timer loop doing nothing (sleep, then
    spin the last SPIN_S), with the same scheduling, in this process."""
    from econav.controller.realtime import RealtimeRequest, enter, leave
    from econav.controller.runner import SPIN_S, LoopStats

    stats = LoopStats(period=0.02)
    grant = enter(RealtimeRequest(priority))
    try:
        steal0, t0 = steal_s(), time.perf_counter()
        for n in range(1, round(seconds / 0.02) + 1):
            due = t0 + n * 0.02
            while (now := time.perf_counter()) < due - SPIN_S:
                time.sleep(due - now - SPIN_S)
            while time.perf_counter() < due:
                pass
            stats.started(time.perf_counter())
            stats.cycles += 1
        steal = steal_s() - steal0
    finally:
        leave(grant)
    return stats.summary() | {"steal_s": steal, "rejected": {}}


def under_load(policy: str, seconds: float, priority: int, rt_only: bool = False) -> None:
    """The --load comparison (module docstring); the bare loop runs at most BARE_MAX_S."""
    stop = mp.Event()
    procs = [mp.Process(target=busy, args=(stop,), daemon=True) for _ in CORES or [0]]
    procs.append(mp.Process(target=pybullet_load, args=(stop,), daemon=True))
    for q in procs:
        q.start()
    rows = []
    try:
        time.sleep(3.0)  # the env built, the load running
        runs = [("normal", None), (f"SCHED_FIFO {priority}", priority)][1 if rt_only else 0 :]
        for label, prio in runs:
            print_load_row(label, "bare", bare_timer_loop(min(seconds, BARE_MAX_S), prio))
            for mode in ("timer", "sync"):
                with tempfile.TemporaryDirectory() as d:
                    log = Path(d) / "sync.log" if mode == "sync" else None
                    s = loop_timing(policy, 50.0, seconds, log, rt_priority=prio, pin=False)
                rows.append((label, mode, s))
                print_load_row(label, mode, s)
    finally:
        stop.set()
        for q in procs:
            q.join(10)
    with open("/proc/loadavg") as f:
        print(f"load average at the end: {f.read().split()[0]}; {len(CORES)} cores, {seconds:g} s per run")


def print_load_row(label: str, mode: str, s: dict[str, object]) -> None:
    def ms(d: object) -> str:
        if not isinstance(d, dict):
            return "-"
        return f"{d['p50_ms']:.3f} / {d['p99_ms']:.3f} / {d['max_ms']:.3f}"

    rej = s["rejected"] if isinstance(s["rejected"], dict) else {}
    rejected = f"{sum(rej.values())} {rej}" if rej else "0"
    print(f"{label:<14} {mode:<5} cycles {s['cycles']}, overruns {s['overruns']}, "
          f"rejected frames {rejected}, steal {s['steal_s']:.2f} s | period error p50/p99/max "
          f"{ms(s['period_error'])} ms | compute {ms(s['compute'])} ms | "
          f"SYNC->command {ms(s['sync_to_command'])} ms", flush=True)  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--policy", default="policies/desert.onnx")
    p.add_argument("--rates", type=float, nargs="+", default=[50.0, 200.0])
    p.add_argument("--sync-log", type=Path, help="report SYNC -> command latency of a recorded CAN log")
    p.add_argument("--goal-policy", help="also time a goal-conditioned policy planning as it drives")
    p.add_argument("--load", action="store_true", help="both cores busy; normal priority, then real time")
    p.add_argument("--rt-priority", type=int, default=50, help="with --load: the loop thread's priority")
    p.add_argument("--rt-only", action="store_true", help="with --load: the real-time runs only (long soaks)")
    args = p.parse_args()
    if args.sync_log:
        sync_latency(args.sync_log)
        return
    if args.load:
        under_load(args.policy, args.seconds, args.rt_priority, args.rt_only)
        return
    if len(CORES) > 1:
        os.sched_setaffinity(0, {CORES[0]})
    stop = mp.Event()
    load = mp.Process(target=spin, args=(stop,), daemon=True)
    load.start()
    try:
        print(f"{'rate':>6} {'cycles':>7} {'overruns':>8} {'period err p50/p99/max [ms]':>28} "
              f"{'start late p50/p99/max [ms]':>28} {'compute p50/p99/max [ms]':>26}")  # fmt: skip
        runs = [(f"{rate:.0f}", args.policy, rate, False) for rate in args.rates]
        if args.goal_policy:
            runs.append(("50+plan", args.goal_policy, 50.0, True))
        for label, policy, rate, goal in runs:
            s = loop_timing(policy, rate, args.seconds, goal=goal)
            pe, e, c = s["period_error"], s["start_error"], s["compute"]
            assert isinstance(pe, dict) and isinstance(e, dict) and isinstance(c, dict)
            print(f"{label:>6} {s['cycles']:>7} {s['overruns']:>8} "
                  f"{pe['p50_ms']:>8.3f} {pe['p99_ms']:>8.3f} {pe['max_ms']:>9.3f} "
                  f"{e['p50_ms']:>8.3f} {e['p99_ms']:>8.3f} {e['max_ms']:>9.3f} "
                  f"{c['p50_ms']:>8.3f} {c['p99_ms']:>8.3f} {c['max_ms']:>8.3f}")  # fmt: skip
            assert not math.isnan(e["p99_ms"])
            if goal:
                print(f"  with planning: {s['plans']} routes planned, last goal {s['goals']}")
        with tempfile.TemporaryDirectory() as d:
            log = Path(d) / "sync.log"
            s = loop_timing(args.policy, 50.0, args.seconds, log)
            lat = s["sync_to_command"]
            assert isinstance(lat, dict)
            print(f"SYNC-triggered at 50 Hz, {s['cycles']} cycles, {s['overruns']} overruns: "
                  f"SYNC received -> command sent p50 {lat['p50_ms']:.3f} ms, "
                  f"p99 {lat['p99_ms']:.3f} ms, max {lat['max_ms']:.3f} ms")  # fmt: skip
            print("  on the bus (hub timestamps): ", end="")
            sync_latency(log)
    finally:
        stop.set()
        load.join()


if __name__ == "__main__":
    main()
