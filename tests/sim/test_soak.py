"""Soak: the CPM Lab map, 20 cars, a long run. The default test command runs a
reduced one (4 simulated minutes); the full two hours: ``python -m pytest -m soak tests/test_soak.py``."""

import resource

import numpy as np
import pytest

from cpm_traffic.sim import scenario as scn
from cpm_traffic.sim.runner import FleetRunner

TICKS_PER_S = 50


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def soak(duration_s: float, out, firmware: str = "spec") -> dict:
    """Run the default scenario for ``duration_s``, sampling resident memory and the cars' kept
    events every simulated 10 s."""
    r = FleetRunner(scn.Scenario(duration=duration_s, vehicle_firmware=firmware), out, progress=False)
    r.start()
    rss, odo, kept = [], [], []
    chunk = 10 * TICKS_PER_S
    for _ in range(int(duration_s * TICKS_PER_S) // chunk):
        r.step(chunk)
        rss.append(_rss_mb())
        odo.append(r.fleet.dynamics.odometer.copy())
        stack = r.fleet.stack
        kept.append(len(stack.events) + len(stack._seen) + len(stack._pending))
    live = dict(r.stats)
    res = r.finish()
    return dict(result=res, rss=np.array(rss), odometer=np.array(odo), kept=np.array(kept), live=live)


def _check_safety(run, duration_s):
    s = run["result"].summary
    assert s["collisions"]["events"] == 0 and s["collisions"]["recomputed"] == 0
    assert not s["deactivations"]
    tr = s["trajectory"]
    assert tr["lead_min_ms"] >= 1000 and 100 <= tr["spacing_min_ms"] <= tr["spacing_max_ms"] <= 400
    assert s["tracking_error"]["mean_m"] < 0.02 and s["tracking_error"]["max_m"] < 0.05
    # no deadlock: every car keeps moving, in the last quarter of the run too
    odo = run["odometer"]
    last_quarter = odo[-1] - odo[int(len(odo) * 3 / 4) - 1]
    assert last_quarter.min() > 0.01 * duration_s, f"a car barely moved at the end: {last_quarter.min():.2f} m"
    # memory: the second half stays within 10 % of the first
    half = len(run["rss"]) // 2
    assert run["rss"][half:].max() <= 1.10 * run["rss"][:half].max(), run["rss"]


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    return soak(240.0, tmp_path_factory.mktemp("soak"))


def test_reduced_soak_keeps_the_safety_invariants(reduced):
    _check_safety(reduced, 240.0)


def test_reduced_soak_sends_no_segment_beyond_the_limits(reduced):
    assert not reduced["result"].summary["limit_violations"]


@pytest.mark.soak
def test_two_hour_soak_under_the_cpm_lab_firmware(tmp_path):
    """Two hours as the lab's firmware decides: no message it would refuse, no deactivation, memory
    flat, and what the cars keep of events bounded."""
    run = soak(7200.0, tmp_path, firmware="cpm_lab")
    _check_safety(run, 7200.0)
    assert run["live"]["cpm_lab_refusals"] == 0 and run["live"]["rejected"] == 0
    assert run["live"]["deactivations"] == 0
    assert run["kept"].max() <= 100, run["kept"]


@pytest.mark.soak
def test_two_hour_soak(tmp_path):
    run = soak(7200.0, tmp_path)
    _check_safety(run, 7200.0)
    assert not run["result"].summary["limit_violations"]
