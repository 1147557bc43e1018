"""A net with traffic lights: the run records their link points and states, the page shows them."""

import subprocess

import pytest

from cpm_traffic.network._tools import tool
from cpm_traffic.sim.recorder import read_csv
from cpm_traffic.view.frames import from_run
from cpm_traffic.view.html import write_html

from tests.support.browser import chromium_page, open_viewer
from tests.view.conftest import cli


@pytest.fixture(scope="module")
def signal_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    net = d / "tls3.net.xml"
    subprocess.run([tool("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "3",
                    "--default.lanenumber", "1", "--default.speed", "0.8", "--tls.guess", "true",
                    "--tls.guess.threshold", "0", "--tls.green.time", "2", "--tls.yellow.time", "1",
                    "--default-junction-type", "traffic_light",
                    "--no-warnings", "-o", str(net)], check=True, capture_output=True)
    out = d / "run"
    cli("run", "--net", net, "--vehicles", 2, "--duration", 8, "--out", out, "-q", check=False)
    assert (out / "states.csv").is_file()
    return out


def test_signals_are_recorded_and_drawn_in_their_state(signal_run, tmp_path):
    tl = read_csv(signal_run / "traffic_lights.csv")
    frames = from_run(signal_run)
    lights = {t["id"]: t["links"] for t in frames.layout["traffic_lights"]}
    assert len(lights) == 9 and set(tl["tls"]) == set(lights)
    for tls, state in zip(tl["tls"], tl["state"]):
        assert len(state) == len(lights[tls])  # one character per controlled link
    assert len(tl["t_ns"]) > 9  # first states, then changes
    t0 = frames.t0_ns
    changed = [(int(t), str(s), str(v)) for t, s, v in zip(tl["t_ns"], tl["tls"], tl["state"]) if t > tl["t_ns"].min()]
    html = write_html(frames, tmp_path / "replay.html")
    with chromium_page() as (page, errors):
        open_viewer(page, html)
        t, tls, state = changed[0]
        when = (t - t0) / 1e9
        assert page.evaluate(f"viewer.signalState({tls!r}, {when})") == state
        before = [v for tt, s, v in zip(tl["t_ns"], tl["tls"], tl["state"]) if s == tls and tt < t][-1]
        assert page.evaluate(f"viewer.signalState({tls!r}, {when - 0.01})") == before != state
        assert errors == []
