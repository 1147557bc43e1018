"""The intersection manager's request test reading SUMO's acceleration on every call: the reference for
``cpm_traffic.traffic.intersection_manager._asks``, which reads it only when the answer depends on it.

This copy stays as it is: changing it changes what the equivalence tests guard.
"""


def old_asks(gap, v, b, act, dt, horizon, accel):
    """The request test as it was: the acceleration always read."""
    v1, reach = v, 0.0
    if act > dt:
        a = max(accel, 0.0)
        v1, reach = v + a * act, v * act + a * act * act / 2
    return gap <= reach + v1 * v1 / (2 * b) + horizon + v1 * dt
