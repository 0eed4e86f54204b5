"""What the oracle's routes cost when the rover drives them: the reachable side of the 1.25x target,
and the battery-optimal route against the minimum-ECEM and the shortest one.

    python benchmarks/oracle_drive.py [--worlds desert forest rocky] [--quick] [--configs FILE.toml ...]
    python benchmarks/oracle_drive.py --battery [--worlds desert forest rocky] [--hills-seeds 0 1 ... 9]

``--battery``: on each world (the default worlds of ``--worlds`` and the hills kind's
``--hills-seeds``), the same tracker drives the battery planner's route
(econav.controller.planner, the shipped battery model), the oracle's minimum-ECEM route and its
shortest route, over BATTERY_SWEEP's settings; per route the drive that reached the goal on
the least metered battery energy is kept, and the table prints its metered battery energy,
ECEM, length and time, then each world's ratio battery/shortest and the paired means. Targets:
the battery route costs no more than the shortest on every world (paired mean), and <= 0.85x
of it on the hills kind.

The oracle's minimum (training/oracle.py) is the ECEM energy of a route of grid points. This
drives each reference route in the training env (default start, the env's physics and ECEM
ledger over the true path) with the privileged pure-pursuit tracker of training/tracker.py,
which reads the true pose, over a small sweep of its settings, and prints every drive and the
cheapest one that reached the goal. Routes:

* ``min_energy``: the oracle's minimum-energy route (its energy is the 1.25x target's base);
* ``shortest``: the oracle's shortest route;
* ``min_energy+clear``: the minimum-energy route under the forest's clearance price
  (0.6 m, 4 u/m: configs/ship-forest.toml), for the worlds with obstacles, whose plain
  minimum-energy route grazes them;
* ``shaping:<file>``, with ``--configs``: the route a training config's oracle potential leads
  along (its ``reward.oracle_*`` prices, :meth:`econav.training.oracle.CostToGo.route`), which is also
  where its Backplay starts lie with ``route_start_route = "shaping"``.

The env keeps the policies' step limit (600 decisions): a slower drive times out. Each route's
sweep runs in a fresh env, in SWEEP's order, as the experiment tables' "driven" row does
(training.tracker.driven_minimum): episodes in one env are repeatable but not independent of
the earlier ones (docs/design-notes.md).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from econav.controller.energy import path_energy
from econav.firmware_sim.world import World
from econav.firmware_sim.worldgen import make_world
from econav.protocol.timing import DECISION_DT
from econav.tomlfile import read_toml
from econav.training.env import EconavEnv, check_overrides
from econav.training.oracle import TIE_BREAK, OracleResult, cost_to_go, plan
from econav.training.reward import RewardConfig
from econav.training.tracker import (
    SWEEP,
    Drive,
    RouteTracker,
    TrackerParams,
    cheapest_drive,
    drive,
    route_step_limit,
)

CLEARANCE_M, CLEARANCE_COST = 0.6, 4.0


def _field_route(world: World, length_cost: float, clearance_m: float, clearance_cost: float):
    field = cost_to_go(world, length_cost, clearance_m=clearance_m, clearance_cost=clearance_cost)
    xy = field.route(world.start)
    return xy, path_energy(np.column_stack([xy, world.height_at(xy[:, 0], xy[:, 1])]))


def routes(
    world: World, oracle: OracleResult, shaping: dict[str, RewardConfig]
) -> dict[str, tuple[np.ndarray, float]]:
    """name -> ((N, 2) points, grid ECEM energy [u])."""
    out = {
        "min_energy": (oracle.min_energy.points[:, :2], oracle.min_energy.energy),
        "shortest": (oracle.shortest.points[:, :2], oracle.shortest.energy),
    }
    if world.obstacles:
        out["min_energy+clear"] = _field_route(world, TIE_BREAK, CLEARANCE_M, CLEARANCE_COST)
    for stem, r in shaping.items():
        out[f"shaping:{stem}"] = _field_route(
            world, r.oracle_length_cost, r.oracle_clearance_m, r.oracle_clearance_cost
        )
    return out


def ascent(z: np.ndarray) -> float:
    """Total climb of a height profile [m]."""
    return float(np.clip(np.diff(z), 0.0, None).sum())


BATTERY_SWEEP = SWEEP[::3]
"""The tracker settings of ``--battery`` (4 of SWEEP's 12)."""


def battery_comparison(kinds: list[str], hills_seeds: list[int]) -> None:
    from econav.controller.battery_model import load
    from econav.controller.planner import BatteryPlanner
    from econav.firmware_sim.maps import terrain_map
    from econav.training.env import EnvConfig

    model = load()
    worlds = [make_world(k) for k in kinds] + [make_world("hills", s) for s in hills_seeds]
    print(
        f"{'world':<7} {'seed':>4} {'route':<10} {'outcome':<8} {'battery J':>9} {'ECEM u':>7} "
        f"{'length m':>8} {'time s':>6} {'look':>4} {'model J':>7}"
    )
    ratios: dict[str, list[tuple[float, float]]] = {}
    for world in worlds:
        oracle = plan(world)
        started = time.perf_counter()
        battery = BatteryPlanner(terrain_map(world), model).plan(world.start, world.goal, world.start_yaw)
        planning_s = time.perf_counter() - started
        best: dict[str, Drive | None] = {}
        routes_xy = {
            "battery": battery.points,
            "min_ecem": oracle.min_energy.points,
            "shortest": oracle.shortest.points,
        }
        for name, pts in routes_xy.items():
            env = EconavEnv(world, config=EnvConfig(t_max=route_step_limit(pts)))
            drives = []
            for params in BATTERY_SWEEP:
                d = drive(env, RouteTracker(pts[:, :2], params))
                drives.append((params, d))
            env.close()
            reached = [(p, d) for p, d in drives if d.outcome == "goal"]
            p, d = (
                min(reached, key=lambda pd: pd[1].battery_j)
                if reached
                else min(drives, key=lambda pd: pd[1].battery_j)
            )
            best[name] = d if reached else None
            print(
                f"{world.kind:<7} {world.seed:>4} {name:<10} {d.outcome:<8} {d.battery_j:>9.0f} "
                f"{d.energy:>7.2f} "
                f"{d.path_length:>8.2f} {d.steps * DECISION_DT:>6.1f} {p.lookahead_m:>4.1f} "
                f"{model.route_energy(pts, world.rolling_resistance, world.start_yaw):>7.0f}",
                flush=True,
            )
        b, s = best["battery"], best["shortest"]
        if b is not None and s is not None:
            ratios.setdefault(world.kind, []).append((b.battery_j, s.battery_j))
            print(
                f"        battery/shortest {b.battery_j / s.battery_j:.3f}   (planned in {planning_s:.2f} s)"
            )
        else:
            print(f"        no ratio: a route's drives all failed   (planned in {planning_s:.2f} s)")
    print("\npaired mean of battery/shortest (worlds where both reached the goal)")
    for kind, pairs in ratios.items():
        r = np.array([b / s for b, s in pairs])
        print(
            f"  {kind:<7} {len(r):>2} worlds  mean {r.mean():.3f}  min {r.min():.3f}  max {r.max():.3f}  "
            f"sum battery / sum shortest {sum(b for b, _ in pairs) / sum(s for _, s in pairs):.3f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description="drive the oracle's routes with a true-pose tracker")
    parser.add_argument("--worlds", nargs="*", default=["desert", "forest", "rocky"])
    parser.add_argument("--quick", action="store_true", help="2 tracker settings instead of 12")
    parser.add_argument(
        "--configs",
        nargs="*",
        type=Path,
        default=[],
        metavar="FILE.toml",
        help="also drive each training config's shaping route",
    )
    parser.add_argument(
        "--battery",
        action="store_true",
        help="compare the battery-optimal, minimum-ECEM and shortest routes' metered battery energy",
    )
    parser.add_argument(
        "--hills-seeds",
        nargs="*",
        type=int,
        default=list(range(10)),
        metavar="SEED",
        help="with --battery: the hills worlds (default seeds 0-9)",
    )
    args = parser.parse_args()
    if args.battery:
        battery_comparison(args.worlds, args.hills_seeds)
        return
    shaping: dict[str, RewardConfig] = {}
    for path in args.configs:
        try:
            values = read_toml(path)
            check_overrides(values.get("env", {}), values.get("reward", {}))
            reward = RewardConfig(**values.get("reward", {}))
        except ValueError as e:  # ConfigError included
            parser.error(f"--configs {path}: {e}")
        if reward.progress_potential != "oracle" or not reward.progress_weight:
            parser.error(f"--configs {path}: its reward has no oracle potential, so no shaping route")
        shaping[path.stem] = reward
    sweep = SWEEP[:: len(SWEEP) // 2] if args.quick else SWEEP
    summary = []
    for kind in args.worlds:
        world = make_world(kind)
        oracle = plan(world)
        base = oracle.min_energy.energy
        print(f"\n{kind}: oracle minimum {base:.2f} u (grid route)")
        print(
            f"{'route':<28} {'look':>5} {'smooth':>6} {'spin':>5} {'turn':>5} {'outcome':<13} "
            f"{'energy':>7} {'/min':>5} {'path':>6} {'steps':>5}"
        )
        for name, (xy, grid_energy) in routes(world, oracle, shaping).items():

            def show(p: TrackerParams, d: Drive, name: str = name, base: float = base) -> None:
                print(
                    f"{name:<28} {p.lookahead_m:>5.1f} {p.smoothing_m:>6.1f} {p.spin_above_rad:>5.2f} "
                    f"{p.turn_above_rad:>5.2f} {d.outcome:<13} {d.energy:>7.2f} {d.energy / base:>5.2f} "
                    f"{d.path_length:>6.2f} {d.steps:>5}",
                    flush=True,
                )

            env = EconavEnv(world)  # as training.tracker.driven_minimum: a fresh env per route
            best = cheapest_drive(env, xy, sweep, show)
            env.close()
            summary.append((world, name, grid_energy, base, best[1] if best else None, xy))
    print(
        "\ncheapest drive that reached the goal, per route (grid: the route's own ECEM energy; climb: "
        "total ascent of the grid route, of the driven chassis and of the terrain under its centre)"
    )
    print(f"{'world':<8} {'route':<28} {'grid':>6} {'driven':>7} {'/min':>5} {'steps':>5}  climb [m]")
    for world, name, grid_energy, base, best, xy in summary:
        driven = (
            f"{best.energy:>7.2f} {best.energy / base:>5.2f} {best.steps:>5}"
            if best
            else "   none reached the goal"
        )
        climbs = f"grid {ascent(world.height_at(xy[:, 0], xy[:, 1])):.3f}"
        if best:
            p = best.positions
            climbs += (
                f", chassis {ascent(p[:, 2]):.3f}, terrain {ascent(world.height_at(p[:, 0], p[:, 1])):.3f}"
            )
        print(f"{world.kind:<8} {name:<28} {grid_energy:>6.2f} {driven}  {climbs}")


if __name__ == "__main__":
    main()
