"""A planner-ready model of the battery energy a motion costs, fitted to the plant's meter.

For a motion over planar length L [m], height change dz [m] and heading change dpsi [rad],
lasting T [s], on ground of rolling-resistance coefficient C_rr, with m g the rover's weight:

    E = p_time * T + k_turn * |dpsi|
        + max(0, k_roll * C_rr * m g * L + k_length * L + k_climb * m g * dz+ - k_descent * m g * dz-)

* p_time [W]: what the rover draws for being on (the electronics) and for moving at all;
* k_roll [-]: battery joules per joule of rolling-resistance work (1 / the drivetrain's
  efficiency at that load);
* k_length [J/m]: the ground-independent cost of driving a metre (contact losses, wheel speed);
* k_climb [-]: battery joules per joule of potential energy gained (dz+ = max(dz, 0));
* k_descent [-]: how much of the potential energy lost on a descent (dz- = max(-dz, 0)) pays
  the rolling work; never more than that work (the max), since the driver does not regenerate;
* k_turn [J/rad]: the tyres scrubbing sideways as a skid-steer rover turns.

The coefficients come from least squares over one-second windows of metered drives on
training worlds (``python benchmarks/energy_model.py --write``), which also reports the
prediction error on drives of held-out worlds; they are package data
(``battery_model.json``) so the onboard planner reads the same numbers. numpy only.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import asdict, dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from econav.controller.angles import wrap
from econav.errors import ConfigError

GRAVITY = 9.81
"""[m/s^2]"""
COEFFICIENTS = ("p_time", "k_roll", "k_length", "k_climb", "k_descent", "k_turn")
"""The fitted coefficients, in the order of :meth:`BatteryModel.features`' columns."""


@dataclass(frozen=True)
class BatteryModel:
    """Fitted coefficients (see the module docstring) and the motion figures a planner needs."""

    p_time: float
    """[W]"""
    k_roll: float
    """[-]"""
    k_length: float
    """[J/m]"""
    k_climb: float
    """[-]"""
    k_descent: float
    """[-]"""
    k_turn: float
    """[J/rad]"""
    mass: float
    """Rover mass the fit used [kg]."""
    cruise_speed: float
    """Planar speed driving straight [m/s]: a planner's T = L / cruise_speed for a straight move."""
    turn_rate: float
    """Yaw rate turning in place [rad/s]: a planner's T = |dpsi| / turn_rate for a turn."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ConfigError(f"battery model: {f.name} must be a finite number, got {value!r}")
            positive = f.name in ("mass", "cruise_speed", "turn_rate")
            if value < 0 or (positive and value == 0):
                bound = "> 0" if positive else ">= 0"
                raise ConfigError(f"battery model: {f.name} must be {bound}, got {value}")

    @property
    def weight(self) -> float:
        """m g [N]."""
        return self.mass * GRAVITY

    def energy(
        self,
        planar: ArrayLike,
        dz: ArrayLike,
        dpsi: ArrayLike,
        seconds: ArrayLike,
        rolling_resistance: float | ArrayLike,
    ) -> NDArray[np.float64]:
        """Battery energy [J] of each motion (arrays broadcast together)."""
        length = np.asarray(planar, dtype=np.float64)
        z = np.asarray(dz, dtype=np.float64)
        mg = self.weight
        traction = (
            self.k_roll * np.asarray(rolling_resistance, dtype=np.float64) * mg * length
            + self.k_length * length
            + self.k_climb * mg * np.maximum(z, 0.0)
            - self.k_descent * mg * np.maximum(-z, 0.0)
        )
        out: NDArray[np.float64] = (
            self.p_time * np.asarray(seconds, dtype=np.float64)
            + self.k_turn * np.abs(np.asarray(dpsi, dtype=np.float64))
            + np.maximum(traction, 0.0)
        )
        return out

    def route_energy(
        self, points: ArrayLike, rolling_resistance: float, start_yaw: float | None = None
    ) -> float:
        """Predicted battery energy [J] of driving a polyline of (N, 3) points x, y, z [m]:
        each segment straight at cruise speed; the heading changes of the route's chords
        TURN_CHORD_M apart (a grid route's zigzag is not driven: a tracker aims ahead), and the
        turn from ``start_yaw`` onto the route if given, turned at the turn rate."""
        p = np.asarray(points, dtype=np.float64)
        d = np.diff(p, axis=0)
        planar = np.hypot(d[:, 0], d[:, 1])
        if planar.sum() <= 1e-9:
            return 0.0
        s = np.concatenate([[0.0], np.cumsum(planar)])
        ss = np.append(np.arange(0.0, s[-1], TURN_CHORD_M), s[-1])
        cx, cy = np.interp(ss, s, p[:, 0]), np.interp(ss, s, p[:, 1])
        keep = np.hypot(np.diff(cx), np.diff(cy)) > 1e-9
        heading = np.arctan2(np.diff(cy), np.diff(cx))[keep]
        turns = [abs(wrap(float(b - a))) for a, b in itertools.pairwise(heading)]
        if start_yaw is not None:
            turns.append(abs(wrap(float(heading[0] - start_yaw))))
        turn = float(sum(turns))
        seconds = float(planar.sum()) / self.cruise_speed + turn / self.turn_rate
        straight = self.energy(planar, d[:, 2], 0.0, 0.0, rolling_resistance).sum()
        return float(straight + self.p_time * seconds + self.k_turn * turn)

    def to_json(self, meta: dict[str, Any] | None = None) -> str:
        """This model (and ``meta``: how it was fitted) as JSON text."""
        return json.dumps({"model": asdict(self), "fit": meta or {}}, indent=2, allow_nan=False) + "\n"

    @classmethod
    def from_json(cls, text: str, source: str = "battery model") -> BatteryModel:
        """Parse :meth:`to_json`'s text.

        Raises:
            ConfigError: not JSON, or the model's fields are missing, unknown or out of range.
        """
        try:
            values = json.loads(text)["model"]
        except (ValueError, KeyError, TypeError) as e:
            raise ConfigError(f"{source}: not a battery model file ({e})") from None
        names = {f.name for f in fields(cls)}
        if not isinstance(values, dict) or set(values) != names:
            got = sorted(values) if isinstance(values, dict) else values
            raise ConfigError(f"{source}: the model needs exactly {sorted(names)}, got {got}")
        try:
            return cls(**values)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None


TURN_CHORD_M = 0.5
"""Chord length over which :meth:`BatteryModel.route_energy` measures a route's turning [m]."""
MODEL_FILE = "battery_model.json"
"""Package data of :mod:`econav.controller`: the fitted model."""


def load(path: str | Path | None = None) -> BatteryModel:
    """The fitted model from ``path`` (default: the shipped fit)."""
    if path is None:
        text = resources.files("econav.controller").joinpath(MODEL_FILE).read_text()
        return BatteryModel.from_json(text, MODEL_FILE)
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the battery model ({e.strerror})") from None
    return BatteryModel.from_json(text, str(p))
