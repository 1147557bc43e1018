"""The Fleet interface: both fleets implement all of it, an incomplete fleet is refused by name,
and the loop runs on the interface alone (a fleet that shows nothing else drives the same run)."""

import inspect

import numpy as np
import pytest

from cpm_traffic.dds.link import DdsFleetLink
from cpm_traffic.sim import runner as runner_mod
from cpm_traffic.sim import scenario as scn
from cpm_traffic.sim.runner import FleetRunner
from cpm_traffic.sim.transport import make_fleet
from cpm_traffic.vehicle.fleet import SimulatedFleet
from cpm_traffic.vehicle.fleet_interface import FLEET_DATA, Fleet, FleetPoses, require_fleet

MEMBERS = sorted(Fleet.__abstractmethods__)


def test_the_interface_has_every_member_the_loop_needs():
    assert set(MEMBERS) == {"place", "send", "send_trajectories", "tick", "poses", "mode", "deactivation_reasons",
                            "tracking_error", "drain_events", "close"}
    assert FLEET_DATA == ("vehicle_ids", "t_ns")


@pytest.mark.parametrize("cls", [SimulatedFleet, DdsFleetLink])
def test_both_fleets_implement_every_member(cls):
    assert not cls.__abstractmethods__, f"{cls.__name__} leaves {sorted(cls.__abstractmethods__)} abstract"
    for name in MEMBERS:
        mine, theirs = inspect.getattr_static(cls, name), inspect.getattr_static(Fleet, name)
        assert mine is not theirs, f"{cls.__name__}.{name} is the interface's own"
        assert isinstance(mine, property) == isinstance(theirs, property), name
        if not isinstance(theirs, property):  # the implementation takes every parameter the interface names
            want = list(inspect.signature(theirs).parameters)
            got = inspect.signature(mine).parameters
            assert all(p in got for p in want), f"{cls.__name__}.{name}{inspect.signature(mine)} lacks one of {want}"


def test_the_simulated_fleet_sets_the_data_members_and_answers_each_member():
    fleet = require_fleet(SimulatedFleet([3, 7], t0_ns=400))
    assert fleet.vehicle_ids.tolist() == [3, 7] and fleet.t_ns == 400
    fleet.place([3, 7], [0.0, 1.0], [0.0, 0.5], [0.0, 1.0])
    p = fleet.poses()
    assert isinstance(p, FleetPoses) and p.x.tolist() == [0.0, 1.0] and p.speed.tolist() == [0.0, 0.0]
    assert fleet.deactivation_reasons.tolist() == [0, 0] and np.isnan(fleet.tracking_error).all()
    fleet.tick()
    assert fleet.t_ns == 400 + 20_000_000 and fleet.mode.shape == (2,) and fleet.drain_events() == []
    fleet.close()


def test_a_fleet_missing_a_member_is_refused_naming_it():
    class NoPoses(Fleet):  # everything but poses()
        vehicle_ids, t_ns = np.arange(1), 0
        place = send = send_trajectories = tick = drain_events = close = lambda self, *a, **k: None
        mode = deactivation_reasons = tracking_error = property(lambda self: None)

    with pytest.raises(TypeError, match="poses"):
        NoPoses()

    class Duck:  # has the methods, but is not a Fleet
        def poses(self):
            return None

    with pytest.raises(TypeError, match=r"Duck is not a cpm_traffic Fleet .*lacks close, .*, tracking_error, vehicle_ids, t_ns$"):
        require_fleet(Duck())

    class NoClock(NoPoses):
        poses = lambda self: None  # noqa: E731
        t_ns = property(lambda self: (_ for _ in ()).throw(AttributeError("t_ns")))

    with pytest.raises(TypeError, match="NoClock does not set t_ns"):
        require_fleet(NoClock())


class InterfaceOnly(Fleet):
    """A SimulatedFleet seen only through the Fleet interface (no stack, no dynamics)."""

    def __init__(self, inner: SimulatedFleet):
        self._inner = inner
        self.vehicle_ids = inner.vehicle_ids

    @property
    def t_ns(self):
        return self._inner.t_ns

    def place(self, vehicle_ids, x, y, yaw):
        self._inner.place(vehicle_ids, x, y, yaw)

    def send(self, msg):
        self._inner.send(msg)

    def send_trajectories(self, vehicle_ids, t_ns, pv, valid_after_ns=None):
        return self._inner.send_trajectories(vehicle_ids, t_ns, pv, valid_after_ns)

    def tick(self):
        self._inner.tick()

    def poses(self):
        return self._inner.poses()

    mode = property(lambda self: self._inner.mode)
    deactivation_reasons = property(lambda self: self._inner.deactivation_reasons)
    tracking_error = property(lambda self: self._inner.tracking_error)

    def drain_events(self):
        return self._inner.drain_events()

    def close(self):
        self.closed = True


def _run_with_a_stop(sc):
    r = FleetRunner(sc, None, progress=False)
    r.start()
    r.step(100)
    r.twins.stop(0, False, None)  # held, then resumed 2 s after it stands: the twin supervisor's path too
    r.step(400)
    return r.finish()


def test_the_loop_uses_only_the_interface(monkeypatch):
    """A run on a fleet that shows only the interface ends with the same figures as on the plain one,
    and the loop closes it (a car stopped and resumed on the way: the twin supervisor reads it too)."""
    sc = scn.Scenario(network="grid:3x3", vehicles=6, duration=12.0, seed=5, record_states=False)
    plain = _run_with_a_stop(sc)
    made = []

    def factory(scenario, vehicle_ids, poses, t0_ns, **kw):
        made.append(InterfaceOnly(make_fleet(scenario, vehicle_ids, poses, t0_ns, **kw)))
        return made[-1]

    monkeypatch.setattr(runner_mod, "make_fleet", factory)
    wrapped = _run_with_a_stop(sc)
    assert made and made[0].closed
    keys = ("collisions", "emergency_stops", "resumed", "deactivations", "tracking_error_mean", "distance_per_car_mean")
    assert {k: wrapped.summary[k] for k in keys} == {k: plain.summary[k] for k in keys}
    assert plain.summary["resumed"] >= 1 and plain.summary["distance_per_car_mean"] > 1.0
