"""Compiled on-car control: the delay-compensating trajectory tracker (``vehicle/controllers``)
and the command stack's per-tick kernels (``vehicle/command_stack.py``): which command is usable,
the mode of each car, and the inputs of the stopping, direct and trajectory cars.

Tracker gains come as one float array (``vehicle.controllers.delay_compensating._gain_array``),
indexed by the constants below; the mode and deactivation numbers are those of
``command_stack.Mode`` and ``command_stack.Deactivation``.
"""

from __future__ import annotations

import math

import numpy as np

from cpm_traffic.kernels import jit as _j
from cpm_traffic.kernels.dynamics import (
    DT, P1, P2, P3, P6, P7, P9, P10, derivatives_car, servo_for_curvature_car, throttle_for_acceleration_car,
)
from cpm_traffic.kernels.jit import B1, B1W, B2, B2W, F1, F1W, F2, F2W, F3, F3W, I1, I1W, b1, f8, i8, kernel, njit, void

NONE_NS = -(2**62)  #: "no sample" stamp of a command type
#: ``command_stack.Mode`` as plain ints
_STOP, _DIRECT, _SPEED_CURVATURE, _PATH_TRACKING, _TRAJECTORY = range(5)
_NOT_DEACTIVATED = 0  #: ``command_stack.Deactivation.NONE``

# Tracker gains as one float array for the kernel, indexed by these constants (with the constants
# the numpy code computed in Python, so the same bits).
_MIN_SPEED, _W_SQ, _TWO_Z_W, _TWO_MIN_SPEED, _KP_LONG, _KV_LONG, _MAX_K, _MAX_A, _CREEP = range(9)


@njit
def _predict_car(pp, x, y, yaw, v, inputs, i, gain):
    """Car i through its inputs in flight (d, n, 2) by the model at 20 ms; yaw not wrapped."""
    for k in range(inputs.shape[0]):
        dx, dy, dyaw, dv = derivatives_car(pp, yaw, v, inputs[k, i, 0], inputs[k, i, 1], gain)
        x += dx * DT
        y += dy * DT
        yaw += dyaw * DT
        v += dv * DT
    return x, y, yaw, v


@kernel(void(F1, F1, F1, F1, F1, F3, F1, F2W))
def _predict_kernel(pp, x, y, yaw, v, inputs, voltage, out):
    for i in range(x.shape[0]):
        gain = pp[P6] + pp[P7] * voltage[i]
        px, py, pyaw, pv = _predict_car(pp, x[i], y[i], yaw[i], v[i], inputs, i, gain)
        out[0, i], out[1, i], out[2, i], out[3, i] = px, py, _j.wrap(pyaw), pv


