"""The SIL check that the controller's ECEM ledger tells the plant's path (econav/sil/checks.py):
neither inflated nor lost."""

from __future__ import annotations

import pytest

from econav.sil.checks import BLIND_LEDGER_S, LEDGER_LOW_FRACTION, LEDGER_LOW_SLACK, _truthful_ledger


def summary(est_u, true_u=10.0, est_m=14.7, true_m=14.6, faults=None, sim_time_s=23.3):
    return {"energy_true_u": true_u, "energy_estimated_u": est_u, "path_length_m": true_m,
            "path_length_estimated_m": est_m, "faults": faults or {}, "sim_time_s": sim_time_s}  # fmt: skip


@pytest.mark.parametrize("est_u", [9.25, 10.17, 11.6])  # the nominal drive read 9.25 of 10.17 u
def test_a_ledger_near_the_plant_passes(est_u):
    assert _truthful_ledger(summary(est_u, 10.17))[1]


def test_an_inflated_ledger_fails():
    assert not _truthful_ledger(summary(22.5))[1]
    assert not _truthful_ledger(summary(10.0, est_m=23.0))[1]


def test_a_ledger_that_lost_its_climbs_fails_naming_both_figures():
    low = LEDGER_LOW_FRACTION * 10.0 - LEDGER_LOW_SLACK[0]
    name, ok, detail = _truthful_ledger(summary(low - 0.1))
    assert name == "truthful_ledger" and not ok and "10.00 u" in detail
    assert _truthful_ledger(summary(low + 0.1))[1]
    assert not _truthful_ledger(summary(0.0))[1]


def test_a_ledger_that_lost_its_distance_fails():
    low = LEDGER_LOW_FRACTION * 14.6 - LEDGER_LOW_SLACK[1]
    assert not _truthful_ledger(summary(10.0, est_m=low - 0.05))[1]
    assert _truthful_ledger(summary(10.0, est_m=low + 0.05))[1]


def test_a_short_drive_may_lack_the_slack():
    assert _truthful_ledger(summary(0.0, true_u=0.5, est_m=0.0, true_m=0.4))[1]


def test_under_a_gps_outage_a_low_ecem_is_reported_not_judged():
    gap = {"gps_outage": [5.0, 15.0]}
    _, ok, detail = _truthful_ledger(summary(2.9, 10.31, faults=gap))
    assert ok and "not judged: a 10.0 s GPS outage" in detail
    # the outage hides climbs, not distance, nor does it excuse an inflated figure
    assert not _truthful_ledger(summary(2.9, 10.31, est_m=3.0, faults=gap))[1]
    assert not _truthful_ledger(summary(25.0, 10.31, faults=gap))[1]
    # another fault excuses nothing
    assert not _truthful_ledger(summary(2.9, 10.31, faults={"drop": 0.3}))[1]


@pytest.mark.parametrize(
    "gap, sim_time_s", [((5.0, 5.5), 23.3), ((500.0, 501.0), 23.3), ((22.8, 30.0), 23.3), ((-5.0, 0.5), 23.3)]
)
def test_an_outage_that_covers_less_than_a_second_of_the_drive_excuses_nothing(gap, sim_time_s):
    assert not _truthful_ledger(summary(2.9, 10.31, faults={"gps_outage": list(gap)}, sim_time_s=sim_time_s))[
        1
    ]
    assert BLIND_LEDGER_S == 1.0
    assert _truthful_ledger(summary(2.9, 10.31, faults={"gps_outage": [22.0, 30.0]}))[1]  # 1.3 s of it


def test_without_a_controller_summary_nothing_is_judged():
    assert _truthful_ledger({"energy_true_u": 5.0, "path_length_m": 3.0})[1]
