"""The replay page in a real headless Chromium: loads cleanly, draws the recorded poses, jumps
to events, and stays quick for a 1000-car, 10-minute data set."""

import time

import numpy as np

from cpm_traffic.sim.recorder import read_csv
from cpm_traffic.view.frames import from_run
from cpm_traffic.view.html import write_html

from tests.support.browser import chromium_page, open_viewer
from tests.support.synthetic_run import circling_frames
from tests.view.conftest import cli

LARGE_LOAD_BOUND_S = 60.0  # functional bound only; the measured time is in bench/README.md


def test_page_is_self_contained_loads_cleanly_and_draws_the_recorded_poses(default_run, tmp_path):
    proc = cli("view", default_run, "--out", tmp_path / "replay.html")
    html = tmp_path / "replay.html"
    assert proc.stdout.strip() == str(html)
    text = html.read_text()
    assert "<script src" not in text and "<link" not in text and "https://" not in text
    states = read_csv(default_run / "states.csv")
    t0 = int(states["t_ns"].min())
    with chromium_page() as (page, errors):
        open_viewer(page, html)
        for t in (0.0, 12.3, 47.9):
            page.evaluate(f"viewer.setTime({t})")
            drawn = page.evaluate("viewer.drawn")
            rows = np.flatnonzero(states["t_ns"] == t0 + round(t * 1e9))
            assert len(drawn) == rows.size == 20
            by_id = {d["id"]: d for d in drawn}
            for r in rows:
                d = by_id[int(states["vehicle_id"][r])]
                assert np.hypot(d["x"] - states["x"][r], d["y"] - states["y"][r]) < 0.01
                assert abs(np.angle(np.exp(1j * (d["yaw"] - states["yaw"][r])))) < 0.01
                assert d["mode"] == states["mode"][r]
        # each car's newest trajectory is drawn ahead of it: the curve starts at the car
        start = page.evaluate("(() => { const m = viewer.latestMessage(0, 30.0); return viewer.hermitePath(m, 30.0)[0]; })()")
        page.evaluate("viewer.setTime(30.0)")
        car0 = next(d for d in page.evaluate("viewer.drawn") if d["id"] == 0)
        assert np.hypot(start[0] - car0["x"], start[1] - car0["y"]) < 0.05
        page.mouse.move(200, 200)
        page.mouse.wheel(0, -300)  # zoom
        page.click("#play")
        page.wait_for_timeout(500)
        assert page.evaluate("viewer.time") > 30.0
        assert errors == [], errors
        assert page.evaluate("viewer.errors") == []


def test_clicking_an_event_on_the_timeline_jumps_there_and_selects_its_car(run_copy, tmp_path):
    with (run_copy / "events.csv").open("a") as f:  # one event, in the recorder's format
        f.write("%d,7,deactivation,nan,curvature_limit: test\n" % (int(read_csv(run_copy / "states.csv")["t_ns"].min()) + 21_500_000_000))
    html = write_html(from_run(run_copy), tmp_path / "replay.html")
    with chromium_page() as (page, errors):
        open_viewer(page, html)
        assert page.evaluate("viewer.selected") == -1
        x = page.evaluate("viewer.timelineX(21.5)")
        box = page.locator("#timeline").bounding_box()
        page.mouse.click(box["x"] + x + 1, box["y"] + box["height"] / 2)
        assert page.evaluate("viewer.ids[viewer.selected]") == 7
        assert abs(page.evaluate("viewer.time") - 21.5) < 1e-6
        assert "car 7" in page.inner_text("#sel-title")
        assert "points" in page.inner_text("#command")
        assert errors == []


def test_a_1000_car_10_minute_page_loads_within_the_bound(tmp_path):
    frames = circling_frames(cars=1000, minutes=10.0)
    html = write_html(frames, tmp_path / "large.html")
    size_mb = html.stat().st_size / 1e6
    with chromium_page() as (page, errors):
        t = time.perf_counter()
        open_viewer(page, html, timeout_ms=int(LARGE_LOAD_BOUND_S * 1000))
        load_s = time.perf_counter() - t
        page.evaluate("viewer.setTime(300.0)")
        drawn = page.evaluate("viewer.drawn")
        assert len(drawn) == 1000
        f = frames.frame_at(300.0)
        d = drawn[123]
        assert np.hypot(d["x"] - frames.x[f, d["car"]], d["y"] - frames.y[f, d["car"]]) < 0.01
        assert errors == []
    print(f"1000 cars x 10 min: {size_mb:.1f} MB, loaded in {load_s:.2f} s")
    assert load_s < LARGE_LOAD_BOUND_S


def test_background_vehicles_are_drawn_where_recorded(tmp_path):
    frames = circling_frames(cars=4, minutes=0.5)
    frames.bg_x, frames.bg_y, frames.bg_yaw = frames.x[:, :3] + 0.3, frames.y[:, :3].copy(), frames.yaw[:, :3].copy()
    frames.bg_x[:100, 1] = np.nan  # background vehicle 1 enters at 10 s
    html = write_html(frames, tmp_path / "bg.html")
    with chromium_page() as (page, errors):
        open_viewer(page, html)
        for t, present in ((5.0, [0, 2]), (20.0, [0, 1, 2])):
            page.evaluate(f"viewer.setTime({t})")
            drawn = page.evaluate("viewer.drawnBackground")
            assert [d["index"] for d in drawn] == present
            f = frames.frame_at(t)
            for d in drawn:
                assert np.hypot(d["x"] - frames.bg_x[f, d["index"]], d["y"] - frames.bg_y[f, d["index"]]) < 0.01
        assert errors == []
