"""The twin supervisor on a real SUMO run: a held car is resumed once it stood still 2 s (its twin put
back first, then released a lead later), and a car marked not to resume stays held."""

import numpy as np
import pytest

from cpm_traffic.sim import scenario as scn
from cpm_traffic.sim.runner import FleetRunner
from cpm_traffic.sim.twins import RESUME_AFTER_NS
from cpm_traffic.vehicle.command_stack import Mode

PERIOD_NS = 200_000_000


@pytest.fixture
def runner():
    r = FleetRunner(scn.Scenario(network="grid:3x3", vehicles=3, duration=30.0, seed=5), None, progress=False)
    r.start()
    r.step(100)  # 2 s: the cars drive
    yield r
    r.finish()


def _watch(r, seconds):
    """Step ``seconds``; per tick: t, car 0 held, standing, its twin being put back, the resumed count."""
    out = []
    for _ in range(int(seconds * 50)):
        r.step(1)
        p = r.fleet.poses()
        out.append((r.fleet.t_ns, bool(r.twins.held[0]), abs(float(p.speed[0])) < 1e-3,
                    int(r.twins.settle_at[0]) >= 0, r.stats["resumed"]))
    return out


def test_a_held_car_is_resumed_after_standing_2_s(runner):
    r = runner
    assert r.fleet.poses().speed[0] > 0.1 and not r.twins.held.any()
    r.twins.stop(0, False, None)
    rows = _watch(r, 8.0)
    assert rows[0][1] and r.fleet.mode[0] == Mode.TRAJECTORY  # held at once (the speed-0 command: braking)
    stood = next(t for t, held, standing, _, _ in rows if held and standing)
    put_back = next(t for t, _, _, settling, _ in rows if settling)
    # the first step (twin back to the car) at the first trajectory period 2 s after it stood still
    assert RESUME_AFTER_NS <= put_back - stood < RESUME_AFTER_NS + PERIOD_NS + 20_000_000
    released = next(t for t, held, _, _, _ in rows if not held)
    assert released - put_back >= r.twins.settle_ns and rows[-1][4] == 1
    odo = r.fleet.poses().odometer[0]
    r.step(100)
    assert r.fleet.poses().odometer[0] > odo + 0.3  # it drives on


def test_a_car_that_may_not_resume_stays_held(runner):
    r = runner
    r.twins.stop(0, True, None)
    rows = _watch(r, 6.0)
    assert all(held for _, held, _, _, _ in rows) and r.stats["resumed"] == 0
    assert rows[-1][2] and r.twins.replaced[0]  # standing, its twin put back once so SUMO queues behind it


def test_with_resuming_off_held_cars_stay_held(runner):
    r = runner
    r.resume_held = False  # (the RL env's low action mode)
    assert r.twins.resume_held is False
    r.twins.stop(0, False, None)
    rows = _watch(r, 5.0)
    assert all(held for _, held, _, _, _ in rows) and not any(s for _, _, _, s, _ in rows)
    assert np.all(r.fleet.poses().speed[0] < 1e-3)
