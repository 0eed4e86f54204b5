"""One SIL run: :func:`run_scenario` starts the recorder, the hub, the controller and the sim
(and the rogue node or the controller's kill when the scenario asks), waits for the drive to end,
stops everything, and writes summary.json.

Given a bus (``bus``: python-can's keyword arguments, e.g. SocketCAN on vcan0) it starts no
hub: the controller and the sim join that bus, and the run's own tap
(:class:`econav.sil.bustap.BusTap`) logs it to can.log. The hub's faults (drop, delay,
corrupt) and the hub's attacker clients (rogue, attack) then have no place, and a scenario
that asks for them is refused."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from econav.errors import ScenarioError
from econav.protocol.bus import CHANNEL, HUB_HOST, HUB_INTERFACE
from econav.protocol.timing import CONTROL_DT
from econav.sil.attacks import AttackReport, attack
from econav.sil.bustap import BusTap
from econav.sil.processes import Processes, free_port, wait_line, wait_port
from econav.sil.recorder import Recorder
from econav.sil.rogue import rogue
from econav.sil.scenario import Scenario
from econav.sil.simclock import await_sim_cycle
from econav.sil.summary import summarise

KILL_SETTLE_S = 1.2
"""Sim time the run goes on after the controller is killed [s]."""


HUB_ONLY_FAULTS = ("drop", "delay_ms", "delay_bursts", "corrupt", "rogue", "attack")
"""Scenario faults that the hub injects or whose nodes are clients of the hub's port."""

AwaitCycle = Callable[[int, float, Callable[[], bool]], "int | None"]
"""(cycle, timeout_s, alive) -> the SYNC cycle once the sim reaches ``cycle``, else None."""


