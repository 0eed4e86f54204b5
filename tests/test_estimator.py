"""The pose EKF on synthetic tracks: beats raw GPS, coasts through outages, gates outliers."""

import math

import numpy as np
import pytest

from econav.controller.angles import wrap
from econav.controller.estimator import EstimatorParams, PoseEstimator

DT = 0.02  # 50 Hz
P = EstimatorParams()


def track(seconds=30.0, seed=0):
    """A drive with straights and turns: true (x, y, psi) and the wheel speeds that make it."""
    n = round(seconds / DT)
    t = np.arange(n) * DT
    v = np.where(t < 2, 0.3 * t, 0.6)  # m/s
    omega = 0.4 * np.sin(2 * math.pi * t / 15.0)  # rad/s
    psi = np.cumsum(omega) * DT
    x = np.cumsum(v * np.cos(psi)) * DT
    y = np.cumsum(v * np.sin(psi)) * DT
    w_mean = v / P.wheel_radius
    w_diff = omega * P.skid_factor * P.track / P.wheel_radius / 2
    wheels = np.column_stack([w_mean - w_diff, w_mean + w_diff, w_mean - w_diff, w_mean + w_diff])
    return x, y, psi, wheels


def run(x, y, psi, wheels, seed=0, gps_outage=None, gps_outlier_at=(), compass_scale=1.0, params=P,
        outlier=lambda k: (8.0, 0.0)):  # fmt: skip
    rng = np.random.default_rng(seed)
    est = PoseEstimator(params)
    est.reset(x[0], y[0], psi[0], position_sigma=0.1, heading_sigma=0.05)
    errors, raw_errors, heading_err, sigma = [], [], [], []
    gps = (x[0], y[0])
    for k in range(len(x)):
        enc = wheels[k] + rng.normal(0, 0.02, 4)
        est.predict(DT)
        est.update_odometry(enc)
        est.update_compass(wrap(psi[k] + rng.normal(0, math.radians(2.0) * compass_scale)))
        out = gps_outage is not None and gps_outage[0] <= k * DT < gps_outage[1]
        if k % 10 == 0 and not out:
            gps = (x[k] + rng.normal(0, 0.05), y[k] + rng.normal(0, 0.05))
            if k in gps_outlier_at:
                dx, dy = outlier(k)
                gps = (gps[0] + dx, gps[1] + dy)
            est.update_gps(*gps)
        errors.append(math.hypot(est.x[0] - x[k], est.x[1] - y[k]))
        raw_errors.append(math.hypot(gps[0] - x[k], gps[1] - y[k]))
        heading_err.append(abs(wrap(est.x[2] - psi[k])))
        sigma.append(est.position_sigma())
    return np.array(errors), np.array(raw_errors), np.array(heading_err), np.array(sigma), est


def rmse(e):
    return float(np.sqrt(np.mean(np.square(e))))


def test_fused_position_beats_the_raw_gps_by_half():
    e, raw, h, _, _ = run(*track())
    assert rmse(e[100:]) <= 0.5 * rmse(raw[100:])  # the raw fix is 5 Hz and held between fixes
    assert rmse(h) < math.radians(2.0)


def test_gps_outage_coasts_with_growing_covariance():
    e, _, _, sigma, est = run(*track(), gps_outage=(10.0, 20.0))
    k0, k1 = round(10.0 / DT), round(20.0 / DT)
    assert sigma[k1 - 1] > 3 * sigma[k0 - 1]  # uncertainty grows while coasting
    assert np.all(np.diff(sigma[k0 + 5 : k1]) > -1e-9)
    assert e[k1 - 1] < 1.5  # dead reckoning on odometry and compass holds within metres over 10 s
    assert e[-1] < 0.15  # and GPS pulls it back afterwards
    assert est.counts.gps_rejected == 0


def test_an_outlier_fix_is_gated_out():
    e, _, _, _, est = run(*track(), gps_outlier_at=(500, 1000))
    assert est.counts.gps_rejected == 2
    assert e.max() < 0.5


def slipping_track(seconds=30.0, slip=(8.0, 12.0), share=0.3):
    """track(), but from slip[0] to slip[1] the ground moves only ``share`` of what the wheels
    say (wheel slip on a climb): the odometry overstates the distance by metres."""
    _, _, psi, wheels = track(seconds)
    t = np.arange(len(psi)) * DT
    v = P.wheel_radius * wheels.mean(axis=1) * np.where((t >= slip[0]) & (t < slip[1]), share, 1.0)
    return np.cumsum(v * np.cos(psi)) * DT, np.cumsum(v * np.sin(psi)) * DT, psi, wheels


def test_a_filter_locked_out_by_its_gate_resets_to_gps():
    track_ = slipping_track()
    locked = run(*track_, params=EstimatorParams(gps_reset_after=10_000))
    e_locked, est_locked = locked[0], locked[4]
    e, _, _, _, est = run(*track_)
    assert e_locked[-1] > 0.5 and est_locked.counts.gps_rejected > 50  # refused to the end
    assert est.counts.gps_resets >= 1 and e[-1] < 0.15
    assert rmse(e) < 0.5 * rmse(e_locked)


def test_a_short_burst_of_outliers_is_refused_without_a_reset():
    e, _, _, _, est = run(*track(), gps_outlier_at=(500, 510, 520, 530, 540))  # 5 fixes in a row
    assert est.counts.gps_rejected == 5 and est.counts.gps_resets == 0
    assert e.max() < 0.5
    with pytest.raises(ValueError, match="gps_reset_after"):
        PoseEstimator(EstimatorParams(gps_reset_after=0))


def test_a_long_burst_of_scattered_outliers_is_refused_without_a_reset():
    rng = np.random.default_rng(7)
    angles = {k: rng.uniform(0, 2 * math.pi) for k in range(500, 600, 10)}  # 10 fixes, 2 s

    def scattered(k):
        return 3.0 * math.cos(angles[k]), 3.0 * math.sin(angles[k])

    e, _, _, _, est = run(*track(), gps_outlier_at=tuple(angles), outlier=scattered)
    assert est.counts.gps_rejected == 10 and est.counts.gps_resets == 0
    assert e.max() < 0.5


def test_a_wrong_reset_on_a_steady_offset_is_undone_when_the_good_fixes_are_back():
    burst = tuple(range(500, 580, 10))  # 8 fixes (1.6 s) all 8 m east: the filter gives in
    e, _, _, _, est = run(*track(), gps_outlier_at=burst)
    assert est.counts.gps_resets == 2  # onto the offset, and back
    after = round(1.4 / DT)  # gps_reset_after + 1 good fixes (1.2 s) and one more
    assert e[580 + after :].max() < 0.3 and e.max() < 8.5


def test_heading_residual_wraps_around_pi():
    est = PoseEstimator()
    est.reset(0.0, 0.0, math.pi - 0.01, heading_sigma=0.1)
    assert est.update_compass(-math.pi + 0.01)  # 0.02 rad away, not 2 pi
    assert abs(wrap(est.x[2] - math.pi)) < 0.02


@pytest.mark.parametrize("angle", [0.0, 3.0, -3.0, 7.0, -7.0, math.pi, -math.pi])
def test_wrap(angle):
    w = wrap(angle)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(angle), abs_tol=1e-12)
