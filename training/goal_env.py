"""Gymnasium environment: drive to a goal given at reset along the battery planner's route, on
a pool of generated worlds, rewarded on the battery energy the plant meters.

## Description
Each episode is one start/goal pair of one world of the pool (:mod:`econav.training.goal_pairs`),
with the route the battery planner made for it. The world changes every ``episodes_per_world``
episodes (the PyBullet terrain is rebuilt). Actions, timing, sensors and the outcomes of
:class:`econav.training.env.EconavEnv` are the same, plus "strayed": the rover more than
STRAY_M from its route. Given a replanner at reset (``options["replan"]``), the env does what
the onboard navigator does there instead: a new route from the rover's sensed pose to the goal,
at most ``max_replans`` times an episode, each with its own step limit. Given a
:class:`~econav.controller.recovery.RecoveryConfig`, a stuck rover is driven free as the
controller does (:mod:`econav.controller.recovery`): the env drives the manoeuvre's action in
place of the one it is given, and says so in ``info["action"]``. With ``guard`` (the default),
an action that would drive the rover into an obstacle on the world's map is replaced by a spin
towards the route first, as the controller's collision guard does (:mod:`econav.controller.guard`).

## Observation space
``Box(0, 1, (17,), float32)``: the Eq 11 state, then the goal and the route points ahead in the
body frame (:mod:`econav.controller.route`), from the noisy sensors: GPS at 5 Hz held between
fixes, compass and distance sensors every step. Positions are normalised by the world's bounds
and the goal distance by its diagonal (:func:`econav.controller.state.area_spec`), as the
controller does with its map.

## Rewards (:class:`GoalReward`)
    r = w_p * (route length truly gained) - w_b * (metered battery energy of the step)
        + goal_bonus on arrival - failure_penalty on a collision, tip-over, leaving the world or
        straying

The route length gained is measured on the true pose every step (the observation's 5 Hz GPS
fix would pay it in lumps every fifth step); the reward is not part of what the policy sees.
The battery is what is minimised; the progress term pays for the distance covered, and with
w_p / w_b = 50 J/m above the ~20 J/m a drive at cruise speed costs, reaching the goal pays.

## Episode end
Terminated: goal, collision, tipped, out_of_bounds, strayed (with no replanner, or none left,
or no route from there). Truncated: the step limit of the route
(:func:`econav.training.tracker.route_step_limit`), counted from the step of the last replan.

## Info
As EconavEnv's (``energy``, ``energy_total``, ``battery_j``, ``battery_total_j``, ``path_length``,
``goal_dist``, ``outcome``, ``position``), plus ``world`` (kind, seed), ``pair`` (index in the
world's bank), ``route_energy_j`` (the planner's prediction), ``route_length_m``, ``replans``, and
``action`` (the action driven this step: the one given, the guard's or a recovery manoeuvre's),
``recoveries`` (manoeuvres this episode), ``guarded`` (actions the guard replaced this episode)
and ``expert_action``: what the pure-pursuit tracker
(:class:`econav.training.tracker.RouteTracker`, true pose) would do next on the route, for
guided exploration (never part of the observation).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Final

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from econav.controller.actions import N_ACTIONS, wheel_speeds
from econav.controller.energy import segment_energy
from econav.controller.guard import Guard
from econav.controller.navigator import stall_due
from econav.controller.recovery import Recovery, RecoveryConfig, Room, recover_on_route
from econav.controller.route import GOAL_OBS_SIZE, STRAY_M, RouteProgress, goal_observation
from econav.controller.state import SlopeEstimator, area_spec, build_observation
from econav.firmware_sim.maps import survey
from econav.firmware_sim.plant import RoverPlant, RoverTruth
from econav.firmware_sim.sensors import GpsFix, SensorNoise, SensorSuite
from econav.firmware_sim.worldgen import make_world
from econav.protocol.timing import PHYSICS_STEPS_PER_DECISION
from econav.tomlfile import check_range
from econav.training.env import DECISIONS_PER_GPS_FIX, FAILURES, SETTLE_STEPS, EnvConfig, episode_outcome
from econav.training.goal_pairs import GoalPair
from econav.training.tracker import RouteTracker, route_step_limit

Replanner = Callable[
    [tuple[float, float], float, tuple[tuple[float, float], ...]], "NDArray[np.float64] | None"
]
"""A new route ((N, 2) points [m]) from a position [m] and heading [rad] to the episode's goal,
round the marks ((x, y) [m], as the navigator's), or None when there is none."""
MAX_REPLANS: Final = 3
"""Replans an episode may make when given a replanner."""


@dataclass(frozen=True)
class GoalReward:
    """Weights of the goal env's reward (module docstring)."""

    progress_per_m: float = 1.0
    """w_p: reward per metre of route gained."""
    battery_per_j: float = 0.02
    """w_b: cost per joule of metered battery energy."""
    goal_bonus: float = 10.0
    failure_penalty: float = 10.0

    def __post_init__(self) -> None:
        for name in ("progress_per_m", "battery_per_j", "goal_bonus", "failure_penalty"):
            check_range(getattr(self, name), name, 0)


class GoalEnv(gym.Env[NDArray[np.float32], int]):
    """Goal-conditioned driving on a pool of worlds (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}  # type: ignore[misc]  # gymnasium declares it per instance

    def __init__(
        self,
        pairs: Mapping[tuple[str, int], Sequence[GoalPair]],
        episodes_per_world: int = 4,
        config: EnvConfig | None = None,
        reward: GoalReward | None = None,
        noise: SensorNoise | None = None,
        recovery: RecoveryConfig | None = None,
        guard: bool = True,
    ) -> None:
        if not pairs or not all(pairs.values()):
            raise ValueError("the goal env needs at least one world with at least one pair")
        check_range(episodes_per_world, "episodes_per_world", 1)
        self.pairs = {k: list(v) for k, v in pairs.items()}
        self.worlds = sorted(self.pairs)
        self.episodes_per_world = episodes_per_world
        self.config = config or EnvConfig()
        self.reward_config = reward or GoalReward()
        self.noise = noise or SensorNoise()
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(GOAL_OBS_SIZE,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)  # type: ignore[assignment]  # Space[np.int64]
        self._world_key: tuple[str, int] | None = None
        self._plant: RoverPlant | None = None
        self._episodes_here = 0
        self._slope = SlopeEstimator()
        self._sensors: SensorSuite | None = None
        self.recovery_config = recovery
        """How a stuck rover is driven free (None: it is not)."""
        self.guard = guard
        """Whether the collision guard checks each action."""
        self.guarded = 0

    @property
    def plant(self) -> RoverPlant:
        if self._plant is None:
            raise RuntimeError("call reset() before using the plant")
        return self._plant

    # ---- gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """A new episode; ``options`` may name ``world`` (kind, seed), ``pair`` (an index) and
        ``route`` ((N, 2) points [m] from the pair's start to its goal, followed instead of the
        planned one: evaluation drives other routes between the same ends), ``replan`` (a
        :data:`Replanner` called where the rover strays), ``max_replans`` (MAX_REPLANS) and
        ``mark_stalls`` (with a replanner and a recovery: where the rover stalls again after
        three manoeuvres at about one place, the route ahead is marked and replanned
        round, as the navigator does, :func:`~econav.controller.navigator.stall_due`; default
        False)."""
        super().reset(seed=seed)
        rng, opts = self.np_random, options or {}
        wanted = opts.get("world")
        if wanted is not None:
            key = (str(wanted[0]), int(wanted[1]))
        elif self._world_key is not None and self._episodes_here < self.episodes_per_world:
            key = self._world_key
        else:
            key = self.worlds[int(rng.integers(len(self.worlds)))]
        if key not in self.pairs:
            raise ValueError(f"world {key} is not in this env's pool")
        self._use_world(key)
        bank = self.pairs[key]
        i = int(opts["pair"]) if "pair" in opts else int(rng.integers(len(bank)))
        if not 0 <= i < len(bank):
            raise ValueError(f"pair {i} is outside the world's {len(bank)} pairs")
        self._episodes_here += 1
        self.pair, self.pair_index = bank[i], i
        self.goal = self.pair.goal
        route = np.asarray(opts["route"], np.float64) if "route" in opts else self.pair.route
        self._replanner: Replanner | None = opts.get("replan")
        self._replans_left = int(opts.get("max_replans", MAX_REPLANS)) if self._replanner else 0
        self._mark_stalls = bool(opts.get("mark_stalls", False))
        self._marks: list[tuple[float, float]] = []
        self._dropped: list[tuple[float, float]] = []
        self.replans = 0
        self._steps = 0
        self._recovery = Recovery(self.recovery_config) if self.recovery_config is not None else None
        self.guarded = 0
        self._last_action: int | None = None
        self._follow(route)
        plant = self.plant
        plant.reset(*self.pair.start, self.pair.start_yaw)
        plant.step(SETTLE_STEPS)
        self._battery_at_start = plant.meter.energy_j
        self._sensors = SensorSuite(plant, self.noise, rng)
        self._slope.reset()
        self._energy_total = 0.0
        self._path_length = 0.0
        self._position = plant.truth().position
        self._take_fix()
        obs = self._observe()
        return obs, self._info(0.0, 0.0, "running")

    @property
    def last_action(self) -> int | None:
        """The action driven at the last step (the recovery's or the guard's where either took
        over; None before the first step of the episode)."""
        return self._last_action

    def step(self, action: int) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if self._sensors is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}; expected an integer in [0, {N_ACTIONS})")
        action = int(action)
        if self._mark_stalls and self._recovery is not None:
            stall = stall_due(self._recovery, self.progress, self._dropped)
            if stall is not None:
                self._stalled(stall)
        override = self._recover() if self._recovery is not None else None
        if override is not None:
            action = override
        elif self.guard:  # as the navigator decides (Navigator.drive)
            driven = self._guard.check(action, self.progress, self._fix.x, self._fix.y, self._heading)
            self.guarded += driven != action
            action = driven
        self._last_action = action
        plant = self.plant
        plant.command(wheel_speeds(action))
        metered = plant.meter.energy_j
        plant.step(PHYSICS_STEPS_PER_DECISION)
        battery = plant.meter.energy_j - metered
        self._steps += 1
        truth = plant.truth()
        energy = segment_energy(self._position, truth.position)
        self._path_length += float(np.linalg.norm(truth.position - self._position))
        self._energy_total += energy
        self._position = truth.position
        if self._steps % DECISIONS_PER_GPS_FIX == 0:
            self._take_fix(truth)
        obs = self._observe(truth)
        gained = self.truth_progress.update(float(truth.position[0]), float(truth.position[1]))
        goal_dist = math.hypot(self.goal[0] - truth.position[0], self.goal[1] - truth.position[1])
        outcome = episode_outcome(
            self.config, self._world, truth, goal_dist, self._sensors.bumper(), self._steps >= self.t_max
        )
        if outcome in ("running", "timeout") and self.progress.offset_m > STRAY_M:
            if self._replan():
                outcome, obs = "running", self._observe(truth)
            else:
                outcome = "strayed"
        rc = self.reward_config
        reward = rc.progress_per_m * gained - rc.battery_per_j * battery
        if outcome == "goal":
            reward += rc.goal_bonus
        elif outcome in (*FAILURES, "strayed"):
            reward -= rc.failure_penalty
        terminated = outcome not in ("running", "timeout")
        return obs, reward, terminated, outcome == "timeout", self._info(energy, battery, outcome, truth)

    def close(self) -> None:
        if self._plant is not None:
            self._plant.close()
            self._plant = None

    @property
    def tracker(self) -> RouteTracker:
        """The pure-pursuit tracker on the current route (``expert_action``)."""
        return self._expert

    # ---- internals -------------------------------------------------------------------------
    def _follow(self, route: NDArray[np.float64]) -> None:
        self.progress = RouteProgress(route)
        """Where the rover is along the route by its sensors (the observation, straying)."""
        self.truth_progress = RouteProgress(route)
        """Where it truly is along the route, every step (the reward's progress term)."""
        self.t_max = self._steps + route_step_limit(route)
        self._expert = RouteTracker(route)
        if self._recovery is not None:
            self._recovery.reset()  # progress counts along the new route

    def _recover(self) -> int | None:
        """The recovery's action where the rover is stuck (None: none), from what the last
        observation was made of (the GPS fix, compass and ranges)."""
        assert self._recovery is not None
        fix = self._fix
        return recover_on_route(
            self._recovery,
            self._room,
            self.progress,
            fix.x,
            fix.y,
            self._heading,
            self._last_action,
            self._ranges,
        )

    def _stalled(self, stall: tuple[float, float]) -> None:
        """The ground at ``stall`` keeps the rover stuck: marked, and a route round it. As the
        navigator does, where no route goes round it the mark is dropped (no replan used up)
        and the rover drives on with no stall marked near it again."""
        self._marks.append(stall)
        left = self._replans_left
        if not self._replan():
            self._marks.pop()
            self._dropped.append(stall)
            self._replans_left = left

    def _replan(self) -> bool:
        """A new route from the sensed pose, as the navigator makes; False if none."""
        if self._replanner is None or self._replans_left <= 0:
            return False
        assert self._sensors is not None
        self._replans_left -= 1
        route = self._replanner((self._fix.x, self._fix.y), self._sensors.compass(), tuple(self._marks))
        if route is None:
            return False
        self.replans += 1
        self._follow(np.asarray(route, np.float64))
        self.truth_progress.update(*self._position[:2])
        self.progress.update(self._fix.x, self._fix.y)
        return True

    def _use_world(self, key: tuple[str, int]) -> None:
        if key == self._world_key and self._plant is not None:
            return
        self.close()
        self._world = make_world(*key)
        x0, x1, y0, y1 = self._world.bounds
        self.obs_spec = area_spec(x0, y0, x1 - x0, y1 - y0)
        self._plant = RoverPlant(self._world)
        self._room = Room(survey(self._world))
        """Where a recovery manoeuvre may drive, from the world's map file (as the navigator's)."""
        self._guard = Guard(self._room)
        self._world_key, self._episodes_here = key, 0

    def _take_fix(self, truth: RoverTruth | None = None) -> None:
        assert self._sensors is not None
        self._fix: GpsFix = self._sensors.gps(truth)
        self._slope.update(self._fix.x, self._fix.y, self._fix.z)

    def _observe(self, truth: RoverTruth | None = None) -> NDArray[np.float32]:
        assert self._sensors is not None
        ranges = self._sensors.ranges()
        heading = self._sensors.compass(truth)
        self._heading, self._ranges = heading, (float(ranges[0]), float(ranges[1]))
        xy = (self._fix.x, self._fix.y)
        base = build_observation(xy, self.goal, self._ranges, heading, self._slope.slope, self.obs_spec)
        self.progress.update(*xy)
        return goal_observation(base, *xy, heading, self.goal, self.progress)

    def _info(
        self, energy: float, battery: float, outcome: str, truth: RoverTruth | None = None
    ) -> dict[str, Any]:
        p = self._position
        t = truth or self.plant.truth()
        return {
            "expert_action": self._expert.act(float(t.position[0]), float(t.position[1]), t.yaw),
            "action": -1 if self._last_action is None else self._last_action,
            "recoveries": 0 if self._recovery is None else self._recovery.manoeuvres,
            "guarded": self.guarded,
            "energy": energy,
            "energy_total": self._energy_total,
            "battery_j": battery,
            "battery_total_j": self.plant.meter.energy_j - self._battery_at_start,
            "path_length": self._path_length,
            "goal_dist": math.hypot(self.goal[0] - p[0], self.goal[1] - p[1]),
            "outcome": outcome,
            "position": (float(p[0]), float(p[1]), float(p[2])),
            "steps": self._steps,
            "world": self._world_key,
            "pair": self.pair_index,
            "route_energy_j": self.pair.energy_j,
            "route_length_m": self.progress.length_m,
            "replans": self.replans,
        }
