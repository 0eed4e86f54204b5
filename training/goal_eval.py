"""Judging a goal-conditioned policy on held-out worlds, beside pure-pursuit drives of two routes.

For each start/goal pair of each world (:mod:`econav.training.goal_pairs`, seeds outside the
training pool), three drives from the same start in the same env (same plant, sensors, step
limit, outcomes):

* ``policy``: the policy, following the battery planner's route (its state holds the route);
* ``battery_route``: the pure-pursuit tracker (:class:`econav.training.tracker.RouteTracker`,
  default settings, true pose) on the same route;
* ``shortest_route``: the tracker on the shortest drivable route (the ECEM oracle's length
  search, :func:`econav.training.oracle.plan`).

Where a drive strays more than STRAY_M from its route it is given a new one from the rover's
sensed pose, as the onboard navigator does (``replan``; at most MAX_REPLANS a drive): the policy
and the battery-route tracker from the navigator's own solver on the world's map file
(:class:`econav.controller.navigator.InlinePlanner`), the shortest-route tracker from the
length search again. Where the rover stalls again after three recovery manoeuvres at about one
place, the policy's and the battery-route tracker's drives mark the ground ahead and replan
round it, as the navigator does (``mark_stalls``); the length search knows no marks, so the
shortest-route drive does not. Each replan has its own step limit, and a drive makes at most MAX_REPLANS.
Without ``replan`` a stray ends the drive ("strayed").

Where a stuck rover is driven free (``recover``) and an action that would drive into a mapped
obstacle is replaced by a spin (``guard``), it is so for every driver, as the onboard controller
does (:mod:`econav.controller.recovery`, :mod:`econav.controller.guard`).

Each drive reports its outcome, metered battery energy, ECEM, 3-D length, steps, replans,
recovery manoeuvres and guarded actions. The summary
per kind gives success, collision and time-out rates per driver and the paired battery figures:
means over the pairs every driver completed, and the mean of the per-pair ratios.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from econav.controller.battery_model import load as load_model
from econav.controller.hold import HOLD_MARGIN, ActionHold
from econav.controller.map_file import PLANNING_CLEARANCE_M
from econav.controller.navigator import InlinePlanner, PlanRequest
from econav.controller.recovery import RecoveryConfig
from econav.errors import NoRouteError
from econav.firmware_sim.maps import survey
from econav.firmware_sim.world import World
from econav.firmware_sim.worldgen import make_world
from econav.protocol.vehicle import VEHICLE
from econav.training.goal_env import GoalEnv, Replanner
from econav.training.goal_pairs import bank
from econav.training.oracle import build_graph, plan

DRIVERS = ("policy", "battery_route", "shortest_route")
Policy = Callable[[NDArray[np.float32]], tuple[int, NDArray[np.float32]]]
"""act(obs) -> (greedy action, Q-values), as :meth:`econav.controller.policy.OnnxPolicy.act`."""


@dataclass(frozen=True)
class DriveResult:
    outcome: str
    battery_j: float
    energy_u: float
    length_m: float
    steps: int
    replans: int
    recoveries: int
    guarded: int
    path: NDArray[np.float64]
    """(steps + 1, 3) true positions [m]."""

    def to_dict(self) -> dict[str, Any]:
        keys = ("outcome", "battery_j", "energy_u", "length_m", "steps", "replans", "recoveries", "guarded")
        return {k: getattr(self, k) for k in keys}


def _drive(
    env: GoalEnv, options: dict[str, Any], act: Callable[[GoalEnv, NDArray[np.float32]], int]
) -> DriveResult:
    obs, info = env.reset(seed=0, options=options)
    done, path = False, [info["position"]]
    while not done:
        obs, _, term, trunc, info = env.step(act(env, obs))
        path.append(info["position"])
        done = term or trunc
    return DriveResult(
        info["outcome"], info["battery_total_j"], info["energy_total"], info["path_length"], info["steps"],
        info["replans"], info["recoveries"], info["guarded"], np.array(path),
    )  # fmt: skip


def _held(policy: Policy, margin: float) -> Callable[[GoalEnv, NDArray[np.float32]], int]:
    """One drive's actions of ``policy``, its last action kept within ``margin`` as the onboard
    controller keeps it (:mod:`econav.controller.hold`)."""
    hold = ActionHold(margin)

    def act(env: GoalEnv, obs: NDArray[np.float32]) -> int:
        return hold.choose(*policy(obs), obs, env.last_action)

    return act


def _tracked(env: GoalEnv, _obs: NDArray[np.float32]) -> int:
    """The pure-pursuit tracker on the env's current route, from the true pose."""
    t = env.plant.truth()
    return env.tracker.act(float(t.position[0]), float(t.position[1]), t.yaw)


