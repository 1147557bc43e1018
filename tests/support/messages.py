"""The lab's message types as the reference (section 1) lists them: type names and fields, in order."""

REFERENCE_FIELDS = {
    "TimeStamp": ["nanoseconds"],
    "Header": ["create_stamp", "valid_after_stamp"],
    "Pose2D": ["x", "y", "yaw"],
    "TrajectoryPoint": ["t", "px", "py", "vx", "vy"],
    "VehicleCommandTrajectory": ["vehicle_id", "header", "trajectory_points"],
    "PathPoint": ["pose", "s"],
    "VehicleCommandPathTracking": ["vehicle_id", "header", "path", "speed"],
    "VehicleCommandDirect": ["vehicle_id", "header", "motor_throttle", "steering_servo"],
    "VehicleCommandSpeedCurvature": ["vehicle_id", "header", "speed", "curvature"],
    "VehicleState": [
        "vehicle_id", "header", "pose", "IPS_update_age_nanoseconds", "odometer_distance",
        "imu_acceleration_forward", "imu_acceleration_left", "imu_acceleration_up", "imu_yaw",
        "imu_yaw_rate", "speed", "battery_voltage", "motor_current", "motor_throttle", "steering_servo", "is_real",
    ],
    "VehicleObservation": ["vehicle_id", "header", "pose"],
    "VehicleStateList": ["t_now", "period_ms", "state_list", "vehicle_observation_list", "active_vehicle_ids"],
    "SystemTrigger": ["next_start"],
    "ReadyStatus": ["source_id", "next_start_stamp"],
    "StopRequest": ["vehicle_id"],
}
