"""The controller's Kalman steps give filterpy's numbers bit for bit (filterpy is a dev dependency:
the controller stopped importing it, whose import pulls in scipy.stats)."""

import subprocess
import sys

import numpy as np
import pytest

from econav.controller import kalman
from econav.controller.altitude import AltitudeSmoother
from econav.controller.angles import wrap
from econav.controller.estimator import PoseEstimator


def filterpy_kalman():
    """filterpy's kalman module (the [dev] extra), or the test is skipped."""
    return pytest.importorskip("filterpy.kalman")


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


@pytest.mark.parametrize("seed", range(20))
def test_predict_update_and_rts_equal_filterpys(seed):
    rng = np.random.default_rng(seed)
    n, m, steps = int(rng.integers(1, 6)), int(rng.integers(1, 4)), 12
    kf = filterpy_kalman().KalmanFilter(dim_x=n, dim_z=m)
    kf.x, kf.P = rng.normal(size=n), _spd(rng, n)
    kf.H, kf.R = rng.normal(size=(m, n)), _spd(rng, m)
    g = kalman.Gaussian(kf.x.copy(), kf.P.copy())
    xs, ps, fs, qs = [g.x], [g.P], [np.eye(n)], [np.zeros((n, n))]
    for _ in range(steps):
        f, q, z = np.eye(n) + 0.1 * rng.normal(size=(n, n)), 0.1 * _spd(rng, n), rng.normal(size=m)
        kf.predict(F=f, Q=q)
        g = kalman.predict(g, f, q)
        np.testing.assert_array_equal(g.x, kf.x)
        np.testing.assert_array_equal(g.P, kf.P)
        kf.update(z)
        g = kalman.update(g, z, kf.H, kf.R)
        np.testing.assert_array_equal(g.x, kf.x)
        np.testing.assert_array_equal(g.P, kf.P)
        xs.append(g.x), ps.append(g.P), fs.append(f), qs.append(q)
    args = np.array(xs), np.array(ps), np.array(fs), np.array(qs)
    np.testing.assert_array_equal(kalman.rts_smooth(*args), kf.rts_smoother(*args)[0])


def test_rts_refuses_arrays_of_different_lengths():
    with pytest.raises(ValueError, match="3 means, 2 covariances"):
        kalman.rts_smooth(np.zeros((3, 2)), np.zeros((2, 2, 2)), np.zeros((3, 2, 2)), np.zeros((3, 2, 2)))


def test_the_altitude_smoother_equals_filterpys_filter_and_smoother():
    """AltitudeSmoother's window and smoothed profile against filterpy's KalmanFilter driven the
    same way (its gate included): the same numbers."""
    rng = np.random.default_rng(7)
    sm = AltitudeSmoother()
    p = sm.params
    s_all = np.cumsum(rng.uniform(0.0, 0.3, size=60))
    z_all = 0.1 * s_all + rng.normal(0.0, p.gps_z_sigma, size=60)
    z_all[30] += 2.0  # a fix the gate refuses
    kf = filterpy_kalman().KalmanFilter(dim_x=2, dim_z=1)
    kf.H, kf.R = np.array([[1.0, 0.0]]), np.array([[p.gps_z_sigma**2]])
    window: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    for i, (s, z) in enumerate(zip(s_all, z_all, strict=True)):
        sm.add(float(s), float(z))
        if i == 0:
            continue  # the smoother starts on the first two fixes that agree
        if i == 1:
            kf.x, kf.P = np.array([z_all[0], 0.0]), np.diag([p.gps_z_sigma**2, p.initial_grade_sigma**2])
            window.append((kf.x.copy(), kf.P.copy(), np.eye(2), np.zeros((2, 2))))
        ds = float(s - s_all[i - 1])
        f = np.array([[1.0, ds], [0.0, 1.0]])
        q = p.grade_psd * np.array([[ds**3 / 3, ds**2 / 2], [ds**2 / 2, ds]])
        kf.predict(F=f, Q=q)
        if (z - kf.x[0]) ** 2 / (kf.P[0, 0] + kf.R[0, 0]) <= 10.828:
            kf.update(np.array([z]))
        window = [*window, (kf.x.copy(), kf.P.copy(), f, q)][-(p.lag + 1) :]
    assert sm.rejected == 1
    xs = kf.rts_smoother(*(np.array([w[j] for w in window]) for j in range(4)))[0]
    assert [pt.z for pt in sm.smoothed()] == [float(x[0]) for x in xs]


def test_the_ekf_update_equals_filterpys_extended_kalman_filter():
    """PoseEstimator's GPS and odometry updates against filterpy's ExtendedKalmanFilter.update
    with the same prior, H and R: the same state and covariance."""
    fk = filterpy_kalman()
    rng = np.random.default_rng(3)
    est = PoseEstimator()
    est.reset(1.0, -2.0, 0.3)
    for k in range(40):
        est.predict(0.02)
        ekf = fk.ExtendedKalmanFilter(dim_x=5, dim_z=2)
        ekf.x, ekf.P = est.x.copy(), est.P.copy()
        if k % 2:
            z = est.x[:2] + rng.normal(0.0, 0.05, size=2)
            h, r = np.eye(5)[:2], np.eye(2) * est.params.gps_sigma**2
            assert est.update_gps(float(z[0]), float(z[1]))
        else:
            w = rng.normal(2.0, 0.1, size=4)
            pr = est.params
            z = np.array(
                [pr.wheel_radius * (float(np.add.reduce(w)) / 4),
                 pr.wheel_radius * ((w[1] + w[3]) - (w[0] + w[2])) / 2 / pr.track / pr.skid_factor]
            )  # fmt: skip
            h, r = np.eye(5)[3:], np.diag([pr.odometry_sigma**2, pr.yaw_odometry_sigma**2])
            assert est.update_odometry(w)
        ekf.update(z, HJacobian=lambda x, h=h: h, Hx=lambda x, h=h: h @ x, R=r)
        ekf.x[2] = wrap(float(ekf.x[2]))
        np.testing.assert_array_equal(est.P, ekf.P)
        np.testing.assert_array_equal(est.x, ekf.x)


def test_the_controller_imports_no_scipy_stats():
    """scipy.stats (which filterpy imports; 57 s to import in the SocketCAN VM): the controller
    and its command do not import it."""
    code = "import sys, econav.controller.runner, econav.commands.run; print('scipy.stats' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
