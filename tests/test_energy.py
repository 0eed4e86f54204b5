import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from econav.controller.energy import (
    ETA_DS,
    ETA_US,
    EcemParams,
    path_energy,
    segment_energies,
    segment_energy,
)
from econav.errors import SteepDescentError


def test_level_ground_costs_nothing():
    assert segment_energy((0, 0, 0), (3, 4, 0)) == 0.0


def test_uphill_45_degrees_costs_eta_us_per_metre():
    # beta = 45 deg -> E_us = eta_us; D = sqrt(2)
    assert segment_energy((0, 0, 0), (1, 0, 1)) == pytest.approx(math.sqrt(2) * ETA_US)


def test_uphill_rate_scales_with_slope():
    beta = math.atan2(0.2, 1.0)
    d = math.hypot(1.0, 0.2)
    assert segment_energy((0, 0, 0), (1, 0, 0.2)) == pytest.approx(d * beta / (math.pi / 4) * ETA_US)


def test_downhill_30_degrees():
    dz = -math.tan(math.radians(30))
    d = math.hypot(1.0, dz)
    expected = d * (1 - (math.pi / 6) / (math.pi / 4)) * ETA_DS
    assert segment_energy((0, 0, 0), (1, 0, dz)) == pytest.approx(expected)


def test_gentle_descent_costs_almost_eta_ds_and_level_zero():
    # the literal model is discontinuous at beta = 0
    assert segment_energy((0, 0, 0), (1, 0, -1e-9)) == pytest.approx(ETA_DS)
    assert segment_energy((0, 0, 0), (1, 0, 0.0)) == 0.0


def test_steep_descent_is_clamped_by_default():
    seg = segment_energies([(0, 0, 0), (1, 0, -2.0)])  # 63 deg down
    assert seg.energy[0] == 0.0


def test_steep_descent_can_be_refused():
    with pytest.raises(SteepDescentError, match=r"63\.4 deg"):
        segment_energies([(0, 0, 0), (1, 0, 0), (2, 0, -2.0)], EcemParams(steep_descent="error"))
    # exactly 45 deg down is allowed and costs 0
    assert segment_energy((0, 0, 0), (1, 0, -1.0), EcemParams(steep_descent="error")) == pytest.approx(0.0)


def test_vertical_and_zero_length_segments():
    seg = segment_energies([(0, 0, 0), (0, 0, 1), (0, 0, 1)])
    assert seg.slope[0] == pytest.approx(math.pi / 2)
    assert seg.energy[0] == pytest.approx(1.0 * 2 * ETA_US)  # |beta|/(pi/4) = 2
    assert seg.energy[1] == 0.0


def test_rolling_resistance_variant_adds_base_per_metre():
    pts = [(0, 0, 0), (3, 4, 0), (3, 4, 1)]
    base = segment_energies(pts).total_energy
    variant = segment_energies(pts, EcemParams(base_per_m=2.0))
    assert variant.total_energy == pytest.approx(base + 2.0 * variant.total_length)


def test_vectorised_equals_segment_by_segment():
    rng = np.random.default_rng(3)
    pts = np.cumsum(rng.normal(0, 0.3, (50, 3)), axis=0)
    seg = segment_energies(pts)
    one_by_one = [segment_energy(pts[i], pts[i + 1]) for i in range(49)]
    np.testing.assert_allclose(seg.energy, one_by_one)
    assert path_energy(pts) == pytest.approx(sum(one_by_one))


@pytest.mark.parametrize(
    "pts, match",
    [
        (np.zeros((3, 2)), "shape"),
        (np.array([[0, 0, 0], [1, np.nan, 0]]), "finite"),
    ],
)
def test_bad_points_are_refused(pts, match):
    with pytest.raises(ValueError, match=match):
        segment_energies(pts)


finite = st.floats(-50, 50, allow_nan=False)
paths = st.lists(st.tuples(finite, finite, finite), min_size=2, max_size=30)


@settings(max_examples=200, deadline=None)
@given(paths)
def test_energy_is_never_negative(pts):
    assert np.all(segment_energies(pts).energy >= 0.0)


@settings(max_examples=200, deadline=None)
@given(paths, st.integers(1, 28))
def test_path_energy_is_additive(pts, k):
    k = min(k, len(pts) - 1)
    assert path_energy(pts[: k + 1]) + path_energy(pts[k:]) == pytest.approx(path_energy(pts), abs=1e-9)
