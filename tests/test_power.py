import math

import numpy as np
import pytest

from econav.firmware_sim.plant import RoverPlant
from econav.firmware_sim.power import (
    PIONEER_POWERTRAIN as P,
)
from econav.firmware_sim.power import (
    BatteryMeter,
    PowertrainParams,
    bus_power,
    motor_power,
    pack_current,
)
from econav.firmware_sim.world import World

G = 9.81


def test_stalled_motor_pays_only_copper_losses():
    current = 2.0 / (P.gear_ratio * P.gear_efficiency * P.torque_constant)
    assert motor_power(P, 2.0, 0.0) == pytest.approx(P.armature_resistance * current**2)
    assert 2.0 < current < 2.4  # the 2 N m torque limit is ~2.2 A


def test_motoring_power_is_shaft_power_through_the_gearbox_plus_copper():
    tau, w = 1.0, 6.0
    tau_m = tau / (P.gear_ratio * P.gear_efficiency)
    expected = tau_m * P.gear_ratio * w + P.armature_resistance * (tau_m / P.torque_constant) ** 2
    assert motor_power(P, tau, w) == pytest.approx(expected)
    assert motor_power(P, tau, w) > tau * w / P.gear_efficiency  # losses on top of the shaft work


def test_back_driven_motor_generates_and_the_battery_gets_nothing_back():
    assert motor_power(P, -1.0, 6.0) < 0.0  # braking a turning wheel: the motor generates
    assert bus_power(P, [-1.0] * 4, [6.0] * 4) == pytest.approx(P.idle_power)
    assert bus_power(P, [0.0] * 4, [0.0] * 4) == pytest.approx(P.nominal_voltage * P.idle_current)


def test_bus_power_adds_the_driver_loss_per_motoring_wheel():
    one = motor_power(P, 1.0, 6.0)
    assert bus_power(P, [1.0, 1.0, -1.0, 0.0], [6.0, 6.0, 6.0, 0.0]) == pytest.approx(
        P.idle_power + 2 * one / P.driver_efficiency
    )


def test_pack_current_solves_the_terminal_equation():
    for power in (5.0, 60.0, 200.0):
        i = pack_current(P, power)
        assert (P.nominal_voltage - P.internal_resistance * i) * i == pytest.approx(power)
    with pytest.raises(ValueError, match="beyond"):
        pack_current(P, 1e4)
    assert pack_current(PowertrainParams(internal_resistance=0.0), 12.6) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "field, value",
    [("gear_efficiency", 0.0), ("gear_efficiency", 1.5), ("torque_constant", 0.0), ("idle_current", -1)],
)
def test_params_refuse_unphysical_values(field, value):
    with pytest.raises(ValueError, match=field):
        PowertrainParams(**{field: value})


def test_meter_integrates_power_over_time():
    m = BatteryMeter()
    for _ in range(240):
        m.update([1.0] * 4, [6.0] * 4, 1 / 240)
    assert m.seconds == pytest.approx(1.0)
    assert m.energy_j == pytest.approx(bus_power(P, [1.0] * 4, [6.0] * 4))
    assert m.shaft_positive_j == pytest.approx(24.0)
    m.reset()
    assert m.energy_j == m.shaft_positive_j == m.seconds == 0.0


def flat(crr):
    return World("flat", 0, np.zeros((201, 201)), 0.1, -10.0, -10.0, (), (-8.0, 0.0), (8.0, 0.0), crr)


def shaft_per_metre(crr):
    with RoverPlant(flat(crr)) as plant:
        plant.reset(-8.0, 0.0, 0.0)
        plant.command([6.0] * 4)
        plant.step(240)  # up to speed
        s0, x0 = plant.meter.shaft_positive_j, plant.truth().position[0]
        plant.step(240 * 4)
        return (plant.meter.shaft_positive_j - s0) / (plant.truth().position[0] - x0)


def test_plant_rolling_resistance_is_c_rr_times_the_weight():
    base = shaft_per_metre(0.0)  # contact losses of the rigid wheels alone
    assert base < 1.5
    for crr in (0.02, 0.10):
        force = shaft_per_metre(crr) - base
        assert force == pytest.approx(crr * 12.0 * G, rel=0.10)


def test_plant_meter_counts_the_idle_draw_at_rest_and_resets():
    with RoverPlant(flat(0.05)) as plant:
        plant.reset(0.0, 0.0, 0.0)
        plant.step(48)
        plant.command([0.0] * 4, max_torque=0.0)  # power stage off
        e0 = plant.meter.energy_j
        plant.step(240)
        assert plant.meter.energy_j - e0 == pytest.approx(P.idle_power, rel=1e-3)
        plant.reset(0.0, 0.0, math.pi)
        assert plant.meter.energy_j == 0.0
