"""Fit :class:`econav.controller.battery_model.BatteryModel` to metered drives.

A drive is the privileged tracker (:mod:`econav.training.tracker`) driving a planned route in
the training env, whose plant meters the battery every physics step. Each drive is cut into
windows of ``WINDOW_STEPS`` decisions; a window's features are its planar length, the change
of terrain height under the chassis (the ground's, not the bouncing chassis'), its summed
absolute heading change and its duration, and its target is the metered energy. The fit is
bounded least squares (every coefficient >= 0) of the model's clamped form over all windows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from econav.controller.angles import wrap
from econav.controller.battery_model import COEFFICIENTS, BatteryModel
from econav.firmware_sim.rover import PIONEER_3AT
from econav.firmware_sim.world import World
from econav.protocol.timing import DECISION_DT
from econav.training.tracker import Drive

WINDOW_STEPS = 10
"""Decisions per fitting window (1 s)."""


@dataclass(frozen=True)
class Windows:
    """Features and metered energy of motion windows (arrays of one length)."""

    planar: NDArray[np.float64]
    dz: NDArray[np.float64]
    dpsi: NDArray[np.float64]
    seconds: NDArray[np.float64]
    rolling_resistance: NDArray[np.float64]
    energy: NDArray[np.float64]
    """Metered battery energy [J]."""

    @staticmethod
    def concat(parts: list[Windows]) -> Windows:
        names = Windows.__dataclass_fields__
        return Windows(*(np.concatenate([getattr(p, f) for p in parts]) for f in names))


def drive_windows(drive: Drive, world: World, window_steps: int = WINDOW_STEPS) -> Windows:
    """The windows of one drive (a last, shorter window included)."""
    xy = drive.positions[:, :2]
    z = world.height_at(xy[:, 0], xy[:, 1])
    step_planar = np.hypot(*np.diff(xy, axis=0).T)
    step_turn = np.abs([wrap(float(b - a)) for a, b in zip(drive.yaws[:-1], drive.yaws[1:], strict=True)])
    edges = np.append(np.arange(0, len(step_planar), window_steps), len(step_planar))
    a, b = edges[:-1], edges[1:]
    cum_planar = np.concatenate([[0.0], np.cumsum(step_planar)])
    cum_turn = np.concatenate([[0.0], np.cumsum(step_turn)])
    return Windows(
        planar=cum_planar[b] - cum_planar[a],
        dz=z[b] - z[a],
        dpsi=cum_turn[b] - cum_turn[a],
        seconds=(b - a) * DECISION_DT,
        rolling_resistance=np.full(len(a), world.rolling_resistance),
        energy=drive.battery[b] - drive.battery[a],
    )


def motion_figures(w: Windows) -> tuple[float, float]:
    """(cruise speed [m/s], turn rate [rad/s]) seen in the windows (cut them one decision long):
    the median planar speed of the windows that hardly turn (< 0.1 rad/s), and the mean yaw
    rate of those that do, so that a planner's time is L / cruise speed + |dpsi| / turn rate."""
    speed = w.planar / w.seconds
    rate = w.dpsi / w.seconds
    straight = rate < 0.1
    turning = ~straight
    if not straight.any() or not turning.any():
        raise ValueError("the drives hold no straight or no turning windows to measure")
    return float(np.median(speed[straight])), float(w.dpsi[turning].sum() / w.seconds[turning].sum())


def fit(w: Windows, steps: Windows, mass: float = PIONEER_3AT.mass) -> BatteryModel:
    """Bounded least squares of the model over windows ``w``; the planner's motion figures from
    the same drives cut into single decisions, ``steps`` (:func:`motion_figures`)."""
    cruise, spin = motion_figures(steps)
    scale = max(float(np.mean(w.energy)), 1e-9)

    def model(c: NDArray[np.float64]) -> BatteryModel:
        return BatteryModel(**dict(zip(COEFFICIENTS, map(float, c), strict=True)), mass=mass,
                            cruise_speed=cruise, turn_rate=spin)  # fmt: skip

    def residuals(c: NDArray[np.float64]) -> NDArray[np.float64]:
        pred = model(c).energy(w.planar, w.dz, w.dpsi, w.seconds, w.rolling_resistance)
        r: NDArray[np.float64] = (pred - w.energy) / scale
        return r

    x0 = np.array([5.0, 1.5, 1.0, 1.5, 0.5, 3.0])
    result = least_squares(residuals, x0, bounds=(0.0, np.inf))
    return model(result.x)


def route_prediction_error(predicted: NDArray[np.float64], metered: NDArray[np.float64]) -> float:
    """Mean absolute relative error of predicted against metered drive energies [-]."""
    return float(np.mean(np.abs(predicted - metered) / metered))
