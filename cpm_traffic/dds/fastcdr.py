"""VehicleState as a fixed XCDR1 record, decoded and encoded with numpy.

A final struct of fixed-size fields has one byte layout on the wire, so a
batch of ``vehicleState`` samples decodes as one numpy array: about 1 us a
sample instead of ~40 us for the generic deserialiser, which is what lets
one Python process follow 200 cars at 50 Hz. The checks of
``messages.VehicleState`` are applied vectorised; a sample failing them (or
not little-endian XCDR1) goes through the generic path for its error text.
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.vehicle import messages as m

ENCAPSULATION_LE = b"\x00\x01\x00\x00"  #: CDR_LE (XCDR1), no options
_FLOATS = ("odometer_distance", "imu_acceleration_forward", "imu_acceleration_left", "imu_acceleration_up",
           "imu_yaw", "imu_yaw_rate", "speed", "battery_voltage", "motor_current", "motor_throttle", "steering_servo")
#: XCDR1 aligns 8-byte members to 8 (counted from the end of the encapsulation header).
STATE_DTYPE = np.dtype({
    "names": ["vehicle_id", "create_ns", "valid_after_ns", "x", "y", "yaw", "IPS_update_age_nanoseconds",
              *_FLOATS, "is_real"],
    "formats": ["u1", "<u8", "<u8", "<f8", "<f8", "<f8", "<u8", *["<f8"] * len(_FLOATS), "u1"],
    "offsets": [0, 8, 16, 24, 32, 40, 48, *range(56, 56 + 8 * len(_FLOATS), 8), 144],
    "itemsize": 145,
})
STATE_BYTES = 4 + STATE_DTYPE.itemsize  #: 149, padded to 152 by writers


def decode_states(samples: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """(records, ok) for serialised VehicleState samples; ``ok`` False = use the generic path."""
    n = len(samples)
    buf = np.zeros(n, dtype=STATE_DTYPE)
    ok = np.zeros(n, dtype=bool)
    raw = bytearray(n * STATE_DTYPE.itemsize)
    for i, s in enumerate(samples):
        if len(s) >= STATE_BYTES and s[:2] == ENCAPSULATION_LE[:2]:
            raw[i * 145 : (i + 1) * 145] = s[4:STATE_BYTES]
            ok[i] = True
    if n:
        buf = np.frombuffer(bytes(raw), dtype=STATE_DTYPE).copy()
        f = np.stack([buf[k] for k in ("x", "y", "yaw", *_FLOATS)], -1)
        ok &= np.isfinite(f).all(axis=1)
        ok &= (np.abs(buf["motor_throttle"]) <= 1.0) & (np.abs(buf["steering_servo"]) <= 1.0)
        ok &= buf["is_real"] <= 1
    return buf, ok


def encode_states(records: np.ndarray) -> list[bytes]:
    """Serialised samples (padded to 4 bytes, as Cyclone's writers do) for a records array."""
    records = np.ascontiguousarray(records, dtype=STATE_DTYPE)
    body = records.tobytes()
    size = STATE_DTYPE.itemsize
    pad = b"\0" * 3
    return [ENCAPSULATION_LE + body[i * size : (i + 1) * size] + pad for i in range(records.size)]


def record_of(state: m.VehicleState) -> np.ndarray:
    """One record from a message object (tests, and building a farm's template)."""
    r = np.zeros((), dtype=STATE_DTYPE)
    r["vehicle_id"] = state.vehicle_id
    r["create_ns"] = state.header.create_stamp.nanoseconds
    r["valid_after_ns"] = state.header.valid_after_stamp.nanoseconds
    r["x"], r["y"], r["yaw"] = state.pose.x, state.pose.y, state.pose.yaw
    r["IPS_update_age_nanoseconds"] = state.IPS_update_age_nanoseconds
    for k in _FLOATS:
        r[k] = getattr(state, k)
    r["is_real"] = state.is_real
    return r
