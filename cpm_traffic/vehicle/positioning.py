"""Simulated indoor positioning and the car's own state estimate (reference section 6).

The lab's positioning system sees each car from the ceiling: fixes arrive
60 ms late, with uniform noise (+-2 mm on x and y, +-0.01 rad on yaw) and
about 5 % dropped. The car dead-reckons with odometry and IMU between fixes
and pulls its estimate towards each fix with gain 0.3, comparing the fix
with its own estimate from the time the fix was taken. Everything is a fleet
array; the noise comes from one seeded generator so runs repeat exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cpm_traffic.kernels.positioning import _correct_kernel, _fix_age_kernel, _observe_kernel, _predict_kernel
from cpm_traffic.vehicle.dynamics import DT_NS

NO_FIX_AGE_NS = 2**63 - 1


@dataclass(frozen=True)
class PositioningConfig:
    delay_steps: int = 3  #: 60 ms at 20 ms ticks
    drop_rate: float = 0.05
    noise_xy: float = 0.002  #: half-width of the uniform noise, m
    noise_yaw: float = 0.01  #: half-width of the uniform noise, rad
    fusion_gain: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop_rate <= 1.0:
            raise ValueError(f"positioning drop_rate = {self.drop_rate} is outside [0, 1]")
        if self.delay_steps < 0 or self.noise_xy < 0 or self.noise_yaw < 0:
            raise ValueError("positioning delay and noise must be >= 0")
        if not 0.0 < self.fusion_gain <= 1.0:
            raise ValueError(f"positioning fusion_gain = {self.fusion_gain} is outside (0, 1]")


NOISELESS = PositioningConfig(drop_rate=0.0, noise_xy=0.0, noise_yaw=0.0)


def wrap(angle):
    """Angle wrapped to [-pi, pi)."""
    return np.mod(np.asarray(angle) + np.pi, 2 * np.pi) - np.pi


class Positioning:
    """The positioning system: a delay line of noisy, sometimes dropped fixes."""

    #: Ticks of random numbers taken from the generator in one call. Each tick uses 3 n
    #: uniform noise values, then n drop draws: the same numbers in the same order as one
    #: ``uniform((n, 3))`` and one ``random(n)`` call per tick (``uniform(-1, 1)`` is
    #: ``-1 + 2 u`` of the same doubles ``u``), so runs repeat exactly as before.
    DRAW_TICKS = 50

    def __init__(self, n: int, config: PositioningConfig, rng: np.random.Generator):
        self.config = config
        self.n = n
        self.rng = rng
        d = config.delay_steps
        # ring buffers of the last d + 1 pictures; slot _head is the newest
        self._line = np.zeros((d + 1, n, 3))
        self._valid = np.zeros((d + 1, n), dtype=bool)
        self._stamp = np.zeros(d + 1, dtype=np.int64)
        self._head = d
        self._scale = np.array([config.noise_xy, config.noise_xy, config.noise_yaw])
        self._noise = self._kept = None
        self._drawn = 0  # ticks left in _noise / _kept
        #: Cars the positioning system cannot see (a covered marker, a test of the 3 s rule).
        self.blind = np.zeros(n, dtype=bool)

    def _draw(self) -> None:
        k, n = self.DRAW_TICKS, self.n
        u = self.rng.random((k, 4 * n))
        noise = u[:, : 3 * n] * 2.0
        noise -= 1.0
        noise = noise.reshape(k, n, 3)
        noise *= self._scale
        self._noise = noise
        self._kept = u[:, 3 * n :] >= self.config.drop_rate
        self._drawn = k

    def observe(self, t_ns: int, x, y, yaw) -> tuple[np.ndarray, np.ndarray, int]:
        """Take this tick's picture of the true poses; return the fixes arriving now.

        Returns (valid mask, poses (n, 3), stamp_ns of the picture they come from).
        """
        k, h, o, full = self._advance(t_ns)
        _observe_kernel(np.asarray(x, dtype=float), np.asarray(y, dtype=float), np.asarray(yaw, dtype=float),
                        self._noise[k], self._kept[k], self.blind, self._line[h], self._valid[h])
        if not full:
            return np.zeros(self.n, dtype=bool), self._line[o].copy(), int(self._stamp[o])
        return self._valid[o].copy(), self._line[o].copy(), int(self._stamp[o])

    def _advance(self, t_ns: int) -> tuple[int, int, int, bool]:
        """The bookkeeping of a tick's picture (``observe``; the fused tick takes the picture in its
        kernel): returns (row k of the draw, slot h this picture goes to, slot o of the fixes
        arriving, whether the delay line is full: not yet at the start of a run)."""
        if not self._drawn:
            self._draw()
        k = self.DRAW_TICKS - self._drawn
        self._drawn -= 1
        slots = self._stamp.size
        h = self._head = (self._head + 1) % slots
        self._stamp[h] = t_ns
        o = (h + 1) % slots  # the oldest picture: taken delay_steps ticks ago
        return k, h, o, t_ns - self._stamp[o] == self.config.delay_steps * DT_NS


class StateEstimator:
    """The car's pose and speed estimate: odometry + IMU dead reckoning fused with fixes."""

    def __init__(self, n: int, config: PositioningConfig):
        self.config = config
        self.n = n
        self.x = np.zeros(n)
        self.y = np.zeros(n)
        self.yaw = np.zeros(n)
        self.v = np.zeros(n)
        self.last_fix_ns = np.full(n, -1, dtype=np.int64)
        self.initialised = np.zeros(n, dtype=bool)
        d = config.delay_steps
        self._hist = np.zeros((d + 1, n, 3))  # ring of the estimates of this and the last d ticks
        self._head = d  # slot of this tick's estimate; the next slot holds the oldest

    def reset(self, rows, x, y, yaw) -> None:
        """Start the estimate at a known pose (the car was placed there)."""
        self.x[rows], self.y[rows], self.yaw[rows] = x, y, yaw
        self.v[rows] = 0.0
        self._hist[:, rows, 0], self._hist[:, rows, 1], self._hist[:, rows, 2] = x, y, yaw
        self.initialised[rows] = True

    def predict(self, speed, yaw_rate) -> None:
        """Dead-reckon one tick with the odometer speed and the IMU yaw rate."""
        n = self.n
        speed = np.asarray(speed, dtype=float)
        yaw_rate = np.asarray(yaw_rate, dtype=float)
        if speed.shape != (n,):
            speed = np.broadcast_to(speed, (n,)).copy()
        if yaw_rate.shape != (n,):
            yaw_rate = np.broadcast_to(yaw_rate, (n,)).copy()
        self._advance()
        self.v, yaw = np.empty((2, n))  # new arrays (callers may hold the previous tick's)
        _predict_kernel(speed, yaw_rate, self.x, self.y, self.yaw, self.v, yaw, self._hist, self._head)
        self.yaw = yaw

    def _advance(self) -> int:
        """The ring slot of this tick's estimate (``predict``; the fused tick predicts in its kernel)."""
        self._head = (self._head + 1) % self._hist.shape[0]
        return self._head

    def correct(self, valid, fixes, stamp_ns: int) -> None:
        """Pull the estimate towards the fixes, each compared with the estimate of its time.

        Call after :meth:`predict`. The correction shifts the remembered past
        estimates too, so a later fix is not compared with an estimate that
        an earlier fix already corrected. The first fix of a car places its estimate.
        """
        _correct_kernel(np.asarray(valid, dtype=np.bool_), np.asarray(fixes, dtype=float), int(stamp_ns),
                        self.config.fusion_gain, self.x, self.y, self.yaw, self._hist, self._head, self.initialised,
                        self.last_fix_ns)

    def fix_age_ns(self, t_now_ns: int) -> np.ndarray:
        """Age of the newest fix the car used (huge where it never had one)."""
        last = self.last_fix_ns
        if type(t_now_ns) is int and -(2**63) <= t_now_ns < 2**63 and last.dtype == np.int64 and last.ndim == 1:
            out = np.empty(last.shape[0], dtype=np.int64)  # (the tick's call: one compiled loop)
            _fix_age_kernel(last, t_now_ns, NO_FIX_AGE_NS, out)
            return out
        return np.where(last < 0, NO_FIX_AGE_NS, t_now_ns - last)