def battery_replanner(world: World, goal: tuple[float, float]) -> Replanner:
    """The onboard navigator's solver on ``world``'s map file, towards ``goal``."""
    radius = VEHICLE.footprint_radius + PLANNING_CLEARANCE_M
    solver = InlinePlanner(survey(world), load_model(), radius, VEHICLE.max_grade)

    def replan(
        xy: tuple[float, float], heading: float, marks: tuple[tuple[float, float], ...]
    ) -> NDArray[np.float64] | None:
        solver.submit(PlanRequest(0, xy, heading, goal, marks))
        answer = solver.poll()
        assert answer is not None
        return answer.points

    return replan


def shortest_replanner(world: World, graph: Any, goal: tuple[float, float]) -> Replanner:
    """The length search again, from where the rover is, towards ``goal`` (it knows no marks)."""

    def replan(xy: tuple[float, float], _heading: float, _marks: object) -> NDArray[np.float64] | None:
        try:
            return plan(world, xy, goal, graph=graph).shortest.points[:, :2]
        except NoRouteError:
            return None

    return replan


def evaluate_goal(
    policy: Policy,
    worlds: Sequence[tuple[str, int]],
    pairs: int,
    cache: str,
    progress: Callable[[str], None] | None = None,
    figures: Path | None = None,
    replan: bool = True,
    recover: bool = True,
    guard: bool = True,
    hold_margin: float = HOLD_MARGIN,
) -> list[dict[str, Any]]:
    """One row per (world, pair): the pair, its routes and the three drives (module docstring);
    with ``figures``, a PNG per world there of its first pair's routes and drives. The policy
    keeps its last action within ``hold_margin`` of the greedy one's Q-value (0: greedy)."""
    banks = bank(worlds, pairs, cache, jobs=1)
    rows: list[dict[str, Any]] = []
    for world in worlds:
        env = GoalEnv({world: banks[world]}, recovery=RecoveryConfig() if recover else None, guard=guard)
        w = make_world(*world)
        graph = build_graph(w)
        try:
            for i, pair in enumerate(banks[world]):
                row: dict[str, Any] = {"kind": world[0], "seed": world[1], "pair": i, "start": pair.start,
                                       "goal": pair.goal, "route_energy_j": pair.energy_j}  # fmt: skip
                opts: dict[str, Any] = {"world": world, "pair": i}
                if replan:
                    opts.update(replan=battery_replanner(w, pair.goal), mark_stalls=True)
                drives = {
                    "policy": _drive(env, opts, _held(policy, hold_margin)),
                    "battery_route": _drive(env, opts, _tracked),
                }
                shortest = None
                try:
                    shortest = plan(w, pair.start, pair.goal, graph=graph).shortest.points[:, :2]
                except NoRouteError:
                    row["shortest_route"] = None
                else:
                    opts = {**opts, "route": shortest, "mark_stalls": False}
                    if replan:
                        opts["replan"] = shortest_replanner(w, graph, pair.goal)
                    drives["shortest_route"] = _drive(env, opts, _tracked)
                row.update({d: r.to_dict() for d, r in drives.items()})
                if figures is not None and i == 0:
                    _draw(figures / f"{world[0]}-{world[1]}.png", w, pair, shortest, drives)
                rows.append(row)
                if progress is not None:
                    progress(
                        f"{world[0]} {world[1]} pair {i}: "
                        + ", ".join(f"{d} {_brief(row[d])}" for d in DRIVERS)
                    )
        finally:
            env.close()
    return rows


def _one_world(
    load: Callable[[], Policy], world: tuple[str, int], options: dict[str, Any]
) -> tuple[list[dict[str, Any]], list[str]]:
    """A worker's share of :func:`evaluate_goal_parallel`: one world's rows and progress lines."""
    lines: list[str] = []
    rows = evaluate_goal(load(), [world], progress=lines.append, **options)
    return rows, lines


