"""Hostile sensor values the filters do not withstand yet: an attack on the controller, feeding
frames with valid checksums and counters as a compromised or faulty GPS node would, found them.
Strict xfail: each test states what the filter should do, and a fix shows as XPASS."""

import numpy as np
import pytest

from econav.controller.altitude import AltitudeSmoother
from econav.controller.estimator import PoseEstimator


@pytest.mark.xfail(
    strict=True,
    reason="the GPS gate's lock-out recovery (update_gps) takes the 6th of fixes that agree "
    "within gps_reset_spread, however far they are: six fixes 8 km off move the estimate there",
)
def test_six_agreeing_gps_fixes_kilometres_away_do_not_move_the_estimate_there():
    rng = np.random.default_rng(0)
    est = PoseEstimator()
    est.reset(0.0, 0.0, 0.0, position_sigma=0.05, heading_sigma=0.05)
    for _ in range(50):  # at rest, genuine fixes
        est.predict(0.02)
        est.update_gps(*rng.normal(0.0, 0.05, 2))
    for _ in range(6):  # 1.2 s of a spoofed position 8 km east, steady
        est.predict(0.2)
        est.update_gps(8000.0 + rng.normal(0.0, 0.05), rng.normal(0.0, 0.05))
    assert abs(est.x[0]) < 10.0, est.x


@pytest.mark.xfail(
    strict=True,
    reason="the altitude smoother starts on the first two fixes that agree with each other; two "
    "forged ones 100 m up lock it out of every genuine fix, and its climb counter then charges a "
    "climb that never happened",
)
def test_a_forged_starting_altitude_is_given_up_once_genuine_fixes_disagree_with_it():
    rng = np.random.default_rng(1)
    sm = AltitudeSmoother()
    sm.add(0.0, 100.0)
    sm.add(0.02, 100.0)  # two forged fixes that agree: the filter starts at 100 m
    for i in range(1, 101):  # then 20 m of level ground at 0 m, a fix every 0.2 m
        sm.add(0.02 + 0.2 * i, float(rng.normal(0.0, sm.params.gps_z_sigma)))
    assert abs(sm.smoothed()[-1].z) < 1.0, [round(p.z, 2) for p in sm.smoothed()]
