"""Soak: one long real-time drive over the bus, watching every process for leaks.

    python benchmarks/soak.py [--minutes 10] [--rt-priority 50] [--out runs/soak]

A SIL drive (``econav sil`` machinery: hub, simulated rover, controller, Zenoh recorder) in real
time on held-out desert world 5001 with the goal-conditioned policy, patrolling between START
and GOAL, a pair of the held-out bank (``Scenario.patrol``: the next goal is sent on Zenoh each
time the rover nears the current one, so the controller plans again and again) for
``--minutes``, the controller's loop thread SCHED_FIFO at ``--rt-priority`` (0: normal). The
hub and the sim stand in for the bus and its hardware nodes (the motor driver, the sensors, the
SYNC master), which on a rover are microcontrollers that no onboard process can starve: with
``--hardware-priority N`` (default 40, below the controller's; 0: normal) every thread of theirs
runs SCHED_FIFO at N once they start. At normal priority a busy machine stalls the sim, which then
catches up with the wall clock in a burst of cycles whose commands its driver refuses as stale.

Every ``--sample-s`` (60) from the first minute on it records each process's resident memory
(VmRSS) and open file descriptors (``/proc``): the hub, the sim, the controller, its planner
process; and the sizes of the run's logs. At the end it prints those, the growth after the
first sample, the loop's overruns, the frames the controller and the motor driver rejected (a
fault-free bus: each one is a genuine frame refused), and whether real-time priority was
granted. Targets (real-time issue): RSS growth <= 2 MB per process after the first minute, no
genuine frame rejected, no overrun with real-time priority.
"""

from __future__ import annotations

import argparse
import os
import threading
import time
from pathlib import Path
from typing import Any

WORLD, SEED = "desert", 5001
START, GOAL = (-3.8, -5.8), (-8.2, 6.9)
RSS_GROWTH_LIMIT_MB = 2.0


