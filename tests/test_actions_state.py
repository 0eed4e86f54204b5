import math

import numpy as np
import pytest

from econav.controller.actions import ACTION_TABLE, N_ACTIONS, V_MAX, is_abrupt_switch, wheel_speeds
from econav.controller.state import OBS_SIZE, ObservationSpec, SlopeEstimator, build_observation, proximity


def test_action_table_matches_eq12_with_signs():
    v = V_MAX
    np.testing.assert_allclose(
        ACTION_TABLE,
        [
            [v, v, v, v],
            [v / 2] * 4,
            [-v, v, -v, v],
            [v / 4, v / 2, v / 4, v / 2],
            [v, -v, v, -v],
            [v / 2, v / 4, v / 2, v / 4],
        ],
    )
    assert N_ACTIONS == 6
    with pytest.raises(ValueError):
        ACTION_TABLE[0, 0] = 1.0


@pytest.mark.parametrize("bad", [-1, 6, 2.0, True, "0"])
def test_wheel_speeds_refuses_bad_actions(bad):
    with pytest.raises(ValueError, match="action"):
        wheel_speeds(bad)


def test_abrupt_switches():
    assert not is_abrupt_switch(None, 2)
    assert not is_abrupt_switch(0, 0)
    assert not is_abrupt_switch(0, 1)  # forward -> half forward
    assert not is_abrupt_switch(3, 5)  # slow left -> slow right
    assert is_abrupt_switch(0, 2)  # forward -> left spin reverses the left wheels
    assert is_abrupt_switch(2, 4)  # left spin -> right spin
    assert is_abrupt_switch(1, 4)


def test_observation_layout_and_normalisation():
    spec = ObservationSpec()
    obs = build_observation((0.0, -10.0), (3.0, -6.0), (2.0, 0.01), math.pi / 2, math.pi / 8, spec)
    assert obs.dtype == np.float32 and obs.shape == (OBS_SIZE,)
    np.testing.assert_allclose(obs, [5.0 / spec.dist_scale, 0.0, 1.0, 0.5, 0.0, 0.5, 1.0, 0.75], atol=1e-6)


def test_observation_stays_in_unit_box_and_refuses_nan():
    obs = build_observation((50.0, -50.0), (-50.0, 50.0), (-1.0, 9.0), 7.0, -3.0)
    assert np.all((obs >= 0) & (obs <= 1))
    with pytest.raises(ValueError, match="finite"):
        build_observation((math.nan, 0.0), (0.0, 0.0), (1.0, 1.0), 0.0, 0.0)


def test_proximity_is_one_when_touching():
    np.testing.assert_allclose(proximity([0.01, 2.0, 5.0, 1.005]), [1.0, 0.0, 0.0, 0.5])


def test_slope_estimator_on_a_ramp():
    est = SlopeEstimator(baseline=0.5)
    slope = math.radians(10)
    for k in range(20):
        x = 0.1 * k
        est.update(x, 0.0, x * math.tan(slope))
    assert est.slope == pytest.approx(slope)
    est.reset()
    assert est.slope == 0.0


def test_slope_estimator_reads_zero_when_not_moving():
    est = SlopeEstimator(baseline=0.5)
    for z in (0.0, 0.3, -0.2, 0.1):
        est.update(1.0, 1.0, z)
    assert est.slope == 0.0
    with pytest.raises(ValueError):
        SlopeEstimator(baseline=0.0)
