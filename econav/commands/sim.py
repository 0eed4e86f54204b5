"""``econav sim``: the simulated rover (plant, motor driver, sensor nodes) on the CAN bus."""

from __future__ import annotations

import argparse

from econav.commands.canbus import add_can_arguments, open_bus
from econav.commands.terrain import add_world_arguments, load_world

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
    add_can_arguments(p)


def run(args: argparse.Namespace) -> int:
    import logging
    import signal

    from econav.cli import CommandError
    from firmware_sim.rover_sim import RoverSim
    from protocol.secoc import key_from_env

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    logging.getLogger("can").setLevel(logging.ERROR)
    import math

    if not (math.isfinite(args.lockstep_timeout) and args.lockstep_timeout > 0):
        raise CommandError(f"--lockstep-timeout must be a finite number > 0, got {args.lockstep_timeout}")
    if not (math.isfinite(args.status_every) and args.status_every >= 0):
        raise CommandError(f"--status-every must be >= 0, got {args.status_every}")
    for flag in ("max_seconds", "max_cycles"):
        v = getattr(args, flag)
        if v is not None and not v > 0:
            raise CommandError(f"--{flag.replace('_', '-')} must be > 0, got {v}")
    try:
        key = key_from_env()
    except ValueError as e:
        raise CommandError(str(e)) from e
    world = load_world(args)

    def _terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt  # a TERM stops the sim like Ctrl-C: the bus and plant close cleanly

    signal.signal(signal.SIGTERM, _terminate)
    bus = open_bus(args)
    sim = RoverSim(
        bus,
        world,
        key,
        seed=args.noise_seed,
        lockstep=args.lockstep,
        lockstep_timeout_s=args.lockstep_timeout,
    )
    wall = sim.wall_clock()
    try:
        sim.run(args.max_cycles, args.max_seconds, args.status_every or None, status=print)
    finally:
        print(sim.status_line(max(sim.wall_clock() - wall, 1e-9)))
        sim.close()
        bus.shutdown()
    return 0
