"""Every message type built with each field replaced by awkward values: the outcomes as text.

The same cases run in two interpreters (with and without Cyclone DDS) must give the same
outcomes: the stand-in base of ``cpm_traffic.vehicle.idl`` must not change what construction
accepts, rejects, or how it names the problem. ``python -m tests.support.message_cases``
prints the outcomes as JSON; with ``--serve`` it answers cases sent as JSON lines.
"""

from __future__ import annotations

import json
import math
import sys

from cpm_traffic.vehicle import messages as m

#: numbers at and beyond every bound the checks know, and values of the wrong type
SPECIAL = (math.nan, math.inf, -math.inf, 0, 1, -1, 0.5, 1.0, -1.0, 1.0000001, -1.0000001, 255, 256,
           -(2**31) - 1, 2**31 - 1, 2**31, 2**63, 2**64 - 1, 2**64, 10**400, 1e308, True, "1", None, [])
STRINGS = ("", "car 3", "a" * 255, "a" * 256, "nul\x00", "\ud800", "ünï")


def _defaults() -> dict[str, dict]:
    ts = m.TimeStamp(5)
    head = m.Header(ts, m.TimeStamp(7))
    pose = m.Pose2D(1.0, 2.0, 0.1)
    state = dict(vehicle_id=3, header=head, pose=pose, IPS_update_age_nanoseconds=1, odometer_distance=0.0,
                 imu_acceleration_forward=0.0, imu_acceleration_left=0.0, imu_acceleration_up=9.8, imu_yaw=0.1,
                 imu_yaw_rate=0.0, speed=0.5, battery_voltage=7.4, motor_current=0.2, motor_throttle=0.3,
                 steering_servo=-0.2, is_real=False)
    point = m.TrajectoryPoint(ts, 1.0, 2.0, 0.5, 0.0)
    return {
        "TimeStamp": dict(nanoseconds=5),
        "Header": dict(create_stamp=ts, valid_after_stamp=ts),
        "Pose2D": dict(x=1.0, y=2.0, yaw=0.1),
        "TrajectoryPoint": dict(t=ts, px=1.0, py=2.0, vx=0.5, vy=0.0),
        "VehicleCommandTrajectory": dict(vehicle_id=3, header=head, trajectory_points=[point, point]),
        "PathPoint": dict(pose=pose, s=0.0),
        "VehicleCommandPathTracking": dict(vehicle_id=3, header=head, path=[m.PathPoint(pose, 0.0)], speed=0.5),
        "VehicleCommandDirect": dict(vehicle_id=3, header=head, motor_throttle=0.2, steering_servo=0.1),
        "VehicleCommandSpeedCurvature": dict(vehicle_id=3, header=head, speed=0.5, curvature=0.1),
        "VehicleState": state,
        "VehicleObservation": dict(vehicle_id=3, header=head, pose=pose),
        "VehicleStateList": dict(t_now=5, period_ms=20, state_list=[m.VehicleState(**state)],
                                 vehicle_observation_list=[], active_vehicle_ids=[3, 4]),
        "SystemTrigger": dict(next_start=ts),
        "ReadyStatus": dict(source_id="car 3", next_start_stamp=ts),
        "StopRequest": dict(vehicle_id=3),
    }


def cases():
    """(type name, field, value) for every field of every type and every value to try there."""
    defaults = _defaults()
    for name, kwargs in defaults.items():
        yield name, None, None
        for field, good in kwargs.items():
            if isinstance(good, list):
                item = good[0] if good else m.VehicleObservation(3, defaults["VehicleObservation"]["header"],
                                                                 defaults["VehicleObservation"]["pose"])
                values = (item, [item] * 101, [item] * 100, [item, 1.0], (item,), [math.nan], [2**31], [True])
            elif isinstance(good, str):
                values = STRINGS
            else:
                values = SPECIAL
            for value in values:
                yield name, field, value


def outcome(name: str, field: str | None, value) -> str:
    kwargs = dict(_defaults()[name])
    if field is not None:
        kwargs[field] = value
    try:
        msg = getattr(m, name)(**kwargs)
        m.check(msg)
    except Exception as exc:  # the type and the text are what is compared
        return f"{type(exc).__name__}: {exc}"
    return f"ok: {msg!r}"


def outcomes() -> list[str]:
    return [outcome(*case) for case in cases()]


def numeric_fields() -> list[tuple[str, str]]:
    """(type name, field) of every number field (int, float or bool) of every type."""
    return [(name, field) for name, kwargs in _defaults().items() for field, good in kwargs.items()
            if isinstance(good, (int, float))]


def serve() -> None:
    """Answer JSON lines ``[type name, field, value]`` on stdin with the outcome as a JSON line."""
    for line in sys.stdin:
        print(json.dumps(outcome(*json.loads(line))), flush=True)


if __name__ == "__main__":
    serve() if sys.argv[1:] == ["--serve"] else print(json.dumps(outcomes()))
