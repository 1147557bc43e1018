"""Compiled kernels of the simulated positioning system and the car's state estimate
(``vehicle/positioning.py``): the picture of a tick, dead reckoning, fusion of fixes."""

from __future__ import annotations

import math

from cpm_traffic.kernels import jit as _j
from cpm_traffic.kernels.dynamics import DT
from cpm_traffic.kernels.jit import B1, B1W, F1, F1W, F2, F2W, F3W, I1, I1W, f8, i8, kernel, void


@kernel(void(F1, F1, F1, F2, B1, B1, F2W, B1W))
def _observe_kernel(x, y, yaw, noise, kept, blind, line, valid):
    """This tick's picture into a ring slot: true pose plus noise (yaw wrapped), kept and not blind."""
    for i in range(x.shape[0]):
        line[i, 0] = x[i] + noise[i, 0]
        line[i, 1] = y[i] + noise[i, 1]
        line[i, 2] = _j.wrap(yaw[i] + noise[i, 2])
        valid[i] = kept[i] and not blind[i]


@kernel(void(F1, F1, F1W, F1W, F1, F1W, F1W, F3W, i8))
def _predict_kernel(speed, yaw_rate, x, y, yaw, v_out, yaw_out, hist, head):
    """Dead reckoning of every car; this tick's estimate into ring slot ``head``."""
    for i in range(x.shape[0]):
        v = speed[i]
        v_out[i] = v
        x[i] += v * math.cos(yaw[i]) * DT
        y[i] += v * math.sin(yaw[i]) * DT
        yaw_out[i] = _j.wrap(yaw[i] + yaw_rate[i] * DT)
        hist[head, i, 0], hist[head, i, 1], hist[head, i, 2] = x[i], y[i], yaw_out[i]


@kernel(void(B1, F2, i8, f8, F1W, F1W, F1W, F3W, i8, B1W, I1W))
def _correct_kernel(valid, fixes, stamp_ns, gain, x, y, yaw, hist, head, initialised, last_fix_ns):
    """Fusion of the arriving fixes: each against the estimate of its time (the ring's oldest slot)."""
    slots = hist.shape[0]
    past = (head + 1) % slots
    for i in range(x.shape[0]):
        if not valid[i]:
            continue
        if not initialised[i]:  # the first fix places the estimate
            x[i], y[i], yaw[i] = fixes[i, 0], fixes[i, 1], fixes[i, 2]
            for k in range(slots):
                hist[k, i, 0], hist[k, i, 1], hist[k, i, 2] = x[i], y[i], yaw[i]
            initialised[i] = True
        else:
            dx = (fixes[i, 0] - hist[past, i, 0]) * gain
            dy = (fixes[i, 1] - hist[past, i, 1]) * gain
            dyaw = _j.wrap(fixes[i, 2] - hist[past, i, 2]) * gain
            x[i] += dx
            y[i] += dy
            yaw[i] = _j.wrap(yaw[i] + dyaw)
            for k in range(slots):
                hist[k, i, 0] += dx
                hist[k, i, 1] += dy
                hist[k, i, 2] = _j.wrap(hist[k, i, 2] + dyaw)
        last_fix_ns[i] = stamp_ns


@kernel(void(I1, i8, i8, I1W))
def _fix_age_kernel(last_fix, t_now, no_fix, out):
    """``StateEstimator.fix_age_ns``: ``np.where(last_fix < 0, no_fix, t_now - last_fix)`` (int64, wrapping as numpy's)."""
    for i in range(last_fix.shape[0]):
        out[i] = no_fix if last_fix[i] < 0 else t_now - last_fix[i]
