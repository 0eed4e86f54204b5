"""Gymnasium environment: the Pioneer 3-AT driving to a goal across an off-road world.

## Description
The rover starts at the world's default start, facing the goal, and must reach the goal with
as little ECEM energy as possible (paper Sec. 3). One step is one policy decision: the chosen
wheel speeds are held for DECISION_DT = 0.1 s, i.e. 24 PyBullet steps at 240 Hz.

## Action space
``Discrete(6)``, the action table of paper Eq 12 (:mod:`econav.controller.actions`), wheel speeds
(FL, FR, RL, RR) with v_max = 6.0 rad/s:

| action | name         | wheels                    |
|--------|--------------|---------------------------|
| 0      | forward      | ( v,   v,   v,   v  )     |
| 1      | half_forward | ( v/2, v/2, v/2, v/2)     |
| 2      | left_spin    | (-v,   v,  -v,   v  )     |
| 3      | slow_left    | ( v/4, v/2, v/4, v/2)     |
| 4      | right_spin   | ( v,  -v,   v,  -v  )     |
| 5      | slow_right   | ( v/2, v/4, v/2, v/4)     |

## Observation space
``Box(0, 1, (8,), float32)``, the state of paper Eq 11 built by
:func:`econav.controller.state.build_observation` from the *noisy* sensors (GPS at 5 Hz, held between
fixes; compass, distance sensors at every step); see that module for the table of entries.

## Rewards
Paper Eqs 13-20, :mod:`econav.training.reward`. ``info["reward_terms"]`` holds the seven terms.

## Starting state
Default start of the world, at rest, facing the goal; with ``start_jitter`` the position and
heading are perturbed uniformly by up to (start_jitter_m, start_jitter_yaw) from the seeded
``np_random``. The rover is let settle for SETTLE_STEPS physics steps before the first observation.

## Episode end
Terminated: the goal is reached (planar distance < goal_radius, outcome "goal"), the bumper
touches an obstacle ("collision"), the rover tips over ("tipped") or leaves the world
("out_of_bounds"). Truncated: t_max steps without termination ("timeout").

## Info
``energy`` (this step's ECEM energy over the true path) [u], ``energy_total`` [u],
``battery_j`` (this step's metered battery energy, :class:`econav.firmware_sim.power.BatteryMeter`)
[J], ``battery_total_j`` (since the reset, the settling steps excluded) [J],
``path_length`` [m] (3-D, true path), ``goal_dist`` [m], ``outcome``, ``position`` (true x, y, z),
``reward_terms``.

## Arguments
``world`` ("desert" | "forest" | "rocky"), ``world_seed`` (None = the default world),
``config`` (:class:`EnvConfig`), ``reward`` (:class:`econav.training.reward.RewardConfig`),
``noise`` (:class:`econav.firmware_sim.sensors.SensorNoise`).

## Version history
* v0: first release.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from econav.controller.actions import N_ACTIONS, is_abrupt_switch, wheel_speeds
from econav.controller.energy import segment_energy
from econav.controller.state import OBS_SIZE, ObservationSpec, SlopeEstimator, build_observation, proximity
from econav.firmware_sim.plant import RoverPlant, RoverTruth
from econav.firmware_sim.sensors import GpsFix, SensorNoise, SensorSuite
from econav.firmware_sim.world import World
from econav.firmware_sim.worldgen import drivable_mask, make_world
from econav.protocol.timing import DECISION_HZ, GPS_HZ, PHYSICS_STEPS_PER_DECISION
from econav.tomlfile import check_choice, check_range
from econav.training.reward import RewardConfig, reward_terms

SETTLE_STEPS = 48
"""Physics steps the rover rests on the ground after a reset (0.2 s)."""
DECISIONS_PER_GPS_FIX = round(DECISION_HZ / GPS_HZ)
RANDOM_START_MIN_GOAL_DIST = 1.5
"""Exploring starts lie at least this far from the goal [m]."""


@dataclass(frozen=True)
class EnvConfig:
    """Episode settings."""

    t_max: int = 600
    """Step limit (60 s; the default routes need about 25 s at full speed)."""
    goal_radius: float = 0.5
    """Planar distance to the goal that counts as reached [m]."""
    start_jitter_m: float = 0.0
    """Largest start position perturbation per axis [m]."""
    start_jitter_yaw: float = 0.0
    """Largest start heading perturbation [rad]."""
    tip_up_z: float = 0.5
    """The rover has tipped over when its up axis' z component falls below this (60 deg)."""
    edge_margin: float = 0.3
    """Leaving the world: the chassis centre closer than this to the edge [m]."""
    random_start_prob: float = 0.0
    """Training aid ("exploring starts", Sutton & Barto 5.3), never used in evaluation: the share
    of resets that start at a uniformly drawn drivable point joined to the goal (at least
    RANDOM_START_MIN_GOAL_DIST from it and 1 m from the edge) with a uniform heading. The goal's
    value then reaches the whole map instead of creeping back along one route."""

    route_start_prob: float = 0.0
    """Training aid (Backplay, Resnick et al. 2018), never used in evaluation: the share of resets
    that start at a uniformly drawn point of the oracle's minimum-energy route (jittered by up to
    0.2 m) heading along the route (+-0.3 rad). Drawn after random_start_prob's share."""

    route_start_route: str = "min_energy"
    """The route route_start_prob starts along: "min_energy" (the oracle's minimum-energy route) or
    "shaping" (the cheapest route under the oracle progress potential's own edge costs, its
    length and clearance prices included; needs progress_potential = "oracle"), so that the starts
    and the shaping lead the same way."""

    def without_training_aids(self) -> EnvConfig:
        """This config with every start at the default start (evaluation, export, validation)."""
        return replace(self, random_start_prob=0.0, route_start_prob=0.0)

    def __post_init__(self) -> None:
        check_range(self.t_max, "t_max", 1)
        check_range(self.goal_radius, "goal_radius", 0, lo_open=True)
        for name in ("start_jitter_m", "start_jitter_yaw", "edge_margin"):
            check_range(getattr(self, name), name, 0)
        check_range(self.tip_up_z, "tip_up_z", -1, 1)
        check_choice(self.route_start_route, "route_start_route", ("min_energy", "shaping"))
        for name in ("random_start_prob", "route_start_prob"):
            check_range(getattr(self, name), name, 0, 1)
        if self.random_start_prob + self.route_start_prob > 1.0:
            total = self.random_start_prob + self.route_start_prob
            raise ValueError(
                f"random_start_prob: random_start_prob + route_start_prob must be <= 1, got {total:g}"
            )


