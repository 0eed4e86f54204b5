"""What grades the simulated rover climbs and holds: drives straight up, and across, planes of
a range of grades (the PyBullet plant, its default ground).

    python benchmarks/slope_hold.py [--grades 0.1 0.15 0.2 0.25 0.3 0.35] [--seconds 4]

For each grade a plane tilted about the x axis (rising to the north); the rover starts at rest
at its centre, settles, then drives the "forward" action for ``--seconds``:

* up: heading north, up the slope: the distance gained uphill and the mean speed uphill;
* across: heading east, along the contour: the distance along it and how far it slid downhill.

These set :attr:`econav.protocol.vehicle.VehicleSpec.held_grade` and ``held_cross_grade``,
the steepest grades the battery planner's routes climb and cross.

    python benchmarks/slope_hold.py --spin [--grades 0.02 0.05 0.1 0.15 0.2] [--seconds 1]

instead spins ("left_spin") from rest, facing up the slope, for ``--seconds``: how far it turned
and how far it slid downhill meanwhile (a spinning skid-steer's tyres all slip, so little of
their friction is left to hold it on the slope).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from econav.controller.actions import ACTION_NAMES, wheel_speeds
from econav.firmware_sim.plant import RoverPlant
from econav.firmware_sim.world import World
from econav.protocol.timing import PHYSICS_HZ

SETTLE_S = 0.5
HALF_SIZE_M = 15.0
RESOLUTION_M = 0.1


def plane(grade: float) -> World:
    """A plane rising ``grade`` to the north, HALF_SIZE_M either side of the origin."""
    n = round(2 * HALF_SIZE_M / RESOLUTION_M) + 1
    y = -HALF_SIZE_M + np.arange(n) * RESOLUTION_M
    h = np.repeat((grade * y)[:, None], n, axis=1)
    return World("plane", 0, h, RESOLUTION_M, -HALF_SIZE_M, -HALF_SIZE_M, (), (0.0, 0.0), (1.0, 0.0))


def drive(plant: RoverPlant, yaw: float, seconds: float, action: int = 0) -> tuple[float, float, float]:
    """(dx, dy [m], turned [rad]) of ``seconds`` of ``action`` ("forward") from rest at the
    origin, heading ``yaw``."""
    plant.reset(0.0, 0.0, yaw)
    plant.command(np.zeros(4))
    plant.step(round(SETTLE_S * PHYSICS_HZ))
    p0, yaw0 = plant.truth().position.copy(), plant.truth().yaw
    plant.command(wheel_speeds(action))
    turned, last = 0.0, yaw0
    for _ in range(round(seconds * PHYSICS_HZ)):
        plant.step(1)
        now = plant.truth().yaw
        turned, last = turned + math.remainder(now - last, 2 * math.pi), now
    d = plant.truth().position - p0
    return float(d[0]), float(d[1]), turned


def spins(grades: list[float], seconds: float) -> None:
    print(f"{seconds:g} s of 'left_spin' from rest, facing up a plane of each grade")
    print("| grade | turned [deg] | slid downhill [m] |")
    print("|---|---|---|")
    for g in grades:
        plant = RoverPlant(plane(g))
        try:
            _, dy, turned = drive(plant, math.pi / 2, seconds, ACTION_NAMES.index("left_spin"))
        finally:
            plant.close()
        print(f"| {g:.2f} | {math.degrees(turned):.0f} | {-dy:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grades", nargs="+", type=float, help="default 0.1 ... 0.35 (--spin: 0.02 ... 0.2)")
    ap.add_argument("--seconds", type=float, default=None, help="default 4 (--spin: 1)")
    ap.add_argument("--spin", action="store_true", help="spin in place instead of driving forward")
    args = ap.parse_args()
    if args.spin:
        spins(args.grades or [0.02, 0.05, 0.1, 0.15, 0.2], 1.0 if args.seconds is None else args.seconds)
        return
    args.grades = args.grades or [0.1, 0.15, 0.2, 0.25, 0.3, 0.35]
    args.seconds = 4.0 if args.seconds is None else args.seconds
    print(f"{args.seconds:g} s of 'forward' from rest on a plane of each grade")
    print("| grade | up: gained [m] | up: speed [m/s] | across: along [m] | across: slid downhill [m] |")
    print("|---|---|---|---|---|")
    for g in args.grades:
        plant = RoverPlant(plane(g))
        try:
            _, up, _ = drive(plant, math.pi / 2, args.seconds)
            along, down, _ = drive(plant, 0.0, args.seconds)
        finally:
            plant.close()
        print(f"| {g:.2f} | {up:.2f} | {up / args.seconds:.2f} | {along:.2f} | {-down:.2f} |")


if __name__ == "__main__":
    main()
