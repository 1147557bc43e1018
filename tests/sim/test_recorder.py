import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from cpm_traffic.sim.recorder import Recorder, read_csv


def write_run(out, flush_interval_s=1.0, ticks=30, n=5):
    rng = np.random.default_rng(3)
    with Recorder(out, flush_interval_s=flush_interval_s) as rec:
        rec.write_metadata({"scenario": "test", "seed": 3})
        for k in range(ticks):
            t = k * 20_000_000
            rec.record_states(t, np.arange(n), rng.normal(0, 50, n), rng.normal(0, 50, n),
                              rng.uniform(-3.2, 3.2, n), rng.uniform(0, 2, n), rng.integers(0, 5, n))
            if k % 10 == 0:
                rec.record_commands(t, np.repeat(np.arange(n), 3), np.tile(t + np.arange(3) * 200_000_000, n),
                                    rng.normal(0, 1, (3 * n, 4)))
        rec.record_event(100, 2, "collision", 1.0, "other=3")
    return out


def test_round_trip_values(tmp_path):
    with Recorder(tmp_path) as rec:
        rec.record_states(40_000_000, [0, 7], [1.25, -3.0000004], [0.0, 1e4], [-3.14159265, 0.5],
                          [np.nan, np.inf], [4, 0])
        rec.record_commands(1_700_000_000_123_456_789, [7], [1_700_000_001_123_456_789], [[1, -2, 3.5, -0.25]])
        rec.record_event(5, -1, "limit_violation", -np.inf, 'speed "v", too high\nreally')
    text = (tmp_path / "states.csv").read_text()
    assert text == ("t_ns,vehicle_id,x,y,yaw,speed,mode\n"
                    "40000000,0,1.250000,0.000000,-3.141593,nan,trajectory\n"
                    "40000000,7,-3.000000,10000.000000,0.500000,inf,stop\n")
    s = read_csv(tmp_path / "states.csv")
    assert s["vehicle_id"].dtype == np.int64 and s["mode"].tolist() == ["trajectory", "stop"]
    c = read_csv(tmp_path / "commands.csv")
    assert c["send_time_ns"][0] == 1_700_000_000_123_456_789  # epoch ns survive exactly
    assert c["t_ns"][0] == 1_700_000_001_123_456_789 and c["vy"][0] == -0.25
    e = read_csv(tmp_path / "events.csv")
    assert e["detail"][0] == 'speed "v", too high really' and e["value"][0] == -np.inf
    assert e["vehicle_id"][0] == -1


def test_empty_files_and_metadata_merge(tmp_path):
    with Recorder(tmp_path) as rec:
        rec.write_metadata({"seed": 1, "network_file": tmp_path / "a.net.xml"})
        rec.write_metadata({"wall_time_s": np.float64(2.5)})
    assert json.loads((tmp_path / "run.json").read_text()) == {
        "seed": 1, "network_file": str(tmp_path / "a.net.xml"), "wall_time_s": 2.5}
    s = read_csv(tmp_path / "states.csv")
    assert list(s) == ["t_ns", "vehicle_id", "x", "y", "yaw", "speed", "mode"] and s["x"].size == 0
    with pytest.raises(ValueError):
        rec.record_event(0, 0, "x", 0.0, "")


def test_bad_input_rejected(tmp_path):
    with Recorder(tmp_path) as rec:
        with pytest.raises(ValueError):
            rec.record_states(0, [0, 1], [0, 0], [0, 0], [0, 0], [0, 0], [0, 9])
        with pytest.raises(ValueError):
            rec.record_commands(0, [0], [0, 1], [[0, 0, 0, 0]])


