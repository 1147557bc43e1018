import json

import numpy as np
import pytest

from cpm_traffic.sim.recorder import Recorder, read_csv
from cpm_traffic.sim.report import plot, reference_positions, report, summarize

MS = 1_000_000
TRAJ, STOP = 4, 0


def hermite_pos(p0, v0, p1, v1, dt, tau):
    """Reference section 4, written out independently of the package."""
    h00, h10 = 2 * tau**3 - 3 * tau**2 + 1, tau**3 - 2 * tau**2 + tau
    h01, h11 = -2 * tau**3 + 3 * tau**2, tau**3 - tau**2
    return h00 * p0 + h10 * v0 * dt + h01 * p1 + h11 * v1 * dt


def circle(t_s, r=0.8, w=1.0):
    return (np.array([r * np.cos(w * t_s), r * np.sin(w * t_s)]),
            np.array([-r * w * np.sin(w * t_s), r * w * np.cos(w * t_s)]))


def make_run(out, collide=True):
    """3 cars, 4 s at 50 Hz, trajectories sent every 200 ms, 1.2 s ahead, 200 ms spacing.

    Car 0 drives y = 0 at 0.5 m/s, its reference is y = 0.03 (error 0.03); car 1
    drives x = 2 upward, reference x = 2.05 (error 0.05); car 2 sits 0.02 m outward
    (in y) of its circle reference evaluated with the Hermite formula (error 0.02).
    With ``collide``, car 0 is placed on top of car 1 for ticks 100-104.
    """
    ticks = np.arange(0, 201)
    with Recorder(out) as rec:
        rec.write_metadata({"scenario": "synthetic", "wall_time_s": 2.0})
        for k in ticks:
            t = int(k * 20 * MS)
            if k % 10 == 0:  # send: newest past point + future points every 200 ms
                first = (t // (200 * MS)) * 200 * MS
                tp = first + np.arange(7) * 200 * MS
                ts = tp / 1e9
                pv0 = np.column_stack((0.5 * ts, np.full(7, 0.03), np.full(7, 0.5), np.zeros(7)))
                pv1 = np.column_stack((np.full(7, 2.05), 0.4 * ts - 1, np.zeros(7), np.full(7, 0.4)))
                p, v = circle(ts)
                pv2 = np.column_stack((p[0] + 3, p[1], v[0], v[1]))
                rec.record_commands(t, np.repeat([0, 1, 2], 7), np.tile(tp, 3), np.vstack((pv0, pv1, pv2)))
            ts = t / 1e9
            seg = np.floor(ts / 0.2) * 0.2
            (pa, va), (pb, vb) = circle(seg), circle(seg + 0.2)
            c = hermite_pos(pa, va, pb, vb, 0.2, (ts - seg) / 0.2)
            x = np.array([0.5 * ts, 2.0, c[0] + 3])
            y = np.array([0.0, 0.4 * ts - 1, c[1] + 0.02])
            yaw = np.array([0.0, np.pi / 2, 0.0])
            if collide and 100 <= k <= 104:
                x[0], y[0] = 2.0, 0.4 * ts - 1 + 0.05
            if collide and k == 100:
                rec.record_event(t, 0, "collision", 0.0, "other=1")
            mode = np.full(3, TRAJ) if k > 0 else np.full(3, STOP)
            rec.record_states(t, [0, 1, 2], x, y, yaw, [0.5, 0.4, 0.8], mode)
        rec.record_event(4 * 10**9, 2, "deactivation", 0.0, "position fix too old")
        rec.record_event(4 * 10**9, 1, "limit_violation", 3.7, "speed")
    return out


def test_tracking_error_matches_known_offsets(tmp_path):
    make_run(tmp_path, collide=False)
    s = read_csv(tmp_path / "states.csv")
    c = read_csv(tmp_path / "commands.csv")
    rows = np.flatnonzero(s["mode"] == "trajectory")
    ref, ok = reference_positions(c, s["vehicle_id"][rows], s["t_ns"][rows])
    assert ok.all()
    err = np.hypot(s["x"][rows] - ref[:, 0], s["y"][rows] - ref[:, 1])
    want = np.array([0.03, 0.05, 0.02])[s["vehicle_id"][rows]]
    assert np.allclose(err, want, atol=2e-6)  # 6-decimal CSV rounding
    summ = summarize(tmp_path)
    assert summ["tracking_error"]["max_m"] == pytest.approx(0.05, abs=2e-6)
    assert summ["tracking_error"]["mean_m"] == pytest.approx(0.10 / 3, abs=2e-6)
    assert summ["tracking_error"]["rows_without_reference"] == 0
    assert summ["distance_m"]["0"] == pytest.approx(2.0, abs=1e-5)
    assert summ["distance_m"]["1"] == pytest.approx(1.6, abs=1e-5)
    assert summ["speed_max_mps"] == 0.8
    assert summ["trajectory"] == {"messages": 63, "points": 441, "spacing_min_ms": 200.0,
                                  "spacing_max_ms": 200.0, "lead_min_ms": 1200.0}
    assert summ["sim_duration_s"] == 4.0 and summ["real_time_factor"] == 2.0
    assert summ["collisions"]["events"] == summ["collisions"]["recomputed"] == 0
    assert json.loads((tmp_path / "summary.json").read_text()) == summ


def test_merge_semantics_overwrite_and_gaps():
    # Message A (sent 0 s): points 0, 1, 2 s on y = 0. Message B (sent 1.5 s)
    # overwrites the 2 s point with y = 1 and adds 3 s.
    S = 10**9
    cmd = {
        "send_time_ns": np.array([0, 0, 0, 1.5 * S, 1.5 * S], np.int64),
        "vehicle_id": np.zeros(5, np.int64),
        "t_ns": np.array([0, 1, 2, 2, 3], np.int64) * S,
        "px": np.array([0.0, 1, 2, 2, 3]), "py": np.array([0.0, 0, 0, 1, 1]),
        "vx": np.ones(5), "vy": np.zeros(5),
    }
    q = np.array([-0.5, 0.5, 1.5, 1.5, 2.5, 2.5, 3.0]) * S
    sent_vid = np.zeros(q.size, np.int64)
    ref, ok = reference_positions(cmd, sent_vid, q.astype(np.int64))
    # -0.5 s: before the first point; 1.5 s (first query): segment 1->2 s of A
    # unless B was already sent (it was: send 1.5 s <= 1.5 s) -> B's y=1 end point.
    assert ok.tolist() == [False, True, True, True, True, True, False]
    assert ref[1].tolist() == [0.5, 0.0]
    mid = hermite_pos(np.array([1.0, 0]), np.array([1.0, 0]), np.array([2.0, 1]), np.array([1.0, 0]), 1.0, 0.5)
    assert np.allclose(ref[2], mid)
    ref_a, _ = reference_positions(cmd, np.zeros(1, np.int64), np.array([int(1.49 * S)]))
    want_a = hermite_pos(np.array([1.0, 0]), np.array([1.0, 0]), np.array([2.0, 0]), np.array([1.0, 0]), 1.0, 0.49)
    assert np.allclose(ref_a[0], want_a)  # B not yet sent: A's version of the 2 s point
    assert np.allclose(ref[4], [2.5, 1.0])


@pytest.mark.parametrize("chunk_rows", [200_000, 7])  # 7: ticks spread over many k-d trees
def test_collision_detected_both_ways(tmp_path, monkeypatch, chunk_rows):
    import cpm_traffic.sim.report

    monkeypatch.setattr(cpm_traffic.sim.report, "_CHUNK_ROWS", chunk_rows)
    summ = summarize(make_run(tmp_path, collide=True))
    col = summ["collisions"]
    assert col == {"events": 1, "recomputed": 1, "recomputed_pair_ticks": 5, "recomputed_pairs": 1}
    assert summ["deactivations"] == {"position fix too old": 1}
    assert summ["limit_violations"] == {"speed": 1}
    assert summ["min_distance_m"]["0"] == pytest.approx(0.05, abs=1e-5)


def test_report_writes_valid_pngs(tmp_path):
    make_run(tmp_path)
    lanes = [np.array([[0.0, 0.0], [2.0, 0.0]]), np.array([[2.0, -1.0], [2.0, 1.0]])]
    summ = report(tmp_path)
    assert (tmp_path / "summary.json").exists() and summ["vehicles"] == 3
    for p in plot(tmp_path, lanes=lanes):
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    assert {p.name for p in tmp_path.glob("*.png")} == {"paths.png", "tracking_error.png", "speed.png"}


def test_report_is_deterministic(tmp_path):
    a, b = make_run(tmp_path / "a"), make_run(tmp_path / "b")
    summarize(a), summarize(b)
    for name in ("states.csv", "commands.csv", "events.csv", "summary.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes()


def test_report_reads_net_file_lanes(tmp_path):
    nets = sorted((__import__("pathlib").Path(__file__).parents[2] / "cpm_traffic" / "network" / "data").rglob("*.net.xml"))
    if not nets:
        pytest.skip("no SUMO net committed yet")
    make_run(tmp_path)
    report(tmp_path, net_file=nets[0])
    assert (tmp_path / "paths.png").stat().st_size > 1000


def test_reference_matches_brute_force_merge():
    """Random messages with overlapping, repeated, out-of-order points vs a literal merge."""
    rng = np.random.default_rng(11)
    rows = []
    for v in range(2):
        for m in range(40):
            send = int(rng.integers(0, 50)) * 10
            tp = rng.integers(0, 60, size=rng.integers(1, 6)) * 10  # repeats within a message too
            for t in tp:
                rows.append((send, v, int(t), *rng.normal(0, 1, 4)))
    a = np.array(rows, dtype=object)
    cmd = {k: np.array(a[:, i].tolist(), dtype=np.int64 if i < 3 else float)
           for i, k in enumerate(("send_time_ns", "vehicle_id", "t_ns", "px", "py", "vx", "vy"))}
    qv = np.repeat([0, 1], 80)
    qt = np.tile(np.arange(80) * 7 + 3, 2)
    ref, ok = reference_positions(cmd, qv, qt)
    order = sorted(range(len(rows)), key=lambda r: (rows[r][0], r))  # arrival order, later row wins
    for q in range(qv.size):
        pts = {}
        for r in order:
            send, v, t, *pv = rows[r]
            if v == qv[q] and send <= qt[q]:
                pts[t] = pv
        before = [t for t in pts if t <= qt[q]]
        after = [t for t in pts if t > qt[q]]
        assert ok[q] == bool(before and after)
        if ok[q]:
            t0, t1 = max(before), min(after)
            p0, p1 = np.array(pts[t0]), np.array(pts[t1])
            want = hermite_pos(p0[:2], p0[2:], p1[:2], p1[2:], (t1 - t0) * 1e-9, (qt[q] - t0) / (t1 - t0))
            assert np.allclose(ref[q], want, rtol=0, atol=1e-9)


def test_a_run_without_states_still_gets_its_summary(tmp_path):
    # record_states = false: states.csv holds its header only; the summary says what the
    # commands and events show and leaves the per-tick figures empty
    with Recorder(tmp_path) as rec:
        rec.write_metadata({"scenario": "synthetic", "wall_time_s": 1.0})
        tp = np.arange(7) * 200 * MS
        rec.record_commands(0, np.zeros(7, dtype=int), tp, np.column_stack((tp / 2e9, np.zeros(7), np.full(7, 0.5), np.zeros(7))))
        rec.record_event(10**9, 0, "limit_violation", 1.1, "segment")
    summ = report(tmp_path)
    assert summ["vehicles"] == 0 and summ["tracking_error"]["rows"] == 0
    assert summ["events_by_kind"]["limit_violation"] == 1
