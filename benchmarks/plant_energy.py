"""What the plant's motions cost the battery: level driving, turning and climbing, per C_rr.

    python benchmarks/plant_energy.py

On a flat 20 m world with each ground's coefficient of rolling resistance (0, and the world
kinds' 0.02 / 0.05 / 0.10), after 1 s to get up to speed: 5 s of full forward (shaft and
battery energy per metre, speed), 3 s spinning in place (per radian) and 4 s of a slow turn
(per metre); then the speed driving onto a 35 % ramp from the flat. Battery energy is the
plant's meter (firmware_sim/power.py), the idle electronics draw included.
"""

from __future__ import annotations

import math

import numpy as np

from econav.firmware_sim.plant import RoverPlant
from econav.firmware_sim.world import World
from econav.protocol.timing import PHYSICS_HZ


def flat(crr: float, grade: float = 0.0) -> World:
    x = np.arange(201) * 0.1 - 10.0
    h = np.tile(np.clip(x, 0.0, None) * grade, (201, 1))
    return World("flat", 0, h, 0.1, -10.0, -10.0, (), (-8.0, 0.0), (8.0, 0.0), crr)


def hold(plant: RoverPlant, wheels: list[float], seconds: float) -> tuple[float, float, float, float]:
    """(shaft J, battery J, planar distance m, |heading change| rad) of holding ``wheels``."""
    m = plant.meter
    s0, e0 = m.shaft_positive_j, m.energy_j
    start, yaw, turned = plant.truth().position.copy(), plant.truth().yaw, 0.0
    plant.command(wheels)
    for _ in range(round(seconds * PHYSICS_HZ)):
        plant.step(1)
        now = plant.truth().yaw
        turned += abs(math.remainder(now - yaw, 2 * math.pi))
        yaw = now
    moved = float(np.linalg.norm(plant.truth().position[:2] - start[:2]))
    return m.shaft_positive_j - s0, m.energy_j - e0, moved, turned


def main() -> None:
    print(f"{'C_rr':>5} {'straight shaft J/m':>18} {'battery J/m':>11} {'m/s':>5} {'spin J/rad':>10} "
          f"{'rad/s':>5} {'slow turn J/m':>13} {'35 % ramp m/s':>13}")  # fmt: skip
    for crr in (0.0, 0.02, 0.05, 0.10):
        with RoverPlant(flat(crr)) as p:
            p.reset(-8.0, 0.0, 0.0)
            p.step(48)
            hold(p, [6.0] * 4, 1.0)
            shaft, battery, d, _ = hold(p, [6.0] * 4, 5.0)
            p.reset(0.0, 0.0, 0.0)
            p.step(48)
            hold(p, [-6.0, 6.0, -6.0, 6.0], 1.0)
            _, spin, _, turned = hold(p, [-6.0, 6.0, -6.0, 6.0], 3.0)
            p.reset(0.0, 0.0, 0.0)
            p.step(48)
            hold(p, [1.5, 3.0, 1.5, 3.0], 1.0)
            _, slow, d_slow, _ = hold(p, [1.5, 3.0, 1.5, 3.0], 4.0)
        with RoverPlant(flat(crr, 0.35)) as p:
            p.reset(-3.0, 0.0, 0.0)
            p.step(48)
            hold(p, [6.0] * 4, 5.0)  # onto the ramp at x = 0
            _, _, climbed, _ = hold(p, [6.0] * 4, 3.0)
        print(f"{crr:>5.2f} {shaft / d:>18.2f} {battery / d:>11.2f} {d / 5:>5.2f} {spin / turned:>10.2f} "
              f"{turned / 3:>5.2f} {slow / d_slow:>13.2f} {climbed / 3:>13.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