@njit
def _track_car(pp, gg, x, y, yaw, v, inputs, i, voltage, rpx, rpy, rvx, rvy, rax, ray, has_ahead, ahx, ahy):
    """The tracker for car i (row i of the inputs in flight (d, n, 2)): (throttle, servo, ex, ey), ex, ey
    the predicted car's offset from its reference (the caller that reports the error takes its hypot;
    the command stack's kernel reports the error now instead and skips it).

    ``x, y, yaw, v, voltage``: the car's; ``rp*, rv*, ra*``: its reference position, velocity and
    acceleration; ``ah*``: the reference ahead (read only if ``has_ahead``). The operations of a
    vectorised version in its order (its masks are branches here).
    """
    d = inputs.shape[0]
    min_speed, max_k, max_a, kv = gg[_MIN_SPEED], gg[_MAX_K], gg[_MAX_A], gg[_KV_LONG]
    gain = pp[P6] + pp[P7] * voltage
    px, py, pyaw, pv = _predict_car(pp, x, y, yaw, v, inputs, i, gain)
    pyaw = _j.wrap(pyaw)
    servo_now = inputs[d - 1, i, 1] if d else 0.0
    delta = servo_now + pp[P9]
    ground_factor = pp[P1] * (1.0 + pp[P2] * delta * delta)
    heading = pyaw + pp[P3] * delta + pp[P10]  # direction of motion over ground

    v_ref = math.hypot(rvx, rvy)
    moving = v_ref > min_speed
    # Reference frame: its tangent where it moves; where it crawls, the direction it
    # crawls in (towards its later position); where it stands, the car's heading.
    if moving:
        v_div = _j.maximum(v_ref, 1e-9)
        tx, ty = rvx / v_div, rvy / v_div
    else:
        tx, ty = math.cos(heading), math.sin(heading)
    crawl = False
    if has_ahead and not moving:
        dx = _j.nan_to_num(ahx - rpx)
        dy = _j.nan_to_num(ahy - rpy)
        dn = math.hypot(dx, dy)
        crawl = dn > 0.002
        if crawl:
            dn_div = _j.maximum(dn, 1e-9)
            tx, ty = dx / dn_div, dy / dn_div
    ex, ey = px - rpx, py - rpy
    e_long = ex * tx + ey * ty
    e_lat = -ex * ty + ey * tx  # positive: car left of the reference
    a_t = rax * tx + ray * ty
    a_n = -rax * ty + ray * tx
    if moving:
        vm = _j.maximum(v_ref, min_speed)
        k_ref = a_n / (vm * vm)
    else:
        k_ref = 0.0
    e_head = _j.wrap(heading - math.atan2(ty, tx))

    # steer while the reference or (crawling behind it) the car moves
    fade = _j.clip(_j.maximum(v_ref, abs(pv) if crawl else 0.0) / gg[_TWO_MIN_SPEED], 0.0, 1.0)
    # e' = sin(e_head) in arc length; e'' = kappa - kappa_ref (small errors)
    k_cmd = k_ref - fade * (gg[_W_SQ] * e_lat + gg[_TWO_Z_W] * math.sin(e_head)) / _j.maximum(math.cos(e_head), 0.3)
    k_cmd = _j.clip(k_cmd, -max_k, max_k)

    ground_speed = pv * ground_factor
    a_cmd = a_t - kv * (ground_speed - v_ref * math.cos(e_head)) - gg[_KP_LONG] * e_long
    a_cmd = _j.clip(a_cmd, -max_a, max_a)
    # Slow reference (standing or crawling): pure pursuit onto the point, creeping at
    # most ``creep_speed``; the law above is for a reference that moves.
    slow = False
    if not moving:
        tgx, tgy = rpx, rpy
        if has_ahead:
            if ahx == ahx:
                tgx = ahx
            if ahy == ahy:
                tgy = ahy
        dx, dy = tgx - px, tgy - py
        dist = math.hypot(dx, dy)
        slow = dist > 0.01
        if slow:
            alpha = _j.wrap(math.atan2(dy, dx) - heading)
            ahead_ok = math.cos(alpha) > 0.0  # never back up: a point behind is reached by waiting
            k_cmd = _j.clip(2.0 * math.sin(alpha) / _j.maximum(dist, 0.05), -max_k, max_k)
            v_creep = _j.minimum(gg[_CREEP], 2.0 * dist * math.cos(alpha)) if ahead_ok else 0.0
            a_cmd = _j.clip(-kv * (ground_speed - v_creep), -max_a, max_a)
    throttle = throttle_for_acceleration_car(pp, a_cmd / ground_factor, pv)
    servo = servo_for_curvature_car(pp, k_cmd)
    # Standing reference and car within 1 cm: hold the brake rather than creep on noise.
    if not moving and abs(pv) < 0.02 and not slow:
        throttle = _j.clip(-0.5 * pv, -1.0, 1.0)  # stop_throttle
    return _j.clip(throttle, -1.0, 1.0), _j.clip(servo, -1.0, 1.0), ex, ey


@kernel(void(F1, F1, F1, F1, F1, F1, F3, F1, F2, F2, F2, F2, b1, F2W))
def _track_kernel(pp, gg, x, y, yaw, v, inputs, voltage, pos, vel, acc, ahead, has_ahead, out):
    """The tracker for every car (see ``TrajectoryTracker.control``); out (3, n): throttle, servo, error."""
    for i in range(x.shape[0]):
        out[0, i], out[1, i], ex, ey = _track_car(
            pp, gg, x[i], y[i], yaw[i], v[i], inputs, i, voltage[i], pos[i, 0], pos[i, 1], vel[i, 0], vel[i, 1],
            acc[i, 0], acc[i, 1], has_ahead, ahead[i, 0], ahead[i, 1])
        out[2, i] = math.hypot(ex, ey)



@njit
def _finite(a) -> bool:
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


@kernel(b1(F1, F1, F1, F1, F1))
def _finite_kernel(a, b, c, d, e):
    """Is every value of these five arrays finite? (``np.isfinite(...).all()`` of each, in one call)"""
    return _finite(a) and _finite(b) and _finite(c) and _finite(d) and _finite(e)


@kernel(b1(F1, F1))
def _finite2_kernel(a, b):
    """:func:`_finite_kernel` of two arrays."""
    return _finite(a) and _finite(b)


