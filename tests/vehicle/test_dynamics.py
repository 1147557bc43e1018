"""The identified model, closed-form checks: steady-state speed, curvature, delay."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS as P, DT, FleetDynamics


@pytest.mark.parametrize("throttle", [0.15, 0.3, 0.5])
def test_constant_throttle_reaches_the_steady_state_speed(throttle):
    d = FleetDynamics(3)
    for _ in range(400):  # 8 s
        d.step(np.full(3, throttle), np.zeros(3))
    v_ss = P.steady_state_speed(throttle)
    assert v_ss < P.derate_speed
    assert d.v == pytest.approx(np.full(3, v_ss), rel=0.01)


def test_speed_derates_above_the_firmware_limit():
    d = FleetDynamics(1)
    for _ in range(500):
        d.step(np.ones(1), np.zeros(1))
    assert P.steady_state_speed(1.0) > 4.0
    assert P.derate_speed < d.v[0] < P.derate_speed + P.derate_width


@pytest.mark.parametrize("servo", [-1.0, -0.4, 0.2, 0.6, 1.0])
def test_constant_servo_yields_the_model_curvature(servo):
    d = FleetDynamics(1)
    xs, ys = [], []
    for k in range(600):
        d.step(np.full(1, 0.2), np.full(1, servo))
        if k > 300:
            xs.append(d.x[0]), ys.append(d.y[0])
    x, y = np.array(xs), np.array(ys)
    # least-squares circle fit: x^2 + y^2 = 2 a x + 2 b y + c
    A = np.stack([2 * x, 2 * y, np.ones_like(x)], -1)
    a, b, c = np.linalg.lstsq(A, x**2 + y**2, rcond=None)[0]
    radius = np.sqrt(c + a * a + b * b)
    expected = float(P.curvature(servo))
    assert 1.0 / radius == pytest.approx(abs(expected), rel=0.01)


def test_full_servo_curvatures_match_the_lab():
    assert float(P.curvature(1.0)) == pytest.approx(4.3, abs=0.05)
    assert float(P.curvature(-1.0)) == pytest.approx(-4.0, abs=0.05)


def test_inputs_act_after_four_steps():
    d = FleetDynamics(1)
    speeds = []
    for k in range(8):
        d.step(np.full(1, 0.5 if k == 0 else 0.0), np.zeros(1))
        speeds.append(d.v[0])
    assert speeds[:4] == [0.0] * 4 and speeds[4] > 0.0


@given(st.floats(-4.0, 4.0))
def test_servo_for_curvature_inverts_curvature(k):
    assert float(P.curvature(P.servo_for_curvature(k))) == pytest.approx(k, abs=1e-9)


@given(st.floats(-3.0, 3.0), st.floats(0.0, 2.0))
def test_throttle_for_acceleration_inverts_the_speed_equation(a, v):
    f = float(P.throttle_for_acceleration(a, v))
    dv = P.p5 * v + P.motor_gain * np.sign(f) * abs(f) ** P.p8
    assert dv == pytest.approx(a, abs=1e-9)


def test_fleet_step_is_row_independent():
    rng = np.random.default_rng(1)
    n = 50
    d = FleetDynamics(n)
    singles = [FleetDynamics(1) for _ in range(3)]
    for _ in range(100):
        f, s = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
        d.step(f, s)
        for i, one in enumerate(singles):
            one.step(f[i : i + 1], s[i : i + 1])
    for i, one in enumerate(singles):
        assert (d.x[i], d.y[i], d.yaw[i], d.v[i]) == (one.x[0], one.y[0], one.yaw[0], one.v[0])


def test_fix_age_is_the_time_since_the_last_fix_and_huge_without_one():
    """StateEstimator.fix_age_ns (a compiled loop on the tick's call) against its numpy definition,
    with cars that never had a fix, and int64 wrapping as numpy wraps."""
    from cpm_traffic.vehicle.positioning import NO_FIX_AGE_NS, PositioningConfig, StateEstimator

    est = StateEstimator(6, PositioningConfig())
    est.last_fix_ns[:] = [-1, 0, 20_000_000, 2**62, -(2**62), 2**63 - 1]
    for t in (0, 40_000_000, 10**15, 2**62 + 3, -(2**63)):
        got = est.fix_age_ns(t)
        want = np.where(est.last_fix_ns < 0, NO_FIX_AGE_NS, t - est.last_fix_ns)
        assert got.dtype == np.int64 and got.tolist() == want.tolist(), t
    assert est.fix_age_ns(40_000_000)[:3].tolist() == [NO_FIX_AGE_NS, 40_000_000, 20_000_000]