def run_scenario(
    scn: Scenario,
    out: Path,
    progress: Callable[[str], None] | None = print,
    progress_every_s: float = 1.0,
    bus: dict[str, Any] | None = None,
    draw: bool = True,
) -> dict[str, Any]:
    """Run ``scn`` with its run folder ``out``; returns the summary (also out/summary.json).
    ``bus``: join this bus (python-can's keyword arguments) instead of starting the hub.
    ``draw``: False writes no path.png.

    Raises:
        ScenarioError: the scenario asks for a hub fault on a bus other than the hub.
    """
    from econav.commands.canbus import bus_arguments, describe
    from econav.controller.policy import OnnxPolicy

    if bus is not None:
        hub_faults = [name for name in HUB_ONLY_FAULTS if getattr(scn.faults, name) not in (0.0, None, False)]
        if hub_faults:
            raise ScenarioError(
                f"{scn.name}: faults {', '.join(hub_faults)} need the SIL's own hub (they are injected by "
                f"it or sent by its clients); not on {describe(bus)}"
            )
    out.mkdir(parents=True, exist_ok=True)
    meta = OnnxPolicy(scn.policy_path).metadata  # refuse a bad policy before starting anything (PolicyError)
    goal_run = _goal_run(scn, meta.goal_conditioned, out)
    can_port, z_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{z_port}"
    f = scn.faults
    procs = Processes(out)
    recorder: Recorder | None = None
    tap: BusTap | None = None
    attackers_stop = threading.Event()
    rogue_result: dict[str, int] = {}
    attack_report = AttackReport()
    interrupted = False
    k_kill: int | None = None  # the SYNC cycle at which the controller was killed
    rt_refused: str | None = None
    patrol_legs: list[tuple[float, float]] = []
    try:
        if f.zenoh:
            # on tcp/127.0.0.1:7447 when free, so that `econav view` / `econav telemetry` attach
            recorder = Recorder(out / "telemetry.mcap", "rover1", scenario=scn)
            endpoint = recorder.endpoint
            if progress:
                from econav.viewer.endpoint import watch_line

                progress(watch_line(endpoint))
        hub_args = ["bus", "--port", str(can_port), "--log", str(out / "can.log"), "--status-every", "0"]
        hub_args += ["--max-seconds", str(scn.max_seconds + 60)]
        for flag, value in (("--drop", f.drop), ("--delay", f.delay_ms), ("--corrupt", f.corrupt)):
            if value:
                hub_args += [flag, str(value)]
        if f.delay_bursts:
            hub_args += ["--delay-bursts", str(f.delay_bursts[0]), str(f.delay_bursts[1])]
        if f.drop or f.corrupt:
            hub_args += ["--seed", str(scn.noise_seed)]
        await_cycle: AwaitCycle
        if bus is None:
            wait_port(can_port, procs.start("bus", hub_args), scn.start_timeout_s)
            can_args = ["--can-interface", HUB_INTERFACE, "--can-host", HUB_HOST, "--can-port", str(can_port)]
            can_args += ["--can-channel", CHANNEL]

            def await_cycle(cycle: int, timeout_s: float, alive: Callable[[], bool]) -> int | None:
                return await_sim_cycle(can_port, cycle, timeout_s, alive)
        else:
            tap = BusTap(bus, out / "can.log")
            can_args = bus_arguments(bus)
            await_cycle = tap.await_cycle
        ctl_args = ["run", "--policy", str(scn.policy_path), "--summary", str(out / "controller.json")]
        ctl_args += ["--max-seconds", str(scn.max_seconds), *can_args]
        if scn.max_cycles is not None:
            ctl_args += ["--max-cycles", str(scn.max_cycles)]
        ctl_args += ["--telemetry-connect", endpoint] if f.zenoh else ["--no-telemetry"]
        ctl_args += goal_run
        rt_args, rt_refused = _realtime_args(scn)
        ctl_args += rt_args
        ctl = procs.start("controller", ctl_args)
        wait_line(out / "controller.out", "ready:", ctl, scn.start_timeout_s)
        sim_args = [
            "sim",
            "--world",
            scn.world,
            "--truth",
            str(out / "truth.csv"),
            "--summary",
            str(out / "sim.json"),
        ]
        if scn.world_seed is not None:
            sim_args += ["--seed", str(scn.world_seed)]
        sim_args += ["--noise-seed", str(scn.noise_seed), "--max-seconds", str(scn.max_seconds + 30)]
        sim_args += ["--status-every", "0", "--realtime" if scn.realtime else "--lockstep", *can_args]
        lockstep_s = scn.lockstep_timeout_s
        if "--plan-wait" in goal_run:  # the sim waits out the planning the controller waits for
            lockstep_s = max(lockstep_s, PLAN_WAIT_LOCKSTEP_S)
        sim_args += ["--lockstep-timeout", str(lockstep_s)]
        if f.gps_outage:
            sim_args += ["--gps-outage", str(f.gps_outage[0]), str(f.gps_outage[1])]
        if f.driver_outage:
            sim_args += ["--driver-outage", str(f.driver_outage[0]), str(f.driver_outage[1])]
        if f.compass_noise_scale != 1.0:
            sim_args += ["--compass-noise-scale", str(f.compass_noise_scale)]
        if scn.start is not None:
            sim_args += ["--start", *(str(v) for v in scn.start)]
        if scn.goal is not None:
            sim_args += ["--face", *(str(v) for v in scn.goal)]
        for ob in f.extra_obstacles:
            sim_args += ["--extra-obstacle", *(str(v) for v in ob)]
        sim = procs.start("sim", sim_args)
        rogue_thread = None
        if f.rogue:
            rogue_thread = threading.Thread(
                target=lambda: rogue_result.update(rogue(can_port, attackers_stop)), name="rogue", daemon=True
            )
            rogue_thread.start()
        if f.attack is not None:
            kind, seed = f.attack, f.attack_seed
            threading.Thread(
                target=lambda: attack(kind, can_port, attackers_stop, attack_report, seed),
                name="attack",
                daemon=True,
            ).start()
        if scn.patrol and recorder is not None:
            threading.Thread(
                target=_patrol, args=(scn, recorder, lambda: ctl.poll() is None, patrol_legs), daemon=True
            ).start()
        if scn.goals and recorder is not None:
            threading.Thread(
                target=_send_goals, args=(scn, await_cycle, recorder, lambda: ctl.poll() is None), daemon=True
            ).start()
        next_progress = time.monotonic() + progress_every_s
        if f.kill_controller_at is not None:  # at a point of sim time, whatever the machine's load
            at = round(f.kill_controller_at / CONTROL_DT)
            k_kill = await_cycle(at, scn.max_seconds * 10, lambda: ctl.poll() is None and sim.poll() is None)
            if k_kill is not None:
                procs.kill("controller")
        while ctl.poll() is None and k_kill is None:
            if sim.poll() is not None:
                break
            now = time.monotonic()
            if progress and now >= next_progress and recorder is not None:
                progress(_progress_line(recorder.latest))
                next_progress += progress_every_s
            time.sleep(0.05)
        if k_kill is not None:
            # the watchdog (0.2 s) and the brakes need ~1 s of sim time. Without a controller a
            # lockstep sim freewheels a cycle per lockstep timeout, slower on a loaded machine, so
            # the cycles are counted on the bus, not the wall clock (a fixed 3 s sleep gave
            # 0.62 s of sim time under load, too little for the watchdog check)
            settle = k_kill + round(KILL_SETTLE_S / CONTROL_DT)
            await_cycle(settle, 60.0, lambda: sim.poll() is None)
        if ctl.poll() is None and k_kill is None:
            ctl.wait(timeout=scn.max_seconds + 30)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        attackers_stop.set()
        procs.stop("controller")
        procs.stop("sim")
        procs.stop("bus")
        procs.stop_all()
        if tap is not None:
            tap.close()
        if recorder is not None:
            recorder.close()
    summary = summarise(
        scn, out, interrupted, k_kill is not None, rogue_result, recorder, attack_report, rt_refused, bus,
        procs.exits(), draw,
    )  # fmt: skip
    if scn.patrol:
        summary["patrol_legs"] = len(patrol_legs)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


