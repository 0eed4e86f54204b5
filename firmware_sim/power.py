"""The rover's powertrain: wheel torque and speed -> motor current -> battery power.

One model serves the plant's battery meter (:class:`BatteryMeter`, every physics step) and the
motor driver's current and voltage report (:mod:`econav.firmware_sim.motor_driver`, every
control cycle), so what the driver reports on the bus and what the meter records are the same
physics sampled at two rates.

Per wheel, with wheel torque tau_w [N m] and wheel speed w_w [rad/s] (the plant's joint state):

    w_m   = G * w_w                                   motor speed [rad/s]
    tau_m = tau_w / (G * eta_g)    if tau_w * w_w >= 0 (motoring: the gearbox loses on the way out)
    tau_m = tau_w * eta_g / G      otherwise           (back-driven: it loses on the way in)
    I     = tau_m / k                                 motor current [A]
    V     = k * w_m + R * I                           terminal voltage: back-EMF + copper drop [V]
    P_m   = V * I = tau_m * w_m + R * I^2             electrical power into the motor [W]

and for the pack:

    P_bus = V_oc * I_idle + sum over wheels of max(P_m, 0) / eta_d      [W]

No regeneration: a motor that generates (P_m < 0, braking or driven downhill) dumps that power
in the driver's brake circuit, and the battery pays nothing for it, as in an H-bridge driver
without a regenerative converter. The pack current I_b solves P_bus = (V_oc - R_b * I_b) * I_b;
the battery energy of a drive is the integral of P_bus, the energy at the pack's terminals
(what a battery monitor integrating volts times amps records; the pack's own I_b^2 R_b heat is
not in it).

The constants describe a 12 V brushed DC gearmotor of the class the Pioneer 3-AT uses (a
Pittman GM9236-series motor with a ~50:1 gearhead); they are representative figures for that
class, not measurements of one robot, chosen so that the plant's 2 N m wheel torque limit is a
2.2 A motor current and its 6 rad/s wheel speed limit needs 6.9 V of back-EMF from the 12 V pack.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final


@dataclass(frozen=True)
class PowertrainParams:
    """Motor, gearbox, driver and battery constants (see the module docstring)."""

    torque_constant: float = 0.0229
    """k: motor torque per amp [N m/A], equal to its back-EMF constant [V s/rad]."""
    armature_resistance: float = 0.71
    """R: motor terminal resistance [ohm]: the copper losses."""
    gear_ratio: float = 49.8
    """G: motor turns per wheel turn [-]."""
    gear_efficiency: float = 0.80
    """eta_g: gearbox efficiency [-], either direction (a multi-stage spur gearhead)."""
    driver_efficiency: float = 0.95
    """eta_d: H-bridge efficiency from the battery bus to the motor terminals [-]."""
    idle_current: float = 0.4
    """I_idle: electronics current (driver logic, sensors) [A], drawn whenever the rover is on."""
    nominal_voltage: float = 12.6
    """V_oc: battery open-circuit voltage [V]."""
    internal_resistance: float = 0.08
    """R_b: battery internal resistance [ohm]."""

    def __post_init__(self) -> None:
        for name in ("torque_constant", "gear_ratio", "nominal_voltage"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        for name in ("gear_efficiency", "driver_efficiency"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in (0, 1]")
        for name in ("armature_resistance", "idle_current", "internal_resistance"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")

    @property
    def idle_power(self) -> float:
        """Electronics power [W]."""
        return self.nominal_voltage * self.idle_current


PIONEER_POWERTRAIN: Final = PowertrainParams()


def motor_power(p: PowertrainParams, wheel_torque: float, wheel_speed: float) -> float:
    """Electrical power into one motor [W] (negative: it generates) for the wheel's torque
    [N m] and speed [rad/s]."""
    g = p.gear_ratio
    if wheel_torque * wheel_speed >= 0.0:
        tau_m = wheel_torque / (g * p.gear_efficiency)
    else:
        tau_m = wheel_torque * p.gear_efficiency / g
    current = tau_m / p.torque_constant
    return (p.torque_constant * g * wheel_speed + p.armature_resistance * current) * current


def bus_power(p: PowertrainParams, wheel_torques: list[float], wheel_speeds: list[float]) -> float:
    """Power drawn from the battery [W] for the four wheels' torques [N m] and speeds [rad/s]."""
    drawn = 0.0
    for tau, w in zip(wheel_torques, wheel_speeds, strict=True):
        pm = motor_power(p, tau, w)
        if pm > 0.0:
            drawn += pm
    return p.idle_power + drawn / p.driver_efficiency


def pack_current(p: PowertrainParams, power: float) -> float:
    """Battery current [A] that delivers ``power`` [W] at the terminals, V = V_oc - R_b * I.

    Raises:
        ValueError: the pack cannot deliver that much power (V_oc^2 < 4 R_b P).
    """
    if p.internal_resistance == 0.0:
        return power / p.nominal_voltage
    disc = p.nominal_voltage**2 - 4.0 * p.internal_resistance * power
    if disc < 0.0:
        raise ValueError(f"{power:.0f} W is beyond what the pack can deliver")
    return (p.nominal_voltage - math.sqrt(disc)) / (2.0 * p.internal_resistance)


def pack_state(p: PowertrainParams, power: float) -> tuple[float, float]:
    """(pack current [A], bus voltage [V]) while the pack delivers ``power`` [W]: V = V_oc - R_b * I.
    A demand beyond what the pack can give (:func:`pack_current` refuses it) collapses it to its
    maximum-power point, I = V_oc / (2 R_b), V = V_oc / 2: what a driver measures on a pack
    pulled past its limit."""
    try:
        current = pack_current(p, power)
    except ValueError:
        current = p.nominal_voltage / (2.0 * p.internal_resistance)
    return current, p.nominal_voltage - p.internal_resistance * current


class BatteryMeter:
    """Integrates the battery's energy and the wheels' shaft energy over physics steps."""

    def __init__(self, params: PowertrainParams = PIONEER_POWERTRAIN) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.energy_j = 0.0
        """Battery energy at the terminals since the reset [J]."""
        self.shaft_positive_j = 0.0
        """Sum over steps and wheels of max(tau * w, 0) * dt: the wheels' positive shaft work [J]."""
        self.seconds = 0.0

    def update(self, wheel_torques: list[float], wheel_speeds: list[float], dt: float) -> float:
        """Add one step of ``dt`` [s]; returns the step's battery power [W]."""
        power = bus_power(self.params, wheel_torques, wheel_speeds)
        self.energy_j += power * dt
        self.shaft_positive_j += (
            sum(max(t * w, 0.0) for t, w in zip(wheel_torques, wheel_speeds, strict=True)) * dt
        )
        self.seconds += dt
        return power
