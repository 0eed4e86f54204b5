"""The ECEM ledger of the estimated path (controller.altitude) on synthetic tracks with seeded
GPS altitude noise: close on bumps and climbs, not high on level ground, nothing at rest."""

import math

import numpy as np
import pytest

from econav.controller.altitude import (
    AltitudeLedger,
    AltitudeParams,
    AltitudeSmoother,
    ClimbLedger,
    SmoothedPoint,
)
from econav.controller.energy import path_energy, segment_energy

GPS_Z_SIGMA = 0.03  # [m] firmware_sim.sensors.SensorNoise.gps_z
SPEED = 0.5  # [m/s]
FIX_STEP = SPEED / 5  # [m] between 5 Hz fixes
SEEDS = range(8)


def drive(profile, length=20.0, seed=0, sigma=GPS_Z_SIGMA):
    """(ledger after a drive over ``profile(s)`` with noisy fixes, true ECEM of the profile)."""
    rng = np.random.default_rng(seed)
    s = np.arange(0.0, length, FIX_STEP)
    z = profile(s) + rng.normal(0.0, sigma, s.size)
    ledger = AltitudeLedger()
    for si, zi in zip(s, z, strict=True):
        ledger.add_fix(float(si), float(zi))
    fine = np.linspace(0.0, s[-1], 20001)
    true = path_energy(np.stack([fine, np.zeros_like(fine), profile(fine)], axis=1))
    return ledger, true


def level(s):
    return 0.0 * s


def desert(s):
    """Dunes of 10 m wavelength with 1.5 m ripples, as the desert world's terrain."""
    return 0.15 * np.sin(2 * np.pi * s / 10.0) + 0.01 * np.sin(2 * np.pi * s / 1.5)


def bumps(s):
    """1.2 m bumps, 0.1 m from trough to crest."""
    return 0.05 * np.sin(2 * np.pi * s / 1.2)


def test_level_drive_does_not_read_as_climbing():
    # the plant's own level drive costs 0.124 u/m (chassis micro-descents at 0.25 u/m); raw fixes
    # over 0.2 m steps read 1.6 u/m, the ledger before this one 0.22 u/m on these tracks
    rates = [drive(level, seed=seed)[0].energy / 20.0 for seed in SEEDS]
    assert max(rates) < 0.3
    assert np.mean(rates) < 0.25


def test_desert_like_track_reads_close():
    ratios = [drive(desert, seed=seed)[0].energy / drive(desert, seed=seed)[1] for seed in SEEDS]
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.1)  # the ledger before read 0.64
    assert all(0.85 < r < 1.15 for r in ratios)


def test_short_bumps_are_mostly_counted():
    ratios = [drive(bumps, seed=seed)[0].energy / drive(bumps, seed=seed)[1] for seed in SEEDS]
    assert 0.65 < np.mean(ratios) < 1.0  # the ledger before read 0.09: 1 m steps skip the bumps


def test_a_steady_climb_is_charged_in_full():
    ledger, true = drive(lambda s: 0.1 * s, length=10.0)
    assert ledger.energy == pytest.approx(true, rel=0.05)
    assert ledger.path_length == pytest.approx(10.0 * math.hypot(1.0, 0.1), rel=0.03)


def test_the_energy_includes_the_fixes_still_waiting_for_the_lag():
    # noise-free: once the climb is clear of the band, each reported energy is the climb so
    # far, not the climb ``lag`` fixes ago (0.05 m, 1.6 u, less)
    ledger = AltitudeLedger()
    band = AltitudeParams().climb_band
    for i in range(30):
        s = i * FIX_STEP
        ledger.add_fix(s, 0.1 * s)
        if 0.1 * s > band + 0.01:
            assert ledger.energy == pytest.approx(segment_energy([0, 0, 0], [s, 0, 0.1 * s]), abs=0.1)


def test_standing_still_costs_nothing():
    rng = np.random.default_rng(1)
    ledger = AltitudeLedger()
    for z in rng.normal(0.5, GPS_Z_SIGMA, 300):  # a minute of fixes at one place
        ledger.add_fix(3.0, float(z))
    assert ledger.energy < 0.05
    assert ledger.path_length < 0.1  # the smoothed altitude settling


def test_a_gps_gap_charges_the_net_climb():
    ledger = AltitudeLedger()
    for i in range(20):
        ledger.add_fix(i * FIX_STEP, 0.0)
    for i in range(20):  # 5 m later and 0.5 m higher
        ledger.add_fix(19 * FIX_STEP + 5.0 + i * FIX_STEP, 0.5)
    expected = segment_energy([0.0, 0.0, 0.0], [5.0, 0.0, 0.5])
    assert ledger.energy == pytest.approx(expected, rel=0.1)


def test_an_altitude_outlier_is_gated_out():
    ledger = AltitudeLedger()
    for i in range(40):
        ledger.add_fix(i * FIX_STEP, 1.0 if i == 20 else 0.0)
    assert ledger.rejected == 1
    assert ledger.energy == pytest.approx(0.0, abs=1e-9)


def test_the_climb_counter_ignores_wiggles_inside_the_band():
    counter = ClimbLedger(climb_band=0.06)
    for i, z in enumerate([0.0, 0.04, 0.0, 0.05, 0.0, 0.1, 0.08, 0.12]):
        counter.add(SmoothedPoint(0.5 * i, z))
    # the rises to 0.04 and 0.05 are not climbs; 0.0 -> 0.1 is (all of it, over its 0.5 m), and
    # 0.08 -> 0.12 a new high of that climb; the descents are charged as they come
    climbs = segment_energy([0, 0, 0.0], [0.5, 0, 0.1]) + segment_energy([0, 0, 0.1], [1.0, 0, 0.12])
    descents = sum(segment_energy([0, 0, a], [0.5, 0, b]) for a, b in ((0.04, 0), (0.05, 0), (0.1, 0.08)))
    assert counter.energy == pytest.approx(climbs + descents)


def test_the_smoother_takes_out_most_of_the_noise():
    rng = np.random.default_rng(2)
    smoother = AltitudeSmoother()
    s = np.arange(0.0, 20.0, FIX_STEP)
    truth = desert(s)
    errors = []
    for i, (si, zi) in enumerate(zip(s, truth + rng.normal(0.0, GPS_Z_SIGMA, s.size), strict=True)):
        smoother.add(float(si), float(zi))
        if smoother.full:
            errors.append(smoother.smoothed()[0].z - truth[i - AltitudeParams().lag])
    assert float(np.std(errors)) < 0.6 * GPS_Z_SIGMA


def test_negative_lag_is_refused():
    with pytest.raises(ValueError, match="lag"):
        AltitudeSmoother(AltitudeParams(lag=-1))


def test_a_bad_first_fix_does_not_set_the_altitude_later_fixes_are_judged_against():
    from econav.controller.altitude import AltitudeLedger

    ledger = AltitudeLedger()
    ledger.add_fix(0.0, -500.0)  # forged, or a glitch, before any genuine fix
    for i in range(60):  # then 12 m of level ground at 0.3 m altitude
        ledger.add_fix(0.2 * (i + 1), 0.3)
    clean = AltitudeLedger()
    for i in range(61):
        clean.add_fix(0.2 * i, 0.3)
    assert ledger.rejected == 0  # the genuine fixes are used, not judged against the bad one
    assert abs(ledger.energy - clean.energy) < 0.5 and abs(ledger.path_length - clean.path_length) < 0.5
