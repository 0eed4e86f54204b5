"""The goal drive's action hold: the last action kept while its Q-value is within the margin."""

import numpy as np
import pytest
from test_controller_loop import Rover
from test_navigation import flat_map, navigator

from econav.controller.hold import ActionHold
from econav.controller.loop import LoopConfig, OnboardController, Status
from econav.controller.route import GOAL_OBS_NAMES, GOAL_OBS_SIZE
from econav.controller.state import proximity
from econav.errors import ConfigError
from econav.protocol.secoc import DEVELOPMENT_KEY


def q(*values):
    return np.array(values, np.float32)


CLEAR = np.zeros(GOAL_OBS_SIZE, np.float32)
"""A state whose range sensors see nothing within their reach."""


def test_the_last_action_is_kept_within_the_margin_and_left_beyond_it():
    hold = ActionHold(0.2)
    assert hold.choose(0, q(1.0, 0.0, 0.0), CLEAR, None) == 0  # nothing to keep yet
    assert hold.choose(2, q(0.9, 0.0, 1.05), CLEAR, 0) == 0 and hold.held == 1  # 0.15 behind: kept
    assert hold.choose(2, q(0.8, 0.0, 1.05), CLEAR, 0) == 2 and hold.last == 2  # 0.25 behind: greedy
    assert hold.choose(2, q(5.0, 0.0, 5.1), CLEAR, 2) == 2  # the kept action is the one chosen last
    hold.reset()
    assert hold.choose(0, q(1.0, 0.0, 0.95), CLEAR, 2) == 0 and hold.held == 1


def test_only_an_action_that_was_driven_is_kept():
    hold = ActionHold(0.2)
    assert hold.choose(0, q(1.0, 0.0, 0.0), CLEAR, None) == 0
    assert hold.choose(2, q(0.9, 0.0, 1.05), CLEAR, 1) == 2 and hold.held == 0  # the guard drove 1
    assert hold.choose(0, q(1.0, 0.0, 0.95), CLEAR, None) == 0 and hold.held == 0  # the rover stood


@pytest.mark.parametrize("entry", ["range_left", "range_right"])
@pytest.mark.parametrize(("reading_m", "held"), [(1.8, 0), (1.95, 1), (2.0, 1)])
def test_an_obstacle_in_sensor_range_drives_greedily(entry, reading_m, held):
    # sensor noise of 0.01 m below the 2 m reach is open ground; 1.8 m is something in sight
    hold = ActionHold(0.2)
    obs = CLEAR.copy()
    obs[GOAL_OBS_NAMES.index(entry)] = proximity([reading_m, reading_m])[0]
    assert hold.choose(0, q(1.0, 0.0, 0.0), CLEAR, None) == 0
    assert hold.choose(2, q(0.9, 0.0, 1.05), obs, 0) == (0 if held else 2) and hold.held == held


def test_a_margin_of_zero_is_greedy():
    hold = ActionHold(0.0)
    actions = [hold.choose(a, q(1.0, 1.0), CLEAR, d) for a, d in ((0, None), (1, 0), (0, 1), (1, 0))]
    assert actions == [0, 1, 0, 1] and hold.held == 0


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), True, "0.2"])
def test_a_bad_margin_is_refused(bad):
    with pytest.raises(ConfigError, match="action hold margin"):
        ActionHold(bad)


class AlternatingPolicy:
    """Greedy on forward and slow-left in turn, their Q-values 0.1 apart."""

    def __init__(self):
        self.n = 0

    def act(self, state):
        self.n += 1
        a = self.n % 2 * 3  # 3, 0, 3, 0, ... (slow_left, forward)
        values = np.zeros(6, np.float32)
        values[a], values[3 - a] = 1.0, 0.9
        return a, values


@pytest.mark.parametrize(("margin", "switches"), [(0.0, True), (0.2, False)])
def test_the_goal_drive_holds_its_action_against_a_near_equal_one(margin, switches):
    c = OnboardController(AlternatingPolicy(), DEVELOPMENT_KEY, LoopConfig(goal=None, hold_margin=margin),
                          navigator=navigator(flat_map()))  # fmt: skip
    rover = Rover(c, x=-4.0)
    [rover.step() for _ in range(10)]
    c.request_goal(4.0, 0.0)
    actions = []
    for _ in range(60):
        rover.step(0.3)
        if c.status is Status.DRIVING:
            actions.append(c.action)
    assert len(actions) > 30
    assert (len(set(actions)) > 1) is switches
    assert (c.hold.held > 0) is not switches
