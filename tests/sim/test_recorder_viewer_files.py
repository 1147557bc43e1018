"""The recorder's files for the replay viewer: background.csv, traffic_lights.csv, network.json."""

import json

import numpy as np
from hypothesis import given, strategies as st

from cpm_traffic.sim.recorder import Recorder, read_csv

finite = st.floats(-100, 100, allow_nan=False)


@given(st.lists(st.tuples(finite, finite, finite, st.booleans()), min_size=1, max_size=20))
def test_background_rows_round_trip_and_absent_vehicles_are_skipped(tmp_path_factory, rows):
    out = tmp_path_factory.mktemp("rec")
    x = np.array([r[0] if r[3] else np.nan for r in rows])
    y = np.array([r[1] for r in rows])
    yaw = np.array([r[2] for r in rows])
    with Recorder(out) as rec:
        rec.record_background(1_000_000_000, x, y, yaw)
        rec.record_background(1_100_000_000, x, y, yaw)
    b = read_csv(out / "background.csv")
    present = np.flatnonzero(np.isfinite(x))
    assert b["vehicle_id"].tolist() == present.tolist() * 2
    assert b["t_ns"].tolist() == [1_000_000_000] * present.size + [1_100_000_000] * present.size
    for k, col in (("x", x), ("y", y), ("yaw", yaw)):
        np.testing.assert_allclose(b[k], np.tile(col[present], 2), atol=5e-7)


def test_traffic_lights_are_written_when_they_change_and_viewer_files_only_when_used(tmp_path):
    with Recorder(tmp_path / "plain") as rec:
        rec.record_states(20_000_000, [0], [0.0], [0.0], [0.0], [0.0], [4])
    assert not (tmp_path / "plain" / "background.csv").exists()
    assert not (tmp_path / "plain" / "traffic_lights.csv").exists()
    with Recorder(tmp_path / "tls") as rec:
        rec.write_network({"lanes": [{"id": "e_0", "w": 0.15, "shape": [[0, 0], [1, 0]]}], "junctions": [],
                           "traffic_lights": [{"id": "J", "links": [[1.0, 0.0]]}]})
        for t, s in ((0, "G"), (100, "G"), (200, "y"), (300, "y"), (400, "r")):
            rec.record_traffic_lights(t, {"J": s, "K": "rr"})
    tl = read_csv(tmp_path / "tls" / "traffic_lights.csv")
    assert list(zip(tl["t_ns"].tolist(), tl["tls"].tolist(), tl["state"].tolist())) == [
        (0, "J", "G"), (0, "K", "rr"), (200, "J", "y"), (400, "J", "r")]
    assert json.loads((tmp_path / "tls" / "network.json").read_text())["traffic_lights"][0]["id"] == "J"
