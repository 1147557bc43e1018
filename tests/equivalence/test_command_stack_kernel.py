"""Guards CommandStack.step (compiled: ``_usable_kernel``, ``_control_kernel``) against the numpy step
it replaced (``tests.equivalence.oracles.command_stack.old_step``).

Two stacks get the same commands; both are stepped on the same random car states for a few ticks,
and everything a tick produces or updates must agree exactly (modes, inputs, integrals, inputs in
flight, tracking errors, deactivations and their events).
"""

import math
import operator

import numpy as np
from hypothesis import given, settings, strategies as st

from cpm_traffic.vehicle.command_stack import CommandRejected, CommandStack
from cpm_traffic.vehicle.dynamics import DT_NS
from tests.equivalence.oracles.command_stack import old_step
from tests.support.commands import MS, S, direct, path, speed_curv, straight


T0 = 10 * S
offsets = st.integers(-300, 1500).map(lambda ms: ms * MS)  # < 0: valid only later; > 1000 ms: timed out
car = st.fixed_dictionaries({
    "commands": st.builds(operator.add,
                          st.lists(st.tuples(st.sampled_from(["direct", "speed_curvature", "path_tracking"]), offsets),
                                   max_size=2),
                          st.lists(st.tuples(st.just("trajectory"), offsets), max_size=3)).flatmap(st.permutations),
    "traj_offset": st.sampled_from([0.0, 0.01, 0.3, 0.45, 0.6, 2.0]),  # m from the car: take-over / tracking faults
    "traj_yaw": st.sampled_from([0.0, 0.3, 0.6, math.pi]),
    "traj_speed": st.sampled_from([0.0, 0.02, 0.5, 1.5]),
    "fix_age_ms": st.sampled_from([0, 0, 0, 40, 2900, 3100, 10**9]),
    "jump": st.sampled_from([0.0, 0.0, 0.2, 1.0]),  # m, the car's estimate jumps after the first tick
    "v": st.floats(-1.0, 3.0), "yaw": st.floats(-0.4, 0.4),
})


def _feed(stack, vid, spec):
    for kind, off in spec["commands"]:
        created, va = (T0 - off, None) if off >= 0 else (T0, T0 - off)
        if kind == "trajectory":
            # the same line in every message of a car (the messages differ in their stamps)
            # (through (0, traj_offset) at T0)
            sp, yw = spec["traj_speed"], spec["traj_yaw"]
            t, pv = straight(T0 - 2 * S, x0=-2 * sp * math.cos(yw), y0=spec["traj_offset"] - 2 * sp * math.sin(yw),
                             yaw=yw, speed=sp, duration_s=6.0)
            try:
                stack.receive_trajectory(vid, t, pv, created if va is None else va, created if off >= 0 else T0)
            except ValueError:
                pass
        else:
            maker = {"direct": direct, "speed_curvature": speed_curv, "path_tracking": path}[kind]
            try:  # (a command older than the one in force is refused: the same for both stacks)
                stack.receive(maker(vid, created, va), created if off >= 0 else T0)
            except CommandRejected:
                pass


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (a, b)


@settings(max_examples=150, deadline=None)
@given(cars=st.lists(car, min_size=1, max_size=6), ticks=st.integers(1, 6), scalar_voltage=st.booleans(),
       seed=st.integers(0, 2**32 - 1))
def test_step_kernel_matches_numpy_step(cars, ticks, scalar_voltage, seed):
    vids = list(range(3, 3 + len(cars)))
    new, old = CommandStack(vids), CommandStack(vids)
    for stack in (new, old):
        for vid, spec in zip(vids, cars):
            _feed(stack, vid, spec)
    rng = np.random.default_rng(seed)
    n = len(cars)
    x = rng.normal(0.0, 0.05, n)
    y = rng.normal(0.0, 0.05, n)
    yaw = np.array([c["yaw"] for c in cars])
    v = np.array([c["v"] for c in cars])
    age = np.array([c["fix_age_ms"] * MS for c in cars], dtype=np.int64)
    for k in range(ticks):
        t = T0 + k * DT_NS
        voltage = 7.8 if scalar_voltage else rng.uniform(6.5, 8.4, n)
        got = new.step(t, x, y, yaw, v, age, voltage)
        want = old_step(old, t, x.copy(), y.copy(), yaw.copy(), v.copy(), age.copy(), voltage)
        for g, w in zip(got, want):
            _same(g, w)
        for name in ("mode", "integral", "engaged", "outputs", "tracking_error", "deactivated"):
            _same(getattr(new, name), getattr(old, name))
        assert [(e.t_ns, e.vehicle_id, e.kind, e.reason, e.message) for e in new.drain_events()] == \
               [(e.t_ns, e.vehicle_id, e.kind, e.reason, e.message) for e in old.drain_events()]
        x = x + 0.01 * v + rng.normal(0.0, 0.02, n) + (k == 0) * np.array([c["jump"] for c in cars])
        y = y + rng.normal(0.0, 0.02, n)
        yaw = yaw + rng.normal(0.0, 0.05, n)
        v = np.clip(v + rng.normal(0.0, 0.2, n), -1.0, 3.0)
