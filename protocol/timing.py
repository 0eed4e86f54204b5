"""Timing constants of the whole system, declared once (DESIGN.md, "Timing").

Every rate here is a default that both the simulated rover and the onboard controller read;
nothing else in the code base writes these numbers down.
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


def _check() -> None:
    if abs(PHYSICS_STEPS_PER_DECISION - PHYSICS_HZ * DECISION_DT) > 1e-9:
        raise ValueError("a decision period must be a whole number of physics steps")
    if CONTROL_HZ % GPS_HZ:
        raise ValueError("the GPS rate must divide the control rate")


_check()
