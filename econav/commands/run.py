"""``econav run``: the onboard controller on the CAN bus (base install: no torch, no pybullet)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from econav.commands.canbus import add_can_arguments, open_bus
from econav.commands.realtime import add_realtime_arguments, realtime_request
from econav.controller.progress import MIN_WINDOW_S, ProgressConfig

if TYPE_CHECKING:
    from econav.controller.loop import LoopConfig
    from econav.controller.navigator import Navigator
    from econav.controller.state import ObservationSpec

HELP = "run the onboard controller: Kalman fusion, ONNX policy, signed wheel commands, Zenoh telemetry"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", required=True, metavar="FILE.onnx", help="a policy exported by econav export")
    p.add_argument(
        "--goal",
        nargs=2,
        type=float,
        metavar=("X", "Y"),
        help="goal [m]: a fixed-goal policy's only choice and default is its own; a goal-conditioned "
        "policy takes any goal on --map (or later ones on Zenoh: econav goal X Y)",
    )
    p.add_argument(
        "--map",
        metavar="FILE.npz",
        help="terrain map (econav map) a goal-conditioned policy plans its routes on; required for one",
    )
    p.add_argument(
        "--plan-wait",
        action="store_true",
        help="goal-conditioned policy: take each route at the decision after its request, the cycle "
        "waiting for the planner (a lockstep simulation then repeats decision for decision; on a robot "
        "leave it off: a route is taken when it is ready)",
    )
    p.add_argument(
        "--mode", choices=("sync", "timer"), default="sync", help="cycle on SYNC frames or own timer"
    )
    p.add_argument("--rate", type=float, default=50.0, metavar="HZ", help="timer mode loop rate")
    p.add_argument(
        "--give-up-after",
        type=float,
        metavar="S",
        help="fixed-goal policy: stop for good when the rover has not come "
        f"{ProgressConfig.min_m:g} m nearer the goal in S s of driving "
        f"(default {ProgressConfig.window_s:g}; 0: never)",
    )
    p.add_argument(
        "--hold-margin",
        type=float,
        metavar="Q",
        help="goal-conditioned policy: keep the last action while its Q-value is within Q of the greedy "
        "one's (default: econav.controller.hold's, 0: greedy)",
    )
    p.add_argument("--max-seconds", type=float, help="stop after this much wall time")
    p.add_argument("--max-cycles", type=int, help="stop after this many cycles")
    p.add_argument(
        "--telemetry", default="tcp/127.0.0.1:7447", metavar="ENDPOINT", help="zenoh listen endpoint"
    )
    p.add_argument(
        "--telemetry-connect", metavar="ENDPOINT", help="connect to a listening recorder instead of listening"
    )
    p.add_argument("--no-telemetry", action="store_true", help="run without Zenoh")
    p.add_argument("--robot", default="rover1", help="robot id in the telemetry keys")
    p.add_argument("--summary", metavar="FILE.json", help="write the run summary here too")
    p.add_argument(
        "--trusted-key", metavar="PUB.pem", help="drive only a policy signed by this Ed25519 public key (PEM)"
    )
    add_realtime_arguments(p)
    add_can_arguments(p)


FINAL_STOP_WAIT_S = 0.1
"""On Ctrl-C or SIGTERM the controller waits this long for the next SYNC to answer with a stop [s]
(five periods); see :meth:`econav.controller.runner.ControllerRunner.final_stop`."""


def run(args: argparse.Namespace) -> int:
    import logging
    import math
    import signal

    from econav.cli import require_positive
    from econav.controller.loop import LoopConfig, OnboardController
    from econav.controller.policy import OnnxPolicy
    from econav.controller.runner import ControllerRunner
    from econav.errors import CommandError, PolicyError
    from econav.jsonout import dumps as json_dumps
    from econav.protocol.secoc import key_from_env
    from econav.protocol.timing import CONTROL_DT

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    logging.getLogger("can").setLevel(logging.ERROR)
    log = logging.getLogger("econav.run")
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise CommandError(f"--rate must be a finite number > 0, got {args.rate}")
    require_positive(args, "max_seconds", "max_cycles")
    from econav.controller.telemetry import check_robot

    try:
        check_robot(args.robot)
    except ValueError as e:
        raise CommandError(f"--robot: {e}") from None
    try:
        policy = OnnxPolicy(args.policy, trusted_key=args.trusted_key)
    except PolicyError as e:
        raise CommandError(f"refusing to drive: {e}") from e
    meta = policy.metadata
    realtime = realtime_request(args, probe=True)  # refused now, with the reason, not once on the bus
    period = 1.0 / args.rate if args.mode == "timer" else CONTROL_DT
    navigator = None
    if meta.world is None:  # goal-conditioned
        if args.give_up_after is not None:
            raise CommandError(
                "--give-up-after: a goal-conditioned policy follows a planned route, which may lead away "
                "from the goal for long; its recovery handles a stall (only a fixed-goal policy gives up)"
            )
        navigator, config = _navigation(args, meta.obs_spec, period)
        goal: tuple[float, float] | None = None if args.goal is None else (args.goal[0], args.goal[1])
        label = "goal-conditioned"
    else:
        if args.map is not None:
            raise CommandError(
                f"--map: this policy drives the one route of the {meta.world.kind} world (seed "
                f"{meta.world.seed}); only a goal-conditioned policy plans on a map"
            )
        if args.hold_margin is not None:
            raise CommandError(
                f"--hold-margin: this policy drives the one route of the {meta.world.kind} world, greedily "
                "as the paper drives it; only a goal-conditioned policy's actions are held"
            )
        if args.plan_wait:
            raise CommandError(
                f"--plan-wait: this policy drives the one route of the {meta.world.kind} world; only a "
                "goal-conditioned policy plans routes to wait for"
            )
        goal = meta.world.goal
        if args.goal is not None:
            wanted = (args.goal[0], args.goal[1])
            if not all(math.isfinite(v) for v in wanted):
                raise CommandError(f"--goal must be finite, got {wanted}")
            if math.dist(wanted, goal) > 1e-6:
                raise CommandError(
                    f"--goal {wanted[0]:g} {wanted[1]:g}: this policy was trained for the goal {goal} of "
                    f"the {meta.world.kind} world (seed {meta.world.seed}); the paper's state holds no goal "
                    "position, so it cannot drive anywhere else (omit --goal)"
                )
        after = ProgressConfig.window_s if args.give_up_after is None else args.give_up_after
        if not (math.isfinite(after) and (after == 0 or after >= MIN_WINDOW_S)):
            raise CommandError(
                f"--give-up-after must be 0 (never) or a finite number of seconds >= {MIN_WINDOW_S:g}, "
                f"got {after}"
            )
        progress = ProgressConfig(window_s=after) if after > 0 else None
        config = LoopConfig(
            goal=goal, goal_radius=meta.world.goal_radius, obs_spec=meta.obs_spec, period_s=period,
            progress=progress,
        )  # fmt: skip
        label = f"{meta.world.kind} policy"
    try:
        key = key_from_env()
    except ValueError as e:
        raise CommandError(str(e)) from e
    controller = OnboardController(policy, key, config, navigator=navigator)
    if navigator is not None and goal is not None and (refused := navigator.set_goal(goal)) is not None:
        navigator.close()
        raise CommandError(f"--goal {goal[0]:g} {goal[1]:g}: {refused}")
    interrupted: dict[str, int | None] = {"signal": None}
    closing = {"now": False}

    def stop(signum: int, _frame: object) -> None:
        """The first SIGINT or SIGTERM ends the run; later ones, and any once the run is closing,
        are only noted, so the final stop and the summary are never cut short."""
        first = interrupted["signal"] is None
        if first:
            interrupted["signal"] = signum
        if first and not closing["now"]:
            raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    telemetry = None
    bus = None
    runner = None
    try:
        if not args.no_telemetry:
            try:
                from econav.controller.telemetry import Telemetry

                if args.telemetry_connect:
                    telemetry = Telemetry(args.robot, listen=None, connect=args.telemetry_connect)
                else:
                    telemetry = Telemetry(args.robot, listen=args.telemetry)
            except Exception as e:  # Zenoh absent or the port taken: drive anyway, say so
                log.warning("telemetry off: cannot open zenoh on %s (%s)", args.telemetry, e)
        if telemetry is not None and navigator is not None:
            telemetry.on_goal(controller.request_goal)
        bus = open_bus(args)
        runner = ControllerRunner(
            controller, bus, telemetry, mode=args.mode, rate_hz=args.rate, realtime=realtime
        )
        log.info("ready: %s, goal %s, %s mode", label, goal, args.mode)
        runner.run(args.max_cycles, args.max_seconds)
    except KeyboardInterrupt:
        log.info("interrupted; commanding stop")
    finally:
        closing["now"] = True
        if bus is not None and runner is not None:
            if not controller.halted:  # the goal, a collision or an attack already commanded stop
                runner.final_stop(FINAL_STOP_WAIT_S)
            bus.shutdown()
        if telemetry is not None:
            telemetry.close()
        if navigator is not None:
            navigator.close()
        summary = {
            "status": controller.status.value,
            "reason": controller.reason,
            "interrupted_by": None
            if interrupted["signal"] is None
            else signal.Signals(interrupted["signal"]).name,
            "goal": controller.goal,
            "navigation": None if navigator is None else _navigation_summary(navigator),
            "energy_estimated": controller.energy,
            "path_length_estimated": controller.path_length,
            "battery_j": controller.battery.energy_j,
            "battery_ledger": controller.battery.summary(),
            "decisions": controller.counters.decisions,
            "stops": controller.counters.stops,
            "rejected_frames": controller.counters.rejected,
            "sync": dict(controller.sync.counts),
            "alarm": "bus under attack" if controller.attacked else None,
            "estimator": vars(controller.estimator.counts),
            "loop": runner.stats.summary() if runner is not None else None,
            "realtime": None if runner is None or runner.granted is None else runner.granted.summary(),
            "telemetry_dropped": telemetry.dropped if telemetry else None,
        }
        text = json_dumps(summary, indent=2)
        print(text)
        if args.summary:
            _write_atomically(args.summary, text + "\n")
    return 0


def _navigation(
    args: argparse.Namespace, spec: ObservationSpec, period: float
) -> tuple[Navigator, LoopConfig]:
    """The navigator and loop config of a goal-conditioned policy on ``args.map``."""
    import math

    from econav.controller.battery_model import load as load_model
    from econav.controller.hold import HOLD_MARGIN
    from econav.controller.loop import LoopConfig
    from econav.controller.map_file import PLANNING_CLEARANCE_M, load_map
    from econav.controller.navigator import PLAN_WAIT_S, Navigator, PlannerProcess
    from econav.controller.state import area_spec
    from econav.errors import CommandError, MapError
    from econav.protocol.vehicle import VEHICLE

    if args.map is None:
        raise CommandError("--map: a goal-conditioned policy plans its routes on a terrain map (econav map)")
    margin = HOLD_MARGIN if args.hold_margin is None else args.hold_margin
    if not (math.isfinite(margin) and margin >= 0):
        raise CommandError(f"--hold-margin must be a finite number >= 0, got {margin}")
    if args.plan_wait and args.mode == "timer":
        raise CommandError(
            "--plan-wait holds the cycle while the route is planned (0.3-0.6 s on a 20 m map): it is "
            "for lockstep simulation on SYNC, not for --mode timer"
        )
    try:
        survey = load_map(args.map)
    except MapError as e:
        raise CommandError(f"--map: {e}") from e
    x0, x1, y0, y1 = survey.bounds
    radius = VEHICLE.footprint_radius + PLANNING_CLEARANCE_M
    wait_s = PLAN_WAIT_S if args.plan_wait else 0.0
    planner = PlannerProcess(survey, load_model(), radius, VEHICLE.max_grade, wait_s=wait_s)
    navigator = Navigator(survey, planner, radius, VEHICLE.max_grade)
    area = area_spec(x0, y0, x1 - x0, y1 - y0, spec)
    config = LoopConfig(goal=None, obs_spec=area, period_s=period, hold_margin=margin)
    return navigator, config


def _navigation_summary(nav: Navigator) -> dict[str, Any]:
    return {
        "state": nav.state.value,
        "refusal": nav.refusal or None,
        "requested": nav.requested,
        "plans": nav.plans,
        "replans": nav.replans,
        "recoveries": nav.recovery.manoeuvres,
        "guarded": nav.guard.replaced,
        "marked_obstacles": nav.marks,
        "route_energy_j": None if nav.route is None else nav.route_energy_j,
    }


def _write_atomically(path: str, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file, so a reader never sees half of it."""
    import os

    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)
