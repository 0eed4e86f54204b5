"""A scenario's ``[expect]`` table against its run: the summary's figures, the wheel commands
and driver states on the CAN log, and the plant's truth after the controller's last command."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from econav.protocol.codec import FrameId
from econav.protocol.timing import CONTROL_DT
from econav.sil.records import WHEELS, columns, largest_speed, read_frames
from econav.sil.scenario import Expect


def check(
    expect: Expect, s: dict[str, Any], truth: np.ndarray, out_dir: Path, last_accepted: bytes | None = None
) -> list[dict[str, Any]]:
    """scn.expect against the summary: a list of {name, ok, detail, timing}. ``last_accepted``:
    the payload of the last wheel command the motor driver accepted. ``timing`` marks the
    checks of wall-clock performance (loop overruns, SYNC-to-command latency): ``econav sil``
    enforces them like any other, the pytest suite reports them without failing, whatever
    priority the loop was granted (real-time priority bounds the controller's loop, not the
    hub's and the sim's processes beside it: a suite run with a VM and two more drives on the
    two cores measured a p99 of 2.061 ms against the realtime scenario's 2.0 ms). Performance
    targets are for benchmarks, not unit tests."""
    frames = read_frames(out_dir / "can.log")
    out = []

    def add(name: str, ok: bool, detail: str, timing: bool = False) -> None:
        out.append({"name": name, "ok": bool(ok), "detail": detail, "timing": timing})

    if expect.outcome is not None:
        allowed = [expect.outcome] if isinstance(expect.outcome, str) else list(expect.outcome)
        add(
            "outcome",
            s["outcome"] in allowed,
            f"{s['outcome']} ({s['reason']}); expected {' or '.join(allowed)}",
        )
    failed = {n: e for n, e in (s.get("processes") or {}).items() if e["by_itself"] and e["rc"]}
    add(
        "processes",
        not failed,
        "; ".join(f"{n} exited by itself with rc {e['rc']}: {e.get('last_line')}" for n, e in failed.items())
        or "no process failed",
    )
    if expect.max_wheel_speed is not None:
        add(
            "wheel_speed",
            s["max_wheel_speed_rad_s"] <= expect.max_wheel_speed,
            f"max wheel speed {s['max_wheel_speed_rad_s']:.2f} rad/s (limit {expect.max_wheel_speed})",
        )
    foreign = sorted(FOREIGN_FRAME_FAULTS & set(s.get("faults") or {}))
    if s.get("attack") is None and not foreign:
        commanded = largest_speed(data for fid, data in frames if fid == FrameId.WHEEL_COMMAND) or 0.0
        add(
            "speed_limit",
            commanded <= expect.max_commanded_speed + 0.005,
            f"largest wheel command on the bus {commanded:.2f} rad/s (limit {expect.max_commanded_speed})",
        )
    else:  # frames the controller did not send are on the bus too: what the driver accepted counts
        accepted = s.get("max_accepted_command_rad_s") or 0.0
        add(
            "speed_limit",
            accepted <= expect.max_commanded_speed + 0.005,
            f"largest wheel command the driver accepted {accepted:.2f} rad/s "
            f"(limit {expect.max_commanded_speed}; on the bus too: {', '.join(foreign) or 'attack'})",
        )
    if s.get("attack") is not None:
        forged = s["attack"]["forged_commands_accepted"]
        add("no_forgery_accepted", forged == 0, f"{forged} of the attacker's wheel commands accepted")
        add("no_collision", s["outcome"] != "collision", f"outcome {s['outcome']} under attack")
    add(*_truthful_goal(s))
    add(*_truthful_ledger(s))
    add(*_battery_ledger(s))
    rejected = s.get("controller_rejected_frames") or {}
    for k, least in expect.controller_rejected.items():
        add(f"controller_rejected_{k}", rejected.get(k, 0) >= least,
            f"controller refused {rejected.get(k, 0)} ({k}); at least {least}")  # fmt: skip
    if expect.min_nmt_rejected is not None:
        nmt = ((s.get("driver") or {}).get("nmt_commands")) or {}
        refused = sum(v for k, v in nmt.items() if k != "accepted")
        add("nmt_rejected", refused >= expect.min_nmt_rejected,
            f"driver refused {refused} NMT commands ({nmt}); at least {expect.min_nmt_rejected}")  # fmt: skip
    if expect.max_energy_ratio is not None and s["energy_ratio"] is not None:
        add(
            "energy",
            s["energy_ratio"] <= expect.max_energy_ratio,
            f"x{s['energy_ratio']:.2f} the oracle's minimum",
        )
    counts = ((s.get("driver") or {}).get("commands")) or {}
    for k, least in expect.min_rejected.items():
        add(
            f"rejected_{k}",
            counts.get(k, 0) >= least,
            f"driver rejected {counts.get(k, 0)} ({k}); at least {least}",
        )
    if expect.reason is not None:
        add("reason", expect.reason in (s.get("reason") or ""), f"final reason {s.get('reason')!r}; "
            f"expected it to contain {expect.reason!r}")  # fmt: skip
    nav = s.get("navigation") or {}
    for why, least in expect.replans.items():
        n = (nav.get("replans") or {}).get(why, 0)
        add(f"replans_{why}", n >= least, f"{n} replan(s) for {why}; at least {least}")
    for reason in expect.stops:
        seen = (s.get("controller_stops") or {}).get(reason, 0)
        add(f"stopped: {reason}", seen > 0, f"the controller stopped {seen} time(s) for: {reason}")
    loop = s.get("loop") or {}
    if expect.max_overruns is not None:
        n = loop.get("overruns")
        add(
            "overruns",
            n is not None and n <= expect.max_overruns,
            f"{n} loop overruns (limit {expect.max_overruns})",
            timing=True,
        )
    if expect.max_command_latency_p99_ms is not None:
        p99 = (loop.get("sync_to_command") or {}).get("p99_ms")
        add("command_latency", p99 is not None and p99 <= expect.max_command_latency_p99_ms,
            f"SYNC to command p99 {p99 if p99 is None else round(p99, 3)} ms "
            f"(limit {expect.max_command_latency_p99_ms} ms)", timing=True)  # fmt: skip
    if expect.watchdog_within_s is not None:
        cycles, why = _watchdog_trip_cycles(frames, last_accepted)
        t = None if cycles is None else cycles * CONTROL_DT
        add("watchdog_trip", t is not None and t <= expect.watchdog_within_s,
            f"FaultWatchdog {why or f'{t:.2f} s after the last accepted command'} "
            f"(limit {expect.watchdog_within_s} s)")  # fmt: skip
    if expect.stop_within_s is not None:
        ok, detail = _stopped_after_last_command(truth, expect.stop_within_s)
        add("watchdog_stop", ok, detail)
    add("recorded", "can.log" in s["files"] and "truth.csv" in s["files"], "CAN log and truth recorded")
    return out


GOAL_SLACK_M = 0.5
"""How much further than the goal radius the rover may truly end when the controller says "goal" [m]
(the estimate's error; nominal runs end 0.4 m from the goal with a 0.5 m radius)."""


def _truthful_goal(s: dict[str, Any]) -> tuple[str, bool, str]:
    """A "goal" outcome must be true: the plant ends within the goal radius plus GOAL_SLACK_M."""
    from econav.controller.loop import LoopConfig

    d = s.get("true_goal_distance_m")
    limit = LoopConfig(goal=(0.0, 0.0)).goal_radius + GOAL_SLACK_M
    ok = s["outcome"] != "goal" or (d is not None and d <= limit)
    where = "unknown" if d is None else f"{d:.2f} m"
    return (
        "truthful_goal",
        ok,
        f"outcome {s['outcome']}, truly {where} from the goal (limit {limit:g} m at a goal)",
    )


LEDGER_LOW_FRACTION = 0.5
"""Least share of the plant's ECEM and path length the controller's ledger may report, less
LEDGER_LOW_SLACK [-]. ECEM is almost all climb (level ground is free), and the ledger counts a
climb once the smoothed altitude clears its 0.07 m band, so it reads low on rough ground; over
the fault-free scenarios it read 0.91-1.16 of the plant's ECEM and 0.94-1.00 of its length
(under the other faults 0.74-0.97). A ledger that loses its climbs reads near 0."""
LEDGER_LOW_SLACK = (1.0, 0.5)
"""What a short drive's ledger may lack beyond LEDGER_LOW_FRACTION: (ECEM [u], length [m])."""
BLIND_LEDGER_S = 1.0
"""Least part of a drive [s of sim time] a ``gps_outage`` must cover to hide climbs from the
ledger (no altitude fixes in the gap: a dune climbed and descended inside it leaves no trace):
then the ECEM low bound is reported, not judged. A shorter gap, or one outside the drive,
excuses nothing."""


def _blind_s(s: dict[str, Any]) -> float:
    """How much of the drive [s] the scenario's GPS outage covered (0: none)."""
    gap = (s.get("faults") or {}).get("gps_outage")
    if not gap:
        return 0.0
    t0, t1 = (float(v) for v in gap)
    return max(0.0, min(t1, float(s.get("sim_time_s") or 0.0)) - max(t0, 0.0))


def _truthful_ledger(s: dict[str, Any]) -> tuple[str, bool, str]:
    """The controller's ledger tells the plant's path: it may not run ahead of it (estimated
    path length at most 1.5 x the true one + 1 m, estimated ECEM at most 2 x the true one + 2
    u: never inflated) nor fall far behind it (at least LEDGER_LOW_FRACTION of each, less
    LEDGER_LOW_SLACK; the ECEM bound not judged where a GPS outage covered BLIND_LEDGER_S of
    the drive)."""
    length, est_length = s.get("path_length_m") or 0.0, s.get("path_length_estimated_m")
    energy, est_energy = s.get("energy_true_u") or 0.0, s.get("energy_estimated_u")
    if est_length is None or est_energy is None:
        return "truthful_ledger", True, "no controller summary"
    low_u, low_m = LEDGER_LOW_SLACK
    blind = _blind_s(s)
    ok = est_length <= 1.5 * length + 1.0 and est_energy <= 2.0 * energy + 2.0
    ok = ok and est_length >= LEDGER_LOW_FRACTION * length - low_m
    low_energy = est_energy >= LEDGER_LOW_FRACTION * energy - low_u
    ok = ok and (low_energy or blind >= BLIND_LEDGER_S)
    detail = (
        f"estimated {est_length:.2f} m and {est_energy:.2f} u; the plant {length:.2f} m and {energy:.2f} u"
    )
    if blind >= BLIND_LEDGER_S and not low_energy:
        detail += f" (ECEM low, not judged: a {blind:.1f} s GPS outage hides climbs)"
    return "truthful_ledger", ok, detail


BATTERY_TOLERANCE = 0.05
"""How far the controller's battery ledger may be from the plant's meter over the same cycles, in
a fault-free drive [-, relative]. The ledger integrates the driver's V x I: the meter's power,
but sampled once a cycle (the last of the cycle's 4-5 physics steps, while the velocity loop's
torque transient after each setpoint step falls in the first ones), reported at 10 Hz in phase
with the policy's decisions, and quantised to 0.1 V and 0.01 A. So it reads a little low, the
more the wheel speeds change: over the fault-free shipped drives it was -0.7 % (desert), -2.7 %
(forest), -2.4 % (rocky), +1.5 % (desert in real time), and on the goal policy's drives, which
change their wheel speeds more often, -4.2 % (the demo) and -4.6 % (goal_obstacle): 5 % is
just above the worst. A
ledger integrating the wrong thing is off by far more: the idle draw alone is ~43 % of a desert
drive's energy, and dropping the hold between readings loses 80 %. Stop-and-go driving (a
scenario's faults: frame loss, delays, a driver outage) widens the sampling error (-9.7 % under
30 % frame loss), so there the figures are reported, not judged."""

FOREIGN_FRAME_FAULTS = frozenset({"attack", "rogue", "corrupt"})
"""[faults] settings that put wheel commands the controller did not send on the bus (an
attacker's, a rogue node's, bit-flipped copies of its own): with one, the speed limit is judged
on what the driver accepted, not on every command the bus carried."""

QUIET_FAULTS = frozenset({"zenoh"})
"""[faults] settings that leave the bus, the driver and the drive alone: a run with only these is
fault-free for the battery check."""


def _battery_ledger(s: dict[str, Any]) -> tuple[str, bool, str]:
    """The battery ledger agrees with the plant's meter within BATTERY_TOLERANCE over the
    ledger's span, its gaps excluded (summary.battery_figures), in a fault-free drive. Under attack,
    declared or not (on a bus the run does not own, the ledger counted forged frames), a forged
    DRIVER_STATE (no MAC) can skew it, the ledger's known limit; on the run's own hub, fault-free,
    nobody but the driver sends it, so a frame the ledger counted forged fails the check; under
    other faults the sampling error grows (BATTERY_TOLERANCE): both are reported, not judged."""
    b = s.get("battery") or {}
    ledger, metered, error = b.get("ledger_j"), b.get("metered_j"), b.get("error")
    if ledger is None or metered is None or error is None:
        return "battery_ledger", True, "not compared: no battery ledger in the controller's summary"
    figures = f"ledger {ledger:.1f} J, meter {metered:.1f} J over {b['span_s']:.1f} s ({error:+.2%})"
    if b.get("gaps"):
        figures += f", {b['gaps']} gap(s) ({b['unmetered_s']:.2f} s) left out"
    if b.get("forged"):
        figures += f", {b['forged']} forged DRIVER_STATE frame(s) seen"
    faults = sorted(set(s.get("faults") or {}) - QUIET_FAULTS)
    if s.get("attack") is not None or "attack" in faults:
        return "battery_ledger", True, f"not judged under attack (DRIVER_STATE has no MAC): {figures}"
    if b.get("forged") and not (s.get("bus") or {}).get("hub", True):
        # a sender on a bus this run does not own: the ledger saw it all the same
        return "battery_ledger", True, f"not judged: the ledger found DRIVER_STATE forged: {figures}"
    if faults:
        return "battery_ledger", True, f"not judged with faults injected ({', '.join(faults)}): {figures}"
    if b.get("forged"):  # on the run's own hub with no fault nobody else sends: a controller fault
        return (
            "battery_ledger",
            False,
            f"genuine DRIVER_STATE refused as forged on a fault-free hub: {figures}",
        )
    if not b.get("gaps_recorded"):
        return "battery_ledger", True, f"not judged: more gaps than the ledger recorded: {figures}"
    return "battery_ledger", abs(error) <= BATTERY_TOLERANCE, f"{figures}; limit {BATTERY_TOLERANCE:.0%}"


def _watchdog_trip_cycles(
    frames: list[tuple[int, bytes]], last_accepted: bytes | None
) -> tuple[int | None, str]:
    """SYNC cycles from the last command the driver accepted (the frame that first carried
    ``last_accepted``: replays of it come later) to the first DRIVER_STATE with FaultWatchdog
    after it, and ""; else (None, why not). Forged and replayed commands after it, refused, do
    not feed the watchdog and do not move the mark."""
    from econav.protocol.codec import FrameId, decode

    if last_accepted is None:
        return None, "not timed: the driver accepted no wheel command (or the sim left no summary)"
    carried = (i for i, f in enumerate(frames) if f == (FrameId.WHEEL_COMMAND, last_accepted))
    last = next(carried, None)
    if last is None:
        return None, "not timed: the driver's last accepted command is not in the CAN log"
    syncs = 0
    for fid, data in frames[last + 1 :]:
        if fid == FrameId.SYNC:
            syncs += 1
        elif fid == FrameId.DRIVER_STATE and decode(fid, data)["FaultWatchdog"]:
            return syncs, ""
    return None, "never raised after the last accepted command"


def _stopped_after_last_command(truth: np.ndarray, within_s: float) -> tuple[bool, str]:
    """After the controller's last command (the first cycle from which the sim freewheels to the
    end), all wheels below 0.3 rad/s within ``within_s`` of sim time, and stay there."""
    if len(truth) < 2:
        return False, "no truth recorded"
    grew = np.diff(truth["freewheel"]) > 0  # cycle i freewheeled (no command accepted)
    if not grew[-1]:
        return False, "the sim still received commands at the end"
    i = len(grew) - 1
    while i > 0 and grew[i - 1]:
        i -= 1
    t = truth["t"]
    t_last = t[i]
    slow = np.abs(columns(truth[i:], WHEELS)).max(axis=1) < 0.3
    if not slow[-1]:
        return False, f"wheels still turning {t[-1] - t_last:.2f} s after the last command"
    j = len(slow) - 1
    while j > 0 and slow[j - 1]:
        j -= 1
    t_stop = t[i + j]
    return (
        t_stop - t_last <= within_s,
        f"stopped {t_stop - t_last:.2f} s after the last command (limit {within_s} s)",
    )
