"""``econav sim``: the simulated rover (plant, motor driver, sensor nodes) on the CAN bus."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import TYPE_CHECKING

from econav.commands.canbus import add_can_arguments, open_bus
from econav.commands.terrain import add_world_arguments, load_world

if TYPE_CHECKING:
    from econav.firmware_sim.world import World

TRUTH_COLUMNS = (
    "cycle", "t", "x", "y", "z", "yaw", "wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr", "bumper", "freewheel",
    "battery_j",
)  # fmt: skip
"""Columns of ``econav sim --truth`` [-, s, m, m, m, rad, rad/s x 4, 0/1, count, J]; ``freewheel``
counts the cycles so far that got no accepted command; ``battery_j`` is the plant's metered
battery energy at the pack terminals since the sim started (``plant.meter``, every physics step,
the settling before cycle 0 included), at the start of the cycle."""

HELP = "run the simulated Pioneer 3-AT (PyBullet plant, motor driver and sensor firmware) on the CAN bus"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_world_arguments(p)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--lockstep",
        dest="lockstep",
        action="store_true",
        default=True,
        help="advance a cycle per command (default)",
    )
    mode.add_argument("--realtime", dest="lockstep", action="store_false", help="pace by the wall clock")
    p.add_argument("--noise-seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument(
        "--lockstep-timeout",
        type=float,
        default=0.1,
        metavar="S",
        help="freewheel after S s without a command",
    )
    p.add_argument("--max-seconds", type=float, help="stop after this much wall time")
    p.add_argument("--max-cycles", type=int, help="stop after this many 20 ms cycles")
    p.add_argument(
        "--status-every", type=float, default=5.0, metavar="S", help="status line period [s] (0 = off)"
    )
    p.add_argument(
        "--truth",
        metavar="FILE.csv",
        help="record the plant's true pose every cycle (cycle, t, x, y, z, yaw, ...)",
    )
    p.add_argument(
        "--summary", metavar="FILE.json", help="write the sim's and the driver's counters here at exit"
    )
    p.add_argument(
        "--gps-outage", nargs=2, type=float, metavar=("T0", "T1"), help="no GPS frames from T0 to T1 s"
    )
    p.add_argument("--compass-noise-scale", type=float, default=1.0, metavar="X", help="compass noise x X")
    p.add_argument(
        "--start",
        nargs=2,
        type=float,
        metavar=("X", "Y"),
        help="start here [m] instead of the world's default",
    )
    p.add_argument(
        "--face",
        nargs=2,
        type=float,
        metavar=("X", "Y"),
        help="start facing this point [m] (default: the goal)",
    )
    p.add_argument(
        "--extra-obstacle",
        nargs=3,
        type=float,
        action="append",
        default=[],
        metavar=("X", "Y", "R"),
        help="add a boulder (a cylinder of radius R, 0.5 m tall) at X Y [m] that maps lack; repeatable",
    )
    p.add_argument(
        "--driver-outage",
        nargs=2,
        type=float,
        metavar=("T0", "T1"),
        help="motor driver dead from T0, restarts at T1 s",
    )
    add_can_arguments(p)


def run(args: argparse.Namespace) -> int:
    import logging
    import time
    from dataclasses import replace

    from econav.cli import require_positive
    from econav.errors import CommandError
    from econav.firmware_sim.canhub import RAW_MODE_DELAY_S
    from econav.firmware_sim.plant import RoverTruth
    from econav.firmware_sim.rover_sim import RoverSim
    from econav.firmware_sim.sensors import SensorNoise
    from econav.protocol.secoc import key_from_env
    from econav.protocol.timing import CONTROL_DT

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    logging.getLogger("can").setLevel(logging.ERROR)
    import math

    if not (math.isfinite(args.lockstep_timeout) and args.lockstep_timeout > 0):
        raise CommandError(f"--lockstep-timeout must be a finite number > 0, got {args.lockstep_timeout}")
    if not (math.isfinite(args.status_every) and args.status_every >= 0):
        raise CommandError(f"--status-every must be >= 0, got {args.status_every}")
    require_positive(args, "max_seconds", "max_cycles")
    if not 0 <= args.noise_seed < 2**32:
        raise CommandError(f"--noise-seed must be an integer in [0, 2**32), got {args.noise_seed}")
    try:
        key = key_from_env()
    except ValueError as e:
        raise CommandError(str(e)) from e
    world = _edited_world(load_world(args), args)

    truth_file, on_truth = None, None
    if args.truth:
        import csv

        try:
            truth_file = open(args.truth, "w", newline="")  # noqa: SIM115 - closed in the finally below
        except OSError as e:
            raise CommandError(f"--truth {args.truth}: {e.strerror}") from e
        writer = csv.writer(truth_file)
        writer.writerow(TRUTH_COLUMNS)

        def on_truth(k: int, t: RoverTruth) -> None:
            p, w = t.position, t.wheel_speeds
            writer.writerow(
                [
                    k,
                    f"{k * CONTROL_DT:.2f}",
                    *(f"{v:.4f}" for v in (*p, t.yaw, *w)),
                    int(sim.sensors.bumper()),
                    sim.counters.freewheel_cycles,
                    f"{sim.plant.meter.energy_j:.3f}",
                ]
            )
            if k % 50 == 0:
                truth_file.flush()  # a killed sim loses at most a second

    if not (math.isfinite(args.compass_noise_scale) and args.compass_noise_scale >= 0):
        raise CommandError(f"--compass-noise-scale must be >= 0, got {args.compass_noise_scale}")
    if args.gps_outage is not None and not 0 <= args.gps_outage[0] < args.gps_outage[1]:
        raise CommandError(f"--gps-outage needs 0 <= T0 < T1, got {args.gps_outage}")
    if args.driver_outage is not None and not 0 <= args.driver_outage[0] < args.driver_outage[1]:
        raise CommandError(f"--driver-outage needs 0 <= T0 < T1, got {args.driver_outage}")
    noise = SensorNoise()
    noise = replace(noise, compass=noise.compass * args.compass_noise_scale)
    bus = open_bus(args)
    time.sleep(2 * RAW_MODE_DELAY_S)  # a hub forwards to a new client after this: miss nothing
    sim = RoverSim(
        bus,
        world,
        key,
        seed=args.noise_seed,
        lockstep=args.lockstep,
        lockstep_timeout_s=args.lockstep_timeout,
        on_truth=on_truth,
        noise=noise,
        gps_outage=tuple(args.gps_outage) if args.gps_outage else None,
        driver_outage=tuple(args.driver_outage) if args.driver_outage else None,
    )
    wall = sim.wall_clock()
    try:
        sim.run(args.max_cycles, args.max_seconds, args.status_every or None, status=print)
    finally:
        print(sim.status_line(max(sim.wall_clock() - wall, 1e-9)))
        if args.summary:
            import json
            from dataclasses import asdict

            d = sim.driver
            report = {
                "sim": asdict(sim.counters),
                "driver": {
                    "state": d.state.name.lower(),
                    "nmt": d.nmt.name.lower(),
                    "commands": dict(d.gate.counts),
                    "nmt_commands": dict(d.nmt_gate.counts),
                    "accepted_commands": [c.hex() for c in sim.accepted_commands],
                    "watchdog_trips": d.watchdog_trips,
                    "faults": {k: bool(v) for k, v in d.faults.items()},
                },
            }
            with open(args.summary, "w") as f:
                json.dump(report, f, indent=2, allow_nan=False)
        sim.close()
        bus.shutdown()
        if truth_file is not None:
            truth_file.close()
    return 0


START_MARGIN_M = 0.5
"""How far inside the world a start (and the point it faces, or a goal) must lie [m]."""


def check_placement(world: World, flag: str, xy: Sequence[float] | None) -> None:
    """CommandError naming ``flag`` unless ``xy`` [m] is None or finite and START_MARGIN_M inside."""
    import math

    from econav.errors import CommandError

    if xy is not None and not (
        all(math.isfinite(v) for v in xy) and world.contains(xy[0], xy[1], START_MARGIN_M)
    ):
        raise CommandError(
            f"{flag} {xy[0]} {xy[1]}: must be finite and at least {START_MARGIN_M} m inside the world "
            f"(x, y bounds {world.bounds})"
        )


def _edited_world(world: World, args: argparse.Namespace) -> World:
    """``world`` with --start, --face and --extra-obstacle applied (CommandError if one is bad)."""
    import math
    from dataclasses import replace

    from econav.errors import CommandError
    from econav.firmware_sim.world import EXTRA_OBSTACLE_HEIGHT_M, Obstacle

    for flag, xy in (("--start", args.start), ("--face", args.face)):
        check_placement(world, flag, xy)
    extra = []
    for x, y, r in args.extra_obstacle:
        if not (math.isfinite(x) and math.isfinite(y) and world.contains(x, y) and 0.05 <= r <= 2.0):
            raise CommandError(
                f"--extra-obstacle {x:g} {y:g} {r:g}: needs a point in the world and 0.05 <= R <= 2 m"
            )
        extra.append(Obstacle(x, y, r, EXTRA_OBSTACLE_HEIGHT_M))
    start = tuple(args.start) if args.start is not None else world.start
    goal = tuple(args.face) if args.face is not None else world.goal  # start_yaw faces the goal
    return replace(world, start=start, goal=goal, obstacles=world.obstacles + tuple(extra))
