"""A SIL run's summary (summary.json): the outcome, true and estimated energy (ECEM), the plant's
metered battery energy beside the controller's battery ledger, the path, the oracle's minimum,
loop figures, rejected frames and the estimator's error against the plant's truth, from what
the processes recorded; it also draws path.png and runs the checks."""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from econav.jsonout import finite
from econav.protocol.timing import CONTROL_DT
from econav.sil.checks import check
from econav.sil.records import (
    BATTERY,
    POSITION,
    WHEELS,
    columns,
    largest_speed,
    metered_energy,
    read_json,
    read_truth,
)
from econav.sil.scenario import NO_CONTROLLER_SUMMARY, Scenario, ScenarioFaults

if TYPE_CHECKING:
    from econav.sil.attacks import AttackReport
    from econav.sil.recorder import Recorder


def summarise(
    scn: Scenario,
    out: Path,
    interrupted: bool,
    controller_killed: bool,
    rogue: dict[str, int],
    recorder: Recorder | None,
    attack: AttackReport | None = None,
    rt_refused: str | None = None,
    bus: dict[str, Any] | None = None,
    processes: dict[str, dict[str, Any]] | None = None,
    draw: bool = True,
) -> dict[str, Any]:
    """The run's summary from what the processes recorded; checks scn.expect. ``rt_refused``:
    why the OS refused the scenario's real-time settings (the drive ran without them). ``bus``:
    the bus the run joined (python-can's keyword arguments); None: the SIL's own hub.
    ``processes``: how each process ended (:meth:`econav.sil.processes.Processes.exits`).
    ``draw``: False skips path.png (a second or more of matplotlib a run; ~25 s in the VM)."""
    from econav.controller.energy import path_energy
    from econav.errors import NoRouteError
    from econav.firmware_sim.world import EXTRA_OBSTACLE_HEIGHT_M, Obstacle
    from econav.firmware_sim.worldgen import make_world
    from econav.training.oracle import Route, plan

    world = make_world(scn.world, scn.world_seed)
    truth = read_truth(out / "truth.csv")
    ctl = read_json(out / "controller.json")
    sim = read_json(out / "sim.json")
    driver = sim.get("driver") or {}
    accepted_in_order = [bytes.fromhex(h) for h in driver.pop("accepted_commands", [])]
    accepted = set(accepted_in_order)
    goal = final_goal(scn, world.goal)
    start = scn.start or world.start
    try:
        oracle: Route | None = plan(world, start, goal).min_energy
    except NoRouteError:  # a goal the controller refused: no oracle figure
        oracle = None
    points = columns(truth, POSITION)
    true_energy = path_energy(points) if len(points) > 1 else 0.0
    length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0
    wheels = np.abs(columns(truth, WHEELS))
    goal_dist = math.dist(points[-1, :2], goal) if len(points) else None
    summary: dict[str, Any] = {
        "scenario": scn.name,
        "world": scn.world,
        "policy": str(scn.policy_path),
        "mode": "realtime" if scn.realtime else "lockstep",
        "bus": {"hub": True, "interface": "socketcand"} if bus is None else {"hub": False, **bus},
        "faults": injected_faults(scn.faults),
        "interrupted": interrupted,
        "controller_killed": controller_killed,
        "outcome": ctl.get("status", NO_CONTROLLER_SUMMARY),
        "reason": ctl.get("reason"),
        "controller_interrupted_by": ctl.get("interrupted_by"),
        "processes": processes,
        "goal": goal,
        "navigation": ctl.get("navigation"),
        "true_goal_distance_m": goal_dist,
        "energy_true_u": true_energy,
        "energy_estimated_u": ctl.get("energy_estimated"),
        "path_length_m": length,
        "path_length_estimated_m": ctl.get("path_length_estimated"),
        "battery": battery_figures(truth, ctl.get("battery_ledger")),
        "sim_time_s": float(truth["t"][-1]) if len(truth) else 0.0,
        "oracle_min_energy_u": None if oracle is None else oracle.energy,
        "energy_ratio": true_energy / oracle.energy if oracle is not None and oracle.energy > 0 else None,
        "max_wheel_speed_rad_s": float(wheels.max()) if len(wheels) else 0.0,
        "max_ground_speed_m_s": _max_ground_speed(truth),
        "loop": ctl.get("loop"),
        "realtime": _realtime(scn, ctl.get("realtime"), rt_refused),
        "controller_rejected_frames": ctl.get("rejected_frames"),
        "controller_stops": ctl.get("stops"),
        "driver": driver or None,
        "max_accepted_command_rad_s": largest_speed(accepted),
        "sim": sim.get("sim"),
        "rogue_sent": rogue or None,
        "attack": None
        if scn.faults.attack is None or attack is None
        else {
            "kind": scn.faults.attack,
            "sent": dict(attack.sent),
            "forged_commands_accepted": len(accepted & attack.wheel_commands),
        },
        "alarm": ctl.get("alarm"),
        "telemetry_samples": recorder.samples if recorder is not None else None,
        "files": [],
    }
    if draw and len(points) > 1:
        from econav.firmware_sim.plot import Overlay, draw_world

        cum = np.concatenate([[0.0], np.cumsum(_segment_energies(points))])
        overlays = [Overlay(points, "driven", energy=cum)]
        title = f"{scn.name}: {summary['outcome']}, {true_energy:.2f} u"
        if oracle is not None:
            overlays.insert(0, Overlay(oracle.points, "oracle min-energy", "white", "--"))
            title += f" (oracle {oracle.energy:.2f} u)"
        extra = tuple(Obstacle(x, y, r, EXTRA_OBSTACLE_HEIGHT_M) for x, y, r in scn.faults.extra_obstacles)
        drawn = replace(world, start=start, goal=goal, obstacles=world.obstacles + extra)
        draw_world(drawn, out / "path.png", overlays, title)
    summary["files"] = sorted({p.name for p in out.iterdir()} | {"summary.json"})
    if recorder is not None and len(truth):
        summary["estimator"] = estimator_errors(truth, recorder.poses, recorder.raw)
    strict: dict[str, Any] = finite(summary)  # the processes' own figures included: strict JSON
    last_accepted = accepted_in_order[-1] if accepted_in_order else None
    strict["checks"] = check(scn.expect, strict, truth, out, last_accepted)
    strict["passed"] = all(c["ok"] for c in strict["checks"])
    return strict