FAILURES = ("collision", "tipped", "out_of_bounds")
"""Outcomes that end an episode short of the goal (a timeout truncates it instead)."""


def episode_outcome(
    cfg: EnvConfig, world: World, truth: RoverTruth, goal_dist: float, bumper: bool, out_of_time: bool
) -> str:
    """The outcome after a step: "goal" (within cfg.goal_radius), one of FAILURES, "timeout" or
    "running", judged in that order on the true pose."""
    if goal_dist < cfg.goal_radius:
        return "goal"
    if bumper:
        return "collision"
    if truth.up_z < cfg.tip_up_z:
        return "tipped"
    if not world.contains(truth.position[0], truth.position[1], cfg.edge_margin):
        return "out_of_bounds"
    return "timeout" if out_of_time else "running"


def check_overrides(env: dict[str, Any], reward: dict[str, Any]) -> None:
    """Refuse override dicts that name fields EnvConfig or RewardConfig do not have, or values
    they refuse ("env: ..." or "reward: ..."), or a route start the reward cannot lead."""
    for what, given, cls in (("env", env, EnvConfig), ("reward", reward, RewardConfig)):
        unknown = set(given) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown {what} settings: {', '.join(sorted(unknown))}")
    try:
        env_cfg = EnvConfig(**env)
    except (TypeError, ValueError) as e:
        raise ValueError(f"env: {e}") from None
    try:
        reward_cfg = RewardConfig(**reward)
    except (TypeError, ValueError) as e:
        raise ValueError(f"reward: {e}") from None
    oracle_shaping = reward_cfg.progress_weight and reward_cfg.progress_potential == "oracle"
    if env_cfg.route_start_prob and env_cfg.route_start_route == "shaping" and not oracle_shaping:
        raise ValueError(
            'env: route_start_route "shaping" needs reward progress_potential "oracle" and a progress_weight'
        )