def _progress_line(latest: dict[str, Any]) -> str:
    status = latest.get("status") or {}
    energy = latest.get("energy") or {}
    loop = latest.get("loop") or {}
    d = status.get("goal_distance")
    return (
        f"t {status.get('t') or 0:6.1f} s  {status.get('status', '?'):<9} "
        f"goal in {d if d is not None else float('nan'):5.1f} m  "
        f"energy {energy.get('estimated', 0.0):6.2f} u  compute {1e3 * (loop.get('compute_s') or 0):.2f} ms  "
        f"overruns {loop.get('overruns', 0)}"
    )


def _realtime_args(scn: Scenario) -> tuple[list[str], str | None]:
    """The controller's --rt-priority/--cpu arguments, and why the OS refuses them (None: it
    grants them, or none were asked). Asked of this process first, so that a refusal runs the
    drive at normal priority with the reason in the summary instead of a controller that will
    not start."""
    from econav.controller.realtime import RealtimeRequest, enter, leave
    from econav.errors import RealtimeError

    req = RealtimeRequest(scn.rt_priority, scn.cpu)
    if not req.wanted:
        return [], None
    try:
        leave(enter(req))
    except RealtimeError as e:
        return [], str(e)
    args = [] if scn.rt_priority is None else ["--rt-priority", str(scn.rt_priority)]
    return args + ([] if scn.cpu is None else ["--cpu", str(scn.cpu)]), None


def _goal_run(scn: Scenario, goal_conditioned: bool, out: Path) -> list[str]:
    """The controller's extra arguments for a goal-conditioned policy (its map, written to the
    run folder, and first goal); ScenarioError where the scenario and the policy disagree."""
    if not goal_conditioned:
        if scn.goal is not None or scn.goals:
            raise ScenarioError(
                f"{scn.name}: goal and goals need a goal-conditioned policy; "
                f"{scn.policy_path} drives one route"
            )
        return []
    from econav.controller.map_file import save_map
    from econav.firmware_sim.maps import survey
    from econav.firmware_sim.worldgen import make_world

    save_map(out / "map.npz", survey(make_world(scn.world, scn.world_seed)))
    args = ["--map", str(out / "map.npz")]
    if not scn.realtime:  # lockstep: each route at the decision after its request, so runs repeat
        args.append("--plan-wait")
    if scn.goal is not None:
        args += ["--goal", *(str(v) for v in scn.goal)]
    return args


PLAN_WAIT_LOCKSTEP_S = 3.0
"""The sim's lockstep timeout in a goal drive whose controller waits for its routes [s]: a route
on a 20 m map takes 0.3-0.6 s to plan (the first with the planner process's start), longer on a
loaded machine; a shorter timeout lets the sim run on without the controller, and two runs
differ."""
PATROL_SWITCH_M = 1.5
"""A patrolling drive sends its next goal once the rover is this close to the current one [m]."""


def _patrol(
    scn: Scenario, recorder: Recorder, alive: Callable[[], bool], legs: list[tuple[float, float]]
) -> None:
    """Keep a patrol going (Scenario.patrol): the other end each time the current goal is near."""
    import json

    from econav.controller.telemetry import DEFAULT_ROBOT, GOAL_TOPIC, key
    from econav.firmware_sim.worldgen import make_world

    assert scn.goal is not None
    ends = [scn.goal, scn.start or make_world(scn.world, scn.world_seed).start]
    target = 0
    while alive():
        time.sleep(0.05)
        st = recorder.latest.get("status") or {}
        goal, d = st.get("goal"), st.get("goal_distance")
        if goal is None or d is None or math.dist(goal, ends[target]) > 1e-6 or d > PATROL_SWITCH_M:
            continue
        target = 1 - target
        x, y = ends[target]
        recorder.put(key(DEFAULT_ROBOT, GOAL_TOPIC), json.dumps({"x": x, "y": y}))
        legs.append((x, y))


def _send_goals(
    scn: Scenario, await_cycle: AwaitCycle, recorder: Recorder, alive: Callable[[], bool]
) -> None:
    """Send each of scn.goals on Zenoh once the sim's SYNC reaches its time."""
    import json

    from econav.controller.telemetry import DEFAULT_ROBOT, GOAL_TOPIC, key

    for t, x, y in sorted(scn.goals):
        if await_cycle(round(t / CONTROL_DT), scn.max_seconds * 10, alive) is None:
            return
        recorder.put(key(DEFAULT_ROBOT, GOAL_TOPIC), json.dumps({"x": x, "y": y}))
