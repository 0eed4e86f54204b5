"""Timing constants of the whole system, declared once (DESIGN.md, "Timing").

Every rate, period and timeout of the bus: the simulated rover, the motor driver and the onboard
controller read them here. Loop literals (cycles per heartbeat, per fault reset) derive from them.
"""

from __future__ import annotations

from typing import Final

PHYSICS_HZ: Final[int] = 240
"""PyBullet physics step rate [Hz]."""

CONTROL_HZ: Final[int] = 50
"""Onboard controller loop rate [Hz] (20 ms period)."""

DECISION_DIVIDER: Final[int] = 5
"""Controller cycles per policy decision; one decision is one training-env step."""

GPS_HZ: Final[int] = 5
"""GPS fix rate [Hz]."""

COMPASS_HZ: Final[int] = 50
"""Compass heading rate [Hz]."""

ENCODER_HZ: Final[int] = 50
"""Wheel encoder (motor status) rate [Hz]."""

RANGE_HZ: Final[int] = 50
"""Distance-sensor rate [Hz]."""

WATCHDOG_S: Final[float] = 0.2
"""Motor-driver command watchdog [s]: no valid command for this long brakes the rover."""

HEARTBEAT_HZ: Final[int] = 10
"""Heartbeat rate of the controller and the motor driver, and the DRIVER_STATE rate besides one
on every change [Hz]."""

SLOW_HZ: Final[int] = 1
"""Rate of DRIVER_DIAG and of the sensor and clock nodes' heartbeats [Hz]."""

FAULT_RESET_HZ: Final[int] = 1
"""The controller resets a driver fault other than the watchdog at most this often [Hz], so a
persisting fault stays visible on the bus."""

SENSOR_TIMEOUT_S: Final[float] = 0.5
"""Compass, encoders, range or driver state older than this: the controller stops [s]."""

GPS_TIMEOUT_S: Final[float] = 15.0
"""GPS older than this: the controller stops [s]; until then its estimator coasts on odometry."""

NODE_LOST_S: Final[float] = 0.5
"""A heartbeat older than this counts as a lost node [s]: the controller's view of the driver,
the simulator's view of the controller."""

CONTROL_DT: Final[float] = 1.0 / CONTROL_HZ
"""Controller period [s]."""

DECISION_HZ: Final[float] = CONTROL_HZ / DECISION_DIVIDER
"""Policy decision rate [Hz] (10 Hz)."""

DECISION_DT: Final[float] = DECISION_DIVIDER / CONTROL_HZ
"""Policy decision period [s] (0.1 s)."""

PHYSICS_DT: Final[float] = 1.0 / PHYSICS_HZ
"""Physics step [s]."""

PHYSICS_STEPS_PER_DECISION: Final[int] = round(PHYSICS_HZ * DECISION_DT)
"""Physics steps per policy decision (24)."""


HEARTBEAT_EVERY: Final[int] = CONTROL_HZ // HEARTBEAT_HZ
"""Control cycles between heartbeats (5)."""

SLOW_EVERY: Final[int] = CONTROL_HZ // SLOW_HZ
"""Control cycles between the 1 Hz frames (50)."""

GPS_EVERY: Final[int] = CONTROL_HZ // GPS_HZ
"""Control cycles between GPS fixes (10)."""

FAULT_RESET_EVERY: Final[int] = CONTROL_HZ // FAULT_RESET_HZ
"""Control cycles between resets of a persisting driver fault (50)."""


def _check() -> None:
    if abs(PHYSICS_STEPS_PER_DECISION - PHYSICS_HZ * DECISION_DT) > 1e-9:
        raise ValueError("a decision period must be a whole number of physics steps")
    for name, hz in (
        ("GPS", GPS_HZ),
        ("heartbeat", HEARTBEAT_HZ),
        ("slow", SLOW_HZ),
        ("fault reset", FAULT_RESET_HZ),
    ):
        if CONTROL_HZ % hz:
            raise ValueError(f"the {name} rate must divide the control rate")


_check()