@kernel(i8(i8, i8, I1, I1, I1, I1, B2, I1, B1, I1, i8, F1, F1, F3, f8, B2W))
def _usable_kernel(t_now, timeout, direct_va, sc_va, path_va, traj_va, valid, deactivated, engaged, fix_age,
                   position_timeout, x, y, position, track_limit, ok):
    """ok (5, n): direct, speed-curvature, path, trajectory usable (a sample younger than the timeout; for a
    trajectory also a segment now and at the delay) and trajectory candidate (usable, none of the others).
    Returns the number of candidates :meth:`CommandStack._trajectory_faults` must look at: not deactivated
    and stale, taking over, or (within rounding, that method decides) too far from the reference."""
    attention = 0
    for i in range(x.shape[0]):
        d = direct_va[i] != NONE_NS and t_now - direct_va[i] < timeout
        s = sc_va[i] != NONE_NS and t_now - sc_va[i] < timeout
        p = path_va[i] != NONE_NS and t_now - path_va[i] < timeout
        t = traj_va[i] != NONE_NS and t_now - traj_va[i] < timeout and valid[i, 0] and valid[i, 1]
        cand = t and not d and not s and not p
        ok[0, i], ok[1, i], ok[2, i], ok[3, i], ok[4, i] = d, s, p, t, cand
        if cand and deactivated[i] == _NOT_DEACTIVATED:
            dist = math.hypot(x[i] - position[i, 0, 0], y[i] - position[i, 0, 1])
            if fix_age[i] > position_timeout or not engaged[i] or dist > track_limit * (1.0 - 1e-9):
                attention += 1
    return attention


@njit
def _finish(throttle, servo, outputs):
    """Inputs clipped to [-1, 1] and pushed into the inputs in flight (d, n, 2), oldest out."""
    d = outputs.shape[0]
    for i in range(throttle.shape[0]):
        throttle[i] = _j.clip(throttle[i], -1.0, 1.0)
        servo[i] = _j.clip(servo[i], -1.0, 1.0)
        if d:
            for k in range(d - 1):
                outputs[k, i, 0], outputs[k, i, 1] = outputs[k + 1, i, 0], outputs[k + 1, i, 1]
            outputs[d - 1, i, 0], outputs[d - 1, i, 1] = throttle[i], servo[i]


@kernel(void(F1W, F1W, F3W))
def _finish_kernel(throttle, servo, outputs):
    _finish(throttle, servo, outputs)


@kernel(i8(B2, I1, I1, I1W, F1W, B1W, F2, F1, F1, F1, F1, F1, F1, F1, b1, F3W, B2, F3, F3, F3, F1W, F1W, F1W))
def _control_kernel(ok, deactivated, prev_mode, mode, integral, engaged, direct, x, y, yaw, v, voltage, pp, gg,
                    compiled_tracker, outputs, valid, position, velocity, acceleration, throttle, servo,
                    tracking_error):
    """Mode per car (the first usable type; a deactivated trajectory is not), its integral reset on a change,
    and the inputs of the stopping, direct and trajectory cars (with ``compiled_tracker``, the default tracker
    on the reference at the delay). Returns the number of cars whose inputs are the caller's (speed-curvature,
    path-tracking, and without ``compiled_tracker`` trajectory cars), who then finishes (``_finish_kernel``);
    with none, the inputs are finished here."""
    others = 0
    for i in range(x.shape[0]):
        if ok[0, i]:
            md = _DIRECT
        elif ok[1, i]:
            md = _SPEED_CURVATURE
        elif ok[2, i]:
            md = _PATH_TRACKING
        elif ok[3, i] and deactivated[i] == _NOT_DEACTIVATED:
            md = _TRAJECTORY
        else:
            md = _STOP
        mode[i] = md
        if md != prev_mode[i]:
            integral[i] = 0.0
        engaged[i] = md == _TRAJECTORY
        throttle[i] = _j.clip(-0.5 * v[i], -1.0, 1.0)  # stop_throttle
        servo[i] = 0.0
        tracking_error[i] = np.nan
        if md == _DIRECT:
            throttle[i], servo[i] = direct[i, 0], direct[i, 1]
        elif md == _TRAJECTORY and not compiled_tracker:
            tracking_error[i] = math.hypot(x[i] - position[i, 0, 0], y[i] - position[i, 0, 1])
            others += 1
        elif md == _TRAJECTORY:
            ahx, ahy = (position[i, 2, 0], position[i, 2, 1]) if valid[i, 2] else (np.nan, np.nan)
            throttle[i], servo[i], _, _ = _track_car(
                pp, gg, x[i], y[i], yaw[i], v[i], outputs, i, voltage[i], position[i, 1, 0], position[i, 1, 1],
                velocity[i, 1, 0], velocity[i, 1, 1], acceleration[i, 1, 0], acceleration[i, 1, 1], True, ahx, ahy)
            tracking_error[i] = math.hypot(x[i] - position[i, 0, 0], y[i] - position[i, 0, 1])
        elif md != _STOP:
            others += 1
    if not others:
        _finish(throttle, servo, outputs)
    return others
