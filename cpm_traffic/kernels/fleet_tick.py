"""The fleet's 20 ms tick in one compiled call (``vehicle/fleet.py``, ``SimulatedFleet.tick``).

At a fleet of 20 cars the tick's arithmetic is a few microseconds; a dozen kernel calls from Python,
each with its dispatch, argument unboxing and the numpy glue between them, cost more. This kernel
calls the same kernels in the same order from compiled code (so the same operations on the same
values: the same bits), for the common tick: every car stopped, under a Direct command or in
trajectory mode with the compiled tracker, nothing for the command stack's Python to decide.

It always runs the positioning stages (the picture, dead reckoning, fusion of fixes, fix ages);
then, before the command stack changes anything, it returns a code naming what the tick needs
the command stack's own ``step`` for, and the caller runs the rest of the tick as it is written
there: a car whose state is not finite, a trajectory candidate to check (take-over, stale fix,
tracking error), or a car under a speed-curvature or path command.
"""

from __future__ import annotations

import math

import numpy as np

from cpm_traffic.kernels.control import _control_kernel, _finite2_kernel, _finite_kernel, _usable_kernel
from cpm_traffic.kernels.dynamics import _step_kernel
from cpm_traffic.kernels.jit import B1, B1W, B2, B2W, F1, F1W, F2, F2W, F3, F3W, I1, I1W, I2, I2W, b1, f8, i8, kernel
from cpm_traffic.kernels.positioning import _correct_kernel, _fix_age_kernel, _observe_kernel, _predict_kernel
from cpm_traffic.kernels.trajectory_store import _locate_kernel, _sample_kernel

#: What :func:`_tick_kernel` returns: the whole tick done, or (positioning done) why the command
#: stack's ``step`` and the dynamics' ``step`` must finish it.
TICK_DONE, TICK_STACK, TICK_NOT_FINITE, TICK_ATTENTION, TICK_OTHER_MODE = range(5)


@kernel(i8(
    # positioning: true yaw, noise and drops of the draw (row k), blind cars, the delay line
    F1, F3, B2, i8, B1, F3W, B2W, i8, i8, b1, i8, f8,
    # estimate: odometer speed and IMU yaw rate (the dynamics'), its pose, ring of estimates, fixes
    F1, F1, F1W, F1W, F1, F3W, i8, B1W, I1W, i8,
    # command stack: whether it may run here, now, query offsets, trajectory store, hint
    b1, i8, i8, i8, I2, I1, F2, I2, b1, I2W,
    # command stack: types in force, deactivation, engagement, limits, modes, controller state
    i8, I1, I1, I1, I1, I1, B1W, i8, f8, I1, I1W, F1W, F2, F1, F1, F1, F3W, F1W,
    # dynamics: parameters, inputs in flight, applied inputs, position, odometer
    F1, F3W, F2W, F1W, F1W, F1W,
    # this tick's new arrays: (8, n) rows and fix ages
    F2W, I1W))
def _tick_kernel(yaw, noise, kept, k, blind, line, seen, h, o, full, stamp_o, fusion_gain,
                 speed, yaw_rate, est_x, est_y, est_yaw, hist, head, initialised, last_fix, no_fix,
                 stack_ok, t_now, delay_ns, ahead_ns, store_t, count, coef, hint, use_hint, start,
                 timeout, direct_va, sc_va, path_va, traj_va, deactivated, engaged, position_timeout, track_limit,
                 prev_mode, mode, integral, direct, voltage, pp_tracker, gains, outputs, tracking_error,
                 pp, pending, applied, dyn_x, dyn_y, odometer,
                 rows, fix_age):
    """One tick of every car; returns a ``TICK_*`` code.

    ``rows`` (8, n), written: the estimate's speed and yaw, throttle, servo, the dynamics' yaw,
    speed, forward acceleration and yaw rate. Positioning: this tick's picture goes into slot
    ``h`` of ``line``/``seen``, the fixes arriving are slot ``o`` (none unless ``full``), taken at
    ``stamp_o``. ``dyn_x``, ``dyn_y``, ``yaw``, ``speed``: the true pose and speed (the dynamics';
    pictured, then advanced). ``hint``: the store's hint, or ``start`` itself if not ``use_hint``.
    """
    n = dyn_x.shape[0]
    _observe_kernel(dyn_x, dyn_y, yaw, noise[k], kept[k], blind, line[h], seen[h])
    est_v, est_yaw_new = rows[0], rows[1]
    _predict_kernel(speed, yaw_rate, est_x, est_y, est_yaw, est_v, est_yaw_new, hist, head)
    arriving = np.zeros(n, dtype=np.bool_)  # a delay line not yet full at the start of a run: none
    if full:
        arriving[:] = seen[o]
    _correct_kernel(arriving, line[o], stamp_o, fusion_gain, est_x, est_y, est_yaw_new, hist, head, initialised,
                    last_fix)
    _fix_age_kernel(last_fix, t_now, no_fix, fix_age)
    if not stack_ok:
        return TICK_STACK

    # the reference now, when the new inputs act, and the crawl's look ahead
    q = np.empty((n, 3), dtype=np.int64)
    for i in range(n):
        q[i, 0] = t_now
        q[i, 1] = delay_ns + t_now
        q[i, 2] = ahead_ns + t_now
    valid = np.empty((n, 3), dtype=np.bool_)
    _locate_kernel(store_t, count, q, hint, use_hint, start, valid)
    out = np.empty((4, 2, n * 3))
    _sample_kernel(store_t, coef, q, start, valid, out)
    position, velocity, acceleration = np.empty((n, 3, 2)), np.empty((n, 3, 2)), np.empty((n, 3, 2))
    for i in range(n):
        for c in range(3):
            for a in range(2):
                position[i, c, a] = out[0, a, i * 3 + c]
                velocity[i, c, a] = out[1, a, i * 3 + c]
                acceleration[i, c, a] = out[2, a, i * 3 + c]
    if not _finite_kernel(est_x, est_y, est_yaw_new, est_v, voltage):
        return TICK_NOT_FINITE
    ok = np.empty((5, n), dtype=np.bool_)
    if _usable_kernel(t_now, timeout, direct_va, sc_va, path_va, traj_va, valid, deactivated, engaged, fix_age,
                      position_timeout, est_x, est_y, position, track_limit, ok):
        return TICK_ATTENTION
    for i in range(n):
        if not ok[0, i] and (ok[1, i] or ok[2, i]):
            return TICK_OTHER_MODE

    throttle, servo = rows[2], rows[3]
    _control_kernel(ok, deactivated, prev_mode, mode, integral, engaged, direct, est_x, est_y, est_yaw_new, est_v,
                    voltage, pp_tracker, gains, True, outputs, valid, position, velocity, acceleration, throttle,
                    servo, tracking_error)
    if not _finite2_kernel(throttle, servo):  # a tracker's NaN: brake, centre
        d = outputs.shape[0]
        for i in range(n):
            if not (math.isfinite(throttle[i]) and math.isfinite(servo[i])):
                throttle[i], servo[i] = 0.0, 0.0
                if d:
                    outputs[d - 1, i, 0], outputs[d - 1, i, 1] = 0.0, 0.0
    _step_kernel(pp, pending, applied, throttle, servo, dyn_x, dyn_y, yaw, speed, odometer, voltage, rows[4], rows[5],
                 rows[6], rows[7])
    return TICK_DONE
