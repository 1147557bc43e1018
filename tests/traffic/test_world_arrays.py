"""SumoWorld._arrays: the state arrays of a fleet whose every vehicle SUMO has (read a whole column at
a time) hold the values the row-by-row reading of a fleet with absent vehicles holds for them."""

import numpy as np

from cpm_traffic.traffic import provider as p
from cpm_traffic.traffic.world import SumoWorld

FIELDS = ("x", "y", "angle", "speed", "lane_pos", "lateral", "lateral_speed")


def _results(ids, rng):
    return {v: {p.POSITION: (float(rng.normal()), float(rng.normal())), p.ANGLE: float(rng.uniform(0, 360)),
                p.SPEED: float(rng.uniform(0, 1)), p.LANE_ID: f"lane_{v}", p.LANE_POSITION: float(rng.uniform(0, 3)),
                p.LANE_POSITION_LAT: float(rng.normal(0, 0.01)), p.SPEED_LAT: float(rng.normal(0, 0.01)),
                p.ROAD_ID: f"edge_{v}"} for v in ids}


def test_every_vehicle_present_reads_the_same_values_as_row_by_row():
    ids = [f"c{i}" for i in range(37)]
    results = _results(ids, np.random.default_rng(2))
    whole = SumoWorld._arrays(ids, results)
    rows = SumoWorld._arrays(ids + ["gone"], results)  # one absent: read row by row
    assert rows.present.tolist() == [True] * 37 + [False] and whole.present.all()
    for f in FIELDS:
        a, b = getattr(whole, f), getattr(rows, f)
        assert a.dtype == np.float64 and a.flags.c_contiguous and a.shape == (37,)
        assert a.tobytes() == b[:37].tobytes(), f
        assert np.isnan(b[37])
    assert whole.lane == rows.lane[:37] and whole.edge == rows.edge[:37] and rows.lane[37] == ""
    for k, v in enumerate(ids):
        assert (whole.x[k], whole.y[k]) == results[v][p.POSITION] and whole.lane[k] == results[v][p.LANE_ID]


def test_no_vehicles():
    a = SumoWorld._arrays([], {})
    assert all(getattr(a, f).shape == (0,) for f in FIELDS) and a.lane == [] and a.present.shape == (0,)