def evaluate_goal_parallel(
    load: Callable[[], Policy],
    worlds: Sequence[tuple[str, int]],
    jobs: int,
    progress: Callable[[str], None] | None = None,
    **options: Any,
) -> list[dict[str, Any]]:
    """:func:`evaluate_goal` over ``worlds`` in ``jobs`` worker processes, one world a task; the
    rows in the order of ``worlds``, each world's progress lines as it finishes. ``load`` makes
    the policy in the worker (a picklable callable: an ONNX session does not cross processes)."""
    if jobs <= 1:
        return evaluate_goal(load(), worlds, progress=progress, **options)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # the cache is filled first, once per world, so no two workers plan the same bank
    bank(worlds, options["pairs"], options["cache"], jobs=jobs)
    done: dict[tuple[str, int], list[dict[str, Any]]] = {}
    spawn = multiprocessing.get_context("spawn")  # the parent's ONNX runtime threads stay behind
    with ProcessPoolExecutor(jobs, mp_context=spawn) as pool:
        futures = {pool.submit(_one_world, load, w, options): w for w in worlds}
        for future in as_completed(futures):
            rows, lines = future.result()
            done[futures[future]] = rows
            if progress is not None:
                for line in lines:
                    progress(line)
    return [row for w in worlds for row in done[w]]


def _brief(d: dict[str, Any] | None) -> str:
    if d is None:
        return "no route"
    again = f" ({d['replans']} replans)" if d.get("replans") else ""
    again += f" ({d['recoveries']} recoveries)" if d.get("recoveries") else ""
    again += f" ({d['guarded']} guarded)" if d.get("guarded") else ""
    return (f"{d['outcome']} {d['battery_j']:.0f} J" if d["outcome"] == "goal" else d["outcome"]) + again


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per kind (and "all"): rates per driver, and the paired battery figures."""
    out: dict[str, dict[str, Any]] = {}
    kinds = sorted({r["kind"] for r in rows})
    for kind in [*kinds, "all"]:
        sel = [r for r in rows if kind in ("all", r["kind"])]
        entry: dict[str, Any] = {"pairs": len(sel), "worlds": len({(r["kind"], r["seed"]) for r in sel})}
        for d in DRIVERS:
            drives = [r[d] for r in sel if r[d] is not None]
            n = max(len(drives), 1)
            entry[d] = {
                "success": sum(x["outcome"] == "goal" for x in drives) / n,
                "collisions": sum(x["outcome"] == "collision" for x in drives) / n,
                "timeouts": sum(x["outcome"] == "timeout" for x in drives) / n,
                "strayed": sum(x["outcome"] == "strayed" for x in drives) / n,
                "replans": sum(x.get("replans", 0) for x in drives) / n,
                "recoveries": sum(x.get("recoveries", 0) for x in drives) / n,
                "guarded": sum(x.get("guarded", 0) for x in drives) / n,
            }
        both = [r for r in sel if all(r[d] is not None and r[d]["outcome"] == "goal" for d in DRIVERS)]
        entry["paired"] = len(both)
        for d in DRIVERS:
            entry[d]["battery_mean_j"] = (
                float(np.mean([r[d]["battery_j"] for r in both])) if both else math.nan
            )
            entry[d]["energy_mean_u"] = float(np.mean([r[d]["energy_u"] for r in both])) if both else math.nan
        for a, b in (
            ("policy", "shortest_route"),
            ("policy", "battery_route"),
            ("battery_route", "shortest_route"),
        ):
            ratios = [r[a]["battery_j"] / r[b]["battery_j"] for r in both]
            entry[f"{a}/{b}"] = float(np.mean(ratios)) if ratios else math.nan
        out[kind] = entry
    return out


def _draw(
    path: Path, world: Any, pair: Any, shortest: NDArray[np.float64] | None, drives: dict[str, DriveResult]
) -> None:
    """One pair's planned routes and the three drives over the world's height map."""
    from dataclasses import replace

    from econav.firmware_sim.plot import Overlay, draw_world

    path.parent.mkdir(parents=True, exist_ok=True)
    overlays = [Overlay(pair.route, "battery-optimal route", "white", "--")]
    if shortest is not None:
        overlays.append(Overlay(shortest, "shortest route", "grey", ":"))
    colours = {"policy": "red", "battery_route": "yellow", "shortest_route": "cyan"}
    for d, r in drives.items():
        arrived = f", {r.battery_j:.0f} J" if r.outcome == "goal" else ""
        overlays.append(Overlay(r.path, f"{d.replace('_', ' ')} drive: {r.outcome}{arrived}", colours[d]))
    drawn = replace(world, start=pair.start, goal=pair.goal)
    draw_world(drawn, path, overlays, f"{world.kind} world {world.seed}: a held-out start and goal")
