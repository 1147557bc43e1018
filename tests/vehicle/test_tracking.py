"""Tracking floor of the trajectory controller, with positioning noise on, after 2 s of settling."""

import pytest

from cpm_traffic.vehicle.tracking import track_reference


@pytest.mark.parametrize("seed", [0, 1])
def test_circle_1m_radius_at_1mps(seed):
    res = track_reference("circle", duration_s=20.0, seed=seed)
    assert res["tracking_error_mean_m"] < 0.02
    assert res["tracking_error_max_m"] < 0.05
    assert res["speed_error_mean_mps"] < 0.05
    assert not res["deactivations"] and res["final_mode"] == [4]


def test_figure_eight_at_0_8mps():
    res = track_reference("figure_eight", duration_s=30.0, seed=2)
    assert res["tracking_error_mean_m"] < 0.02
    assert res["tracking_error_max_m"] < 0.05
    assert res["speed_error_mean_mps"] < 0.05
    assert not res["deactivations"]


def test_many_cars_track_as_well_as_one():
    """The fleet arrays give every row the same control quality (no cross-talk between rows)."""
    res = track_reference("circle", duration_s=10.0, seed=3, cars=12)
    assert res["tracking_error_mean_m"] < 0.02 and res["tracking_error_max_m"] < 0.05
    assert not res["deactivations"]


def test_same_seed_same_result_other_seed_other_noise():
    a = track_reference("circle", duration_s=5.0, seed=7)
    b = track_reference("circle", duration_s=5.0, seed=7)
    c = track_reference("circle", duration_s=5.0, seed=8)
    assert a == b
    assert a["tracking_error_mean_m"] != c["tracking_error_mean_m"]
