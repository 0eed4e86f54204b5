import json
import math

import numpy as np
import pytest

from econav.controller.battery_model import BatteryModel, load
from econav.errors import ConfigError
from econav.training.battery_fit import Windows, fit, motion_figures, route_prediction_error

TRUE = BatteryModel(
    p_time=8.0, k_roll=1.6, k_length=1.2, k_climb=1.8, k_descent=0.6, k_turn=7.0,
    mass=12.0, cruise_speed=0.6, turn_rate=0.4,
)  # fmt: skip


def test_energy_terms_add_up_and_a_descent_never_pays_more_than_the_rolling_work():
    mg = 12.0 * 9.81
    level = TRUE.energy(2.0, 0.0, 0.0, 4.0, 0.05)
    assert level == pytest.approx(8.0 * 4.0 + 1.6 * 0.05 * mg * 2.0 + 1.2 * 2.0)
    assert TRUE.energy(2.0, 0.3, 0.0, 4.0, 0.05) - level == pytest.approx(1.8 * mg * 0.3)
    steep_down = TRUE.energy(2.0, -0.7, 0.5, 4.0, 0.05)
    assert steep_down == pytest.approx(8.0 * 4.0 + 7.0 * 0.5)  # traction clamped at 0, no regeneration


def test_route_energy_charges_a_corner_and_the_turn_onto_the_route():
    straight = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]])
    corner = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, 0.0]])
    turn = TRUE.k_turn * math.pi / 2 + TRUE.p_time * (math.pi / 2) / TRUE.turn_rate
    assert TRUE.route_energy(corner, 0.05) - TRUE.route_energy(straight, 0.05) == pytest.approx(turn)
    facing_away = TRUE.route_energy(straight, 0.05, start_yaw=math.pi / 2)
    assert facing_away - TRUE.route_energy(straight, 0.05) == pytest.approx(turn)


def synthetic(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    seconds = np.full(n, 1.0)
    spin = rng.random(n) < 0.2
    planar = np.where(spin, 0.0, rng.uniform(0.1, 0.66, n))
    dz = np.where(spin, 0.0, planar * rng.uniform(-0.3, 0.3, n))
    dpsi = np.where(spin, rng.uniform(0.3, 1.0, n), rng.uniform(0.0, 0.09, n))
    crr = rng.choice([0.02, 0.05, 0.10], n)
    return Windows(planar, dz, dpsi, seconds, crr, TRUE.energy(planar, dz, dpsi, seconds, crr))


def test_fit_recovers_the_coefficients_of_noise_free_windows():
    w = synthetic()
    model = fit(w, w)
    for name in ("p_time", "k_roll", "k_length", "k_climb", "k_descent", "k_turn"):
        assert getattr(model, name) == pytest.approx(getattr(TRUE, name), rel=0.02), name
    speed, rate = motion_figures(w)
    assert model.cruise_speed == speed and model.turn_rate == rate
    assert route_prediction_error(np.array([110.0, 90.0]), np.array([100.0, 100.0])) == pytest.approx(0.1)


def test_motion_figures_need_straight_and_turning_windows():
    w = synthetic(50)
    only_straight = Windows(w.planar + 0.1, w.dz, w.dpsi * 0, w.seconds, w.rolling_resistance, w.energy)
    with pytest.raises(ValueError, match="no straight or no turning"):
        motion_figures(only_straight)


def test_the_shipped_fit_loads_and_says_how_it_was_made():
    model = load()
    assert model.mass == 12.0 and model.p_time > 0 and model.k_climb > 0
    from importlib import resources

    meta = json.loads(resources.files("econav.controller").joinpath("battery_model.json").read_text())["fit"]
    assert meta["command"].startswith("python benchmarks/energy_model.py")
    assert meta["held_out"]["all"]["drives"] > 0


@pytest.mark.parametrize(
    "text, says",
    [("not json", "not a battery model file"), ('{"fit": {}}', "not a battery model file"),
     ('{"model": {"p_time": 1}}', "needs exactly"),
     (json.dumps({"model": {**vars(TRUE), "k_turn": -1.0}}), "k_turn must be >= 0"),
     (json.dumps({"model": {**vars(TRUE), "cruise_speed": 0.0}}), "cruise_speed must be > 0"),
     (json.dumps({"model": {**vars(TRUE), "mass": "heavy"}}), "mass must be a finite number")],
)  # fmt: skip
def test_a_bad_model_file_is_refused_by_name(tmp_path, text, says):
    path = tmp_path / "m.json"
    path.write_text(text)
    with pytest.raises(ConfigError, match=says) as e:
        load(path)
    assert str(path) in str(e.value)


def test_model_round_trips_through_json():
    assert BatteryModel.from_json(TRUE.to_json({"note": 1})) == TRUE