class EconavEnv(gym.Env[NDArray[np.float32], int]):
    """The paper's energy-aware navigation task on one world (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}  # type: ignore[misc]  # gymnasium declares it per instance

    def __init__(
        self,
        world: str | World = "desert",
        world_seed: int | None = None,
        config: EnvConfig | None = None,
        reward: RewardConfig | None = None,
        noise: SensorNoise | None = None,
    ) -> None:
        self.world = world if isinstance(world, World) else make_world(world, world_seed)
        self.config = config or EnvConfig()
        self.reward_config = reward or RewardConfig()
        self.noise = noise or SensorNoise()
        x0, x1, y0, y1 = self.world.bounds
        self.obs_spec = ObservationSpec(x_min=x0, y_min=y0, size_x=x1 - x0, size_y=y1 - y0)
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(OBS_SIZE,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)  # type: ignore[assignment]  # Space[np.int64]
        self.plant = RoverPlant(self.world)
        self.goal = self.world.goal
        g = self.world.goal
        s = self.world.start
        self.optimal_length = math.dist(
            (s[0], s[1], float(self.world.height_at(*s))), (g[0], g[1], float(self.world.height_at(*g)))
        )
        self._slope = SlopeEstimator()
        self._sensors: SensorSuite | None = None
        self._fix = GpsFix(0.0, 0.0, 0.0)
        self._steps = 0
        self._start_cells: NDArray[np.float64] | None = None
        self._route_points: NDArray[np.float64] | None = None
        self._cost_to_go = None
        if self.reward_config.progress_weight and self.reward_config.progress_potential == "oracle":
            from econav.training.oracle import cost_to_go

            rc = self.reward_config
            self._cost_to_go = cost_to_go(
                self.world,
                rc.oracle_length_cost,
                clearance_m=rc.oracle_clearance_m,
                clearance_cost=rc.oracle_clearance_cost,
            )
        if (
            self.config.route_start_prob
            and self.config.route_start_route == "shaping"
            and self._cost_to_go is None
        ):
            raise ValueError(
                'route_start_route "shaping" needs progress_potential "oracle" and a progress_weight'
            )

    # ---- gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        cfg, rng = self.config, self.np_random
        x, y = self.world.start
        yaw = self.world.start_yaw
        u = rng.random() if cfg.random_start_prob or cfg.route_start_prob else 1.0
        if u < cfg.random_start_prob:
            cells = self._random_start_cells()
            x, y = cells[int(rng.integers(len(cells)))]
            yaw = float(rng.uniform(-math.pi, math.pi))
        elif u < cfg.random_start_prob + cfg.route_start_prob:
            route = self._route()
            i = int(rng.integers(len(route) - 1))
            (x, y), (nx_, ny_) = route[i], route[min(i + 3, len(route) - 1)]
            x += float(rng.uniform(-0.2, 0.2))
            y += float(rng.uniform(-0.2, 0.2))
            yaw = math.atan2(ny_ - route[i][1], nx_ - route[i][0]) + float(rng.uniform(-0.3, 0.3))
        elif cfg.start_jitter_m > 0:
            x += float(rng.uniform(-cfg.start_jitter_m, cfg.start_jitter_m))
            y += float(rng.uniform(-cfg.start_jitter_m, cfg.start_jitter_m))
        if cfg.start_jitter_yaw > 0:
            yaw += float(rng.uniform(-cfg.start_jitter_yaw, cfg.start_jitter_yaw))
        self.plant.reset(x, y, yaw)
        self.plant.step(SETTLE_STEPS)
        self._battery_at_start = self.plant.meter.energy_j
        self._sensors = SensorSuite(self.plant, self.noise, rng)
        self._slope.reset()
        self._steps = 0
        self._prev_action: int | None = None
        self._energy_total = 0.0
        self._path_length = 0.0
        self._position = self.plant.truth().position
        self._phi = self._potential(self._position)
        self._take_fix()
        obs, _ = self._observe()
        return obs, self._info(0.0, 0.0, "running", {})

    def step(self, action: int) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if self._sensors is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}; expected an integer in [0, {N_ACTIONS})")
        a = int(action)
        self.plant.command(wheel_speeds(a))
        metered = self.plant.meter.energy_j
        self.plant.step(PHYSICS_STEPS_PER_DECISION)
        battery = self.plant.meter.energy_j - metered
        self._steps += 1
        truth = self.plant.truth()
        previous_goal_dist = math.hypot(self.goal[0] - self._position[0], self.goal[1] - self._position[1])
        previous_path_length = self._path_length
        energy = segment_energy(self._position, truth.position)
        self._path_length += float(np.linalg.norm(truth.position - self._position))
        self._energy_total += energy
        self._position = truth.position
        if self._steps % DECISIONS_PER_GPS_FIX == 0:
            self._take_fix(truth)
        obs, prox = self._observe(truth)

        cfg = self.config
        goal_dist = math.hypot(self.goal[0] - truth.position[0], self.goal[1] - truth.position[1])
        outcome = episode_outcome(
            cfg, self.world, truth, goal_dist, self._sensors.bumper(), self._steps >= cfg.t_max
        )
        phi = self._potential(truth.position)
        terms = reward_terms(
            self.reward_config,
            energy=energy,
            goal_dist=goal_dist,
            path_length=self._path_length,
            optimal_length=self.optimal_length,
            abrupt=is_abrupt_switch(self._prev_action, a),
            step=self._steps,
            t_max=cfg.t_max,
            max_proximity=prox,
            reached=outcome == "goal",
            failed=outcome in FAILURES,
            previous_goal_dist=previous_goal_dist,
            previous_path_length=previous_path_length,
            potential=phi,
            previous_potential=self._phi,
        )
        self._prev_action = a
        self._phi = phi
        terminated = outcome not in ("running", "timeout")
        truncated = outcome == "timeout"
        info = self._info(energy, battery, outcome, terms)
        return obs, float(sum(terms.values())), terminated, truncated, info

    def close(self) -> None:
        self.plant.close()

    # ---- internals -------------------------------------------------------------------------
    def _potential(self, position: NDArray[np.float64]) -> float | None:
        """Phi of the oracle progress term (None: the default, -D_t)."""
        if self._cost_to_go is None:
            return None
        return -self._cost_to_go.at(float(position[0]), float(position[1]))

    def _route(self) -> NDArray[np.float64]:
        if self._route_points is None:
            from econav.training.oracle import plan

            if self.config.route_start_route == "shaping" and self._cost_to_go is not None:
                pts = self._cost_to_go.route(self.world.start)
            else:
                pts = plan(self.world).min_energy.points[:, :2]
            far = np.hypot(pts[:, 0] - self.goal[0], pts[:, 1] - self.goal[1]) >= RANDOM_START_MIN_GOAL_DIST
            self._route_points = pts[far] if far.sum() >= 2 else pts
        return self._route_points

    def _random_start_cells(self) -> NDArray[np.float64]:
        if self._start_cells is None:
            w = self.world
            labels, _ = ndimage.label(drivable_mask(w))
            ny, nx = labels.shape
            xs = w.x_min + np.arange(nx) * w.resolution
            ys = w.y_min + np.arange(ny) * w.resolution
            gx, gy = np.meshgrid(xs, ys)
            gi = round((w.goal[0] - w.x_min) / w.resolution)
            gj = round((w.goal[1] - w.y_min) / w.resolution)
            x0, x1, y0, y1 = w.bounds
            ok = (labels == labels[gj, gi]) & (labels != 0)
            ok &= np.hypot(gx - w.goal[0], gy - w.goal[1]) >= RANDOM_START_MIN_GOAL_DIST
            ok &= (gx >= x0 + 1) & (gx <= x1 - 1) & (gy >= y0 + 1) & (gy <= y1 - 1)
            self._start_cells = np.column_stack([gx[ok], gy[ok]])
        return self._start_cells

    def _take_fix(self, truth: RoverTruth | None = None) -> None:
        assert self._sensors is not None
        self._fix = self._sensors.gps(truth)
        self._slope.update(self._fix.x, self._fix.y, self._fix.z)

    def _observe(self, truth: RoverTruth | None = None) -> tuple[NDArray[np.float32], float]:
        assert self._sensors is not None
        ranges = self._sensors.ranges()
        obs = build_observation(
            (self._fix.x, self._fix.y),
            self.goal,
            (float(ranges[0]), float(ranges[1])),
            self._sensors.compass(truth),
            self._slope.slope,
            self.obs_spec,
        )
        return obs, float(proximity(ranges, self.obs_spec).max())

    def _info(self, energy: float, battery: float, outcome: str, terms: dict[str, float]) -> dict[str, Any]:
        p = self._position
        return {
            "energy": energy,
            "energy_total": self._energy_total,
            "battery_j": battery,
            "battery_total_j": self.plant.meter.energy_j - self._battery_at_start,
            "path_length": self._path_length,
            "goal_dist": math.hypot(self.goal[0] - p[0], self.goal[1] - p[1]),
            "outcome": outcome,
            "position": (float(p[0]), float(p[1]), float(p[2])),
            "steps": self._steps,
            "reward_terms": terms,
        }