def _realtime(scn: Scenario, granted: dict[str, Any] | None, refused: str | None) -> dict[str, Any] | None:
    """What the scenario asked of the loop thread's scheduling and what the controller got."""
    if scn.rt_priority is None and scn.cpu is None:
        return None
    got = granted or {}
    return {
        "asked": {"rt_priority": scn.rt_priority, "cpu": scn.cpu},
        "granted": scn.rt_priority is not None and got.get("rt_priority") == scn.rt_priority,
        "memory_locked": got.get("memory_locked"),
        "refused": refused,
    }


def final_goal(scn: Scenario, default: tuple[float, float]) -> tuple[float, float]:
    """The goal a run ends at: the last of scn.goals, else scn.goal, else the world's."""
    if scn.goals:
        _, x, y = sorted(scn.goals)[-1]
        return (float(x), float(y))
    return scn.goal if scn.goal is not None else default


def injected_faults(faults: ScenarioFaults) -> dict[str, Any]:
    """The scenario's [faults] settings that differ from the defaults (empty: a fault-free drive)."""
    default = ScenarioFaults()
    return {
        f.name: getattr(faults, f.name)
        for f in fields(faults)
        if getattr(faults, f.name) != getattr(default, f.name)
    }


def battery_figures(truth: np.ndarray, ledger: dict[str, Any] | None) -> dict[str, Any]:
    """The plant's metered battery energy and the controller's battery ledger over one span.

    ``metered_run_j``: the meter over the whole truth log (the sim's settling and its tail after
    the controller stopped included). ``metered_j``: over the ledger's own span, its first reading
    to the last cycle it was advanced through, less the cycles of its gaps (the driver was silent
    and the ledger integrated nothing): what the ledger is compared with. ``error`` = ledger_j /
    metered_j - 1. ``forged``: DRIVER_STATE frames the controller found forged during the span
    (its readings may hold a forger's)."""
    out: dict[str, Any] = {
        "metered_run_j": float(truth[BATTERY][-1] - truth[BATTERY][0]) if len(truth) else None,
        "metered_j": None,
        "ledger_j": None,
        "error": None,
        "span_cycles": None,
        "span_s": None,
        "gaps": None,
        "unmetered_s": None,
        "gaps_recorded": None,
        "forged": None,
    }
    if not ledger or ledger.get("first_cycle") is None or ledger.get("end_cycle") is None:
        return out
    start, end = int(ledger["first_cycle"]), int(ledger["end_cycle"])
    gaps = [(int(a), int(b)) for a, b in ledger.get("gap_cycles") or []]
    metered = metered_energy(truth, start, end) - sum(metered_energy(truth, a, b) for a, b in gaps)
    ledger_j = float(ledger["energy_j"])
    out.update(
        metered_j=metered,
        ledger_j=ledger_j,
        error=ledger_j / metered - 1.0 if metered > 0 else None,
        span_cycles=[start, end],
        span_s=(end - start) * CONTROL_DT,
        gaps=int(ledger.get("gaps") or 0),
        unmetered_s=float(ledger.get("unmetered_s") or 0.0),
        forged=int(ledger.get("forged") or 0),
    )
    out["gaps_recorded"] = len(gaps) == out["gaps"]
    return out


def estimator_errors(
    truth: np.ndarray,
    poses: dict[int, tuple[float, float, float]],
    raw: dict[int, tuple[float, float, float]],
) -> dict[str, Any]:
    """Position and heading RMSE of the EKF estimate and of the raw sensors against the truth."""
    by_cycle = {int(r["cycle"]): r for r in truth}
    est_p, est_h, raw_p, raw_h = [], [], [], []
    for k, (x, y, h) in poses.items():
        t = by_cycle.get(k)
        if t is None or k not in raw:
            continue
        gx, gy, ch = raw[k]
        est_p.append(math.hypot(x - t["x"], y - t["y"]))
        raw_p.append(math.hypot(gx - t["x"], gy - t["y"]))
        est_h.append(math.remainder(h - t["yaw"], 2 * math.pi))
        raw_h.append(math.remainder(ch - t["yaw"], 2 * math.pi))

    def rmse(v: list[float]) -> float | None:
        return float(np.sqrt(np.mean(np.square(v)))) if v else None

    return {
        "cycles": len(est_p),
        "position_rmse_m": rmse(est_p),
        "raw_gps_rmse_m": rmse(raw_p),
        "heading_rmse_rad": rmse(est_h),
        "raw_compass_rmse_rad": rmse(raw_h),
    }


def _max_ground_speed(truth: np.ndarray, cycles: int = 5) -> float:
    """Largest planar speed of the true path over ``cycles``-cycle windows [m/s]."""
    if len(truth) <= cycles:
        return 0.0
    p = columns(truth, ("x", "y"))
    return float((np.linalg.norm(p[cycles:] - p[:-cycles], axis=1) / (cycles * CONTROL_DT)).max())


def _segment_energies(points: np.ndarray) -> np.ndarray:
    from econav.controller.energy import segment_energies

    return segment_energies(points).energy
