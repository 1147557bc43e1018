"""CommandStack.step in numpy (``old_step``, ``self`` = the stack): the reference for the compiled step
(``_usable_kernel``, ``_control_kernel``) of ``cpm_traffic.vehicle.command_stack``. The tracker, speed
control, path tracking and fault checks it calls are the package's.

This copy stays as it is: changing it changes what the equivalence tests guard.
"""

import numpy as np

from cpm_traffic.vehicle.command_stack import (
    CRAWL_LOOKAHEAD_NS, NONE_NS, _DIRECT, _NOT_DEACTIVATED, _PATH_TRACKING, _SPEED_CURVATURE, _STOP, _TRAJECTORY,
)
from cpm_traffic.vehicle.controllers import Reference, curvature_feedforward, speed_control, stop_throttle
from cpm_traffic.vehicle.dynamics import DT_NS, _clip

def old_step(self, t_now_ns: int, x, y, yaw, v, fix_age_ns, voltage):
    """One tick for every car: returns (throttle, servo, mode) arrays."""
    c, n = self.config, self.n
    self._t_last = t_now_ns
    self._release_pending(t_now_ns)
    usable = lambda va: (va != NONE_NS) & (t_now_ns - va < c.timeout_ns)  # noqa: E731
    direct_ok = usable(self.direct_va)
    sc_ok = usable(self.sc_va)
    path_ok = usable(self.path_va)
    traj_ok = usable(self.traj_va)

    # Trajectory: the reference now and when the new inputs start to act.
    delay_ns = self.params.delay_steps * DT_NS
    q = np.empty((n, 3), dtype=np.int64)
    q[:, 0] = t_now_ns
    q[:, 1] = t_now_ns + delay_ns
    q[:, 2] = t_now_ns + delay_ns + CRAWL_LOOKAHEAD_NS
    valid, sample = self.store.segment_at(q)
    traj_ok &= valid[:, 0] & valid[:, 1]
    self._trajectory_faults(t_now_ns, traj_ok & ~direct_ok & ~sc_ok & ~path_ok, x, y, yaw, fix_age_ns, sample)
    traj_ok &= self.deactivated == _NOT_DEACTIVATED

    # the first usable type in priority order (np.select, without its per-call overhead)
    mode = np.where(traj_ok, _TRAJECTORY, _STOP)
    mode[path_ok] = _PATH_TRACKING
    mode[sc_ok] = _SPEED_CURVATURE
    mode[direct_ok] = _DIRECT
    changed = mode != self.mode
    self.integral[changed] = 0.0
    self.engaged = (mode == _TRAJECTORY)
    self.mode = mode

    throttle = stop_throttle(v)
    servo = np.zeros(n)

    r = np.flatnonzero(mode == _DIRECT)
    if r.size:
        throttle[r], servo[r] = self.direct[r, 0], self.direct[r, 1]
    r = np.flatnonzero(mode == _SPEED_CURVATURE)
    if r.size:
        throttle[r], self.integral[r] = speed_control(self.sc[r, 0], v[r], self.integral[r])
        servo[r] = curvature_feedforward(self.sc[r, 1])
    r = np.flatnonzero(mode == _PATH_TRACKING)
    if r.size:
        throttle[r], servo[r] = self._path_control(r, x[r], y[r], yaw[r], v[r])
    r = np.flatnonzero(mode == _TRAJECTORY)
    self.tracking_error[:] = np.nan
    if r.size:
        if r.size == n:
            r = slice(None)  # the whole fleet (the common case): views instead of gathers
        ahead = np.where(valid[r, 2, None], sample.position[r, 2], np.nan)
        ref = Reference(sample.position[r, 1], sample.velocity[r, 1], sample.acceleration[r, 1], ahead)
        vr = voltage[r] if np.ndim(voltage) else np.full(x[r].size, float(voltage))
        throttle[r], servo[r], _ = self.tracker.control(x[r], y[r], yaw[r], v[r], self.outputs[:, r], vr, ref)
        self.tracking_error[r] = np.hypot(x[r] - sample.position[r, 0, 0], y[r] - sample.position[r, 0, 1])

    throttle = _clip(throttle, -1.0, 1.0)
    servo = _clip(servo, -1.0, 1.0)
    if self.outputs.shape[0]:
        self.outputs[:-1] = self.outputs[1:]  # shift in place, oldest out
        self.outputs[-1, :, 0], self.outputs[-1, :, 1] = throttle, servo
    return throttle, servo, mode