def descendants(root: int) -> dict[int, str]:
    """pid -> role of every process below ``root`` (from /proc: parent links, command lines)."""
    parent: dict[int, int] = {}
    cmd: dict[int, str] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                parent[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd[int(d)] = f.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
    out: dict[int, str] = {}
    todo = [root]
    while todo:
        p = todo.pop()
        for child, par in parent.items():
            if par == p and child not in out:
                out[child] = role(cmd.get(child, ""))
                todo.append(child)
    return out


def role(cmdline: str) -> str:
    for name in ("bus", "sim", "run"):
        if f"econav {name} " in cmdline:
            return {"run": "controller"}.get(name, name)
    if "multiprocessing" in cmdline:
        return "planner"
    return cmdline.split(" ")[0].rsplit("/", 1)[-1] or "?"


def sample(pid: int) -> tuple[float, int] | None:
    """(VmRSS [MB], open fds) of a process, None if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            rss = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
        return rss / 1024, len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, StopIteration):
        return None


def hardware_realtime(priority: int, done: threading.Event) -> list[str]:
    """Give every thread of the hub and the sim SCHED_FIFO ``priority`` once both run; returns
    what it set ("bus pid 123: 2 threads", ...)."""
    out: list[str] = []
    deadline = time.monotonic() + 60.0
    while not done.is_set() and time.monotonic() < deadline and len(out) < 2:
        for pid, name in descendants(os.getpid()).items():
            if name in ("bus", "sim") and not any(o.startswith(f"{name} ") for o in out):
                tasks = os.listdir(f"/proc/{pid}/task")
                for tid in tasks:
                    os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
                out.append(f"{name} pid {pid}: {len(tasks)} threads")
        time.sleep(0.2)
    return out


def main() -> None:
    from econav.sil import run_scenario
    from econav.sil.scenario import Expect, Scenario, ScenarioFaults

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rt-priority", type=int, default=50, help="0: normal priority")
    ap.add_argument("--hardware-priority", type=int, default=40, help="the hub and the sim; 0: normal")
    ap.add_argument("--sample-s", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=Path(f"runs/soak-{time.strftime('%Y%m%d-%H%M%S')}"))
    args = ap.parse_args()
    seconds = args.minutes * 60
    scn = Scenario(
        name="soak", world=WORLD, world_seed=SEED, realtime=True, max_seconds=seconds, start=START,
        goal=GOAL, patrol=True,
        rt_priority=args.rt_priority or None, faults=ScenarioFaults(zenoh=True), expect=Expect(outcome=None),
    )  # fmt: skip
    result: dict[str, Any] = {}
    driver = threading.Thread(target=lambda: result.update(run_scenario(scn, args.out, progress=None)))
    t0 = time.monotonic()
    driver.start()
    if args.hardware_priority:
        done = threading.Event()
        hw: list[str] = []
        setter = threading.Thread(target=lambda: hw.extend(hardware_realtime(args.hardware_priority, done)))
        setter.start()
    rows: list[tuple[float, dict[str, tuple[float, int]], dict[str, int]]] = []
    next_t = t0 + args.sample_s  # the first sample after a minute: the planner's lattice built, the logs open
    while driver.is_alive():
        driver.join(timeout=max(0.0, next_t - time.monotonic()))
        if not driver.is_alive():
            break
        procs = {}
        for pid, name in descendants(os.getpid()).items():
            got = sample(pid)
            if got is not None and name in ("bus", "sim", "controller", "planner"):
                procs[name] = got
        logs = {p.name: p.stat().st_size for p in args.out.glob("*") if p.is_file()}
        rows.append((time.monotonic() - t0, procs, logs))
        each = "  ".join(f"{n} {m:.1f} MB {fd} fds" for n, (m, fd) in sorted(procs.items()))
        print(f"{rows[-1][0]:6.0f} s  {each}  logs {sum(logs.values()) / 1e6:.1f} MB", flush=True)
        next_t += args.sample_s
    if args.hardware_priority:
        done.set()
        setter.join()
        print(f"hardware stand-ins at SCHED_FIFO {args.hardware_priority}: {'; '.join(hw) or 'none found'}")
    report(rows, result)


def report(rows: list[Any], s: dict[str, Any]) -> None:
    loop = s.get("loop") or {}
    lat = loop.get("sync_to_command") or {}
    print(f"\nsoak: {s.get('sim_time_s', 0):.0f} s of sim time, {loop.get('cycles')} cycles, "
          f"{s.get('patrol_legs')} goals sent after the first, "
          f"outcome {s.get('outcome')} ({s.get('reason')})")  # fmt: skip
    print(f"real time: {s.get('realtime')}")
    print(f"loop: overruns {loop.get('overruns')}, SYNC -> command p50/p99/max "
          f"{lat.get('p50_ms')}/{lat.get('p99_ms')}/{lat.get('max_ms')} ms")  # fmt: skip
    driver = s.get("driver") or {}
    refused = {k: v for k, v in (driver.get("commands") or {}).items() if k != "accepted" and v}
    print(f"rejected frames: controller {s.get('controller_rejected_frames') or {}}, driver {refused}")
    if len(rows) < 2:
        print("too short for growth figures")
        return
    first, last = rows[0], rows[-1]
    head = f"{'RSS first [MB]':>15} {'RSS last [MB]':>14} {'growth [MB]':>12} {'fds first/last':>15}"
    print(f"\n{'process':<11} {head}")
    for name in sorted(first[1]):
        if name not in last[1]:
            continue
        (m0, f0), (m1, f1) = first[1][name], last[1][name]
        flag = "" if m1 - m0 <= RSS_GROWTH_LIMIT_MB else f"  over the {RSS_GROWTH_LIMIT_MB:g} MB target"
        print(f"{name:<11} {m0:>15.1f} {m1:>14.1f} {m1 - m0:>12.2f} {f0:>7}/{f1:<7}{flag}")
    print("logs at the end: " + ", ".join(f"{k} {v / 1e6:.2f} MB" for k, v in sorted(last[2].items())))
    print(f"samples at {', '.join(f'{t:.0f}' for t, _, _ in rows)} s")


if __name__ == "__main__":
    main()