def test_byte_identical_whatever_the_flushes(tmp_path):
    a = write_run(tmp_path / "a", flush_interval_s=0.0)
    b = write_run(tmp_path / "b", flush_interval_s=1e9)
    for name in ("states.csv", "commands.csv", "events.csv", "run.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes()


def test_truncated_file_parses_to_last_complete_row(tmp_path):
    write_run(tmp_path, ticks=4, n=3)
    p = tmp_path / "states.csv"
    full = read_csv(p)
    data = p.read_bytes()
    p.write_bytes(data[: data.rfind(b"\n", 0, len(data) - 1) + 9])  # cut 9 bytes into the last row
    cut = read_csv(p)
    assert cut["x"].size == full["x"].size - 1
    for k in full:
        assert np.array_equal(cut[k], full[k][:-1])


def test_sigkill_mid_run_leaves_parseable_csvs(tmp_path):
    script = textwrap.dedent(f"""
        import numpy as np, sys
        from cpm_traffic.sim.recorder import Recorder
        rec = Recorder({str(tmp_path)!r}, flush_interval_s=0.01)
        n = 500
        k = 0
        while True:
            rec.record_states(k * 20_000_000, np.arange(n), np.full(n, k * 0.01), np.arange(n) * 1.0,
                              np.zeros(n), np.ones(n), np.full(n, 4))
            rec.record_commands(k * 20_000_000, np.arange(n), np.full(n, k * 20_000_000 + 10**9), np.ones((n, 4)))
            k += 1
            if k == 20:
                print("ready", flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"ready"
    time.sleep(0.3)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    s = read_csv(tmp_path / "states.csv")
    c = read_csv(tmp_path / "commands.csv")
    assert s["x"].size >= 20 * 500 and c["px"].size >= 20 * 500
    tick = s["t_ns"] // 20_000_000
    assert np.allclose(s["x"], tick * 0.01) and (s["mode"] == "trajectory").all()
    assert np.array_equal(s["vehicle_id"], np.arange(s["x"].size) % 500)


def test_a_large_fleet_over_many_ticks_reads_back_row_for_row(tmp_path):
    """1000 cars for 200 ticks (the benchmark's load; its speed: bench/bench_components.py): every row
    back, in order, at 6 decimals."""
    n, ticks = 1000, 200
    rng = np.random.default_rng(0)
    cols = rng.uniform(-50, 50, (4, n))
    mode = rng.integers(0, 5, n)
    with Recorder(tmp_path, flush_interval_s=0.0) as rec:
        for k in range(ticks):
            rec.record_states(k * 20_000_000, np.arange(n), *cols, mode)
    s = read_csv(tmp_path / "states.csv")
    assert s["x"].size == n * ticks
    assert np.array_equal(s["t_ns"], np.repeat(np.arange(ticks) * 20_000_000, n))
    assert np.array_equal(s["vehicle_id"], np.tile(np.arange(n), ticks))
    for name, col in zip(("x", "y", "yaw", "speed"), cols):
        assert np.abs(s[name] - np.tile(col, ticks)).max() <= 5e-7, name
    assert (s["mode"] == np.tile(np.array(rec.mode_names)[mode], ticks)).all()


def test_state_rows_keep_their_call_order_across_blocks_and_other_cars(tmp_path):
    """Array rows go into preallocated blocks (64 ticks each); rows of other cars (another count,
    lists) and a refused row (a bad mode code) in between: every row back in call order, the refused
    one nowhere."""
    rng = np.random.default_rng(4)
    want = []
    with Recorder(tmp_path, flush_interval_s=1e9) as rec:
        for k in range(150):
            t = k * 20_000_000
            if k == 70:  # two other cars, as lists
                rec.record_states(t, [8, 9], [0.5, 1.5], [2.0, 3.0], [0.0, 0.1], [0.2, 0.3], [1, 2])
                want += [(t, 8, 0.5, 1, 0.2), (t, 9, 1.5, 2, 0.3)]
                continue
            x = np.round(rng.uniform(-5, 5, 3), 6)
            mode = np.array([4, 0, 3]) if k != 100 else np.array([4, -1, 3])
            if k == 100:
                with pytest.raises(ValueError, match="mode codes"):
                    rec.record_states(t, np.arange(3), x, x, x, x, mode)
                continue
            rec.record_states(t, np.arange(3), x, x, x, x, mode)
            want += [(t, i, x[i], mode[i], x[i]) for i in range(3)]
            if k == 120:
                rec.flush()  # (a flush in the middle of a block)
    s = read_csv(tmp_path / "states.csv")
    names = np.array(rec.mode_names)
    assert s["t_ns"].tolist() == [w[0] for w in want] and s["vehicle_id"].tolist() == [w[1] for w in want]
    assert np.array_equal(s["x"], [w[2] for w in want]) and np.array_equal(s["speed"], [w[4] for w in want])
    assert s["mode"].tolist() == [names[w[3]] for w in want]
