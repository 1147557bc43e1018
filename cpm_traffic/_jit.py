"""Compiled per-tick kernels: the numba decorator and scalar helpers with numpy's semantics.

At a fleet of 20 cars a numpy call costs ~1 µs whatever it computes, and a tick was ~300 of
them; the kernels loop over the cars instead, in one compiled call per stage.

- ``njit``: ``numba.njit(cache=True)``, no fastmath (IEEE order of operations as written, so
  a kernel repeats its results exactly run after run). Compiled code is cached beside the
  sources (``__pycache__``), so only the first process after a change compiles.
- The helpers reproduce the numpy ufuncs the vectorised code used, element by element
  (NaN propagation of ``maximum``/``minimum``/``clip``, ``sign(0) == 0``, ``np.mod``'s
  floor-modulo for :func:`wrap`). Arithmetic is in the same order as the numpy code, so
  only the transcendental functions can differ: numpy may use its own SIMD versions of
  atan2, hypot, pow, sinh (AVX-512 builds), the kernels call the C library's. Results
  agree within a few ulp.
"""

from __future__ import annotations

import math

import numba

__all__ = ["njit", "clip", "maximum", "minimum", "sign", "wrap", "nan_to_num"]

TWO_PI = 2 * math.pi
PI = math.pi
_FLOAT_MAX = 1.7976931348623157e308


def njit(fn):
    """``numba.njit(cache=True)``: compiled on first call, cached on disk, no fastmath."""
    return numba.njit(cache=True, nogil=True)(fn)


@njit
def maximum(a, b):
    """np.maximum of two floats (NaN propagates)."""
    return a if (a >= b or a != a) else b


@njit
def minimum(a, b):
    """np.minimum of two floats (NaN propagates)."""
    return a if (a <= b or a != a) else b


@njit
def clip(x, lo, hi):
    """The clip ufunc: minimum(maximum(x, lo), hi), NaN x stays NaN."""
    if x != x:
        return x
    t = x if x > lo else lo
    return t if t < hi else hi


@njit
def sign(x):
    """np.sign of a float: -1, 0 (also for -0.0), 1, NaN for NaN."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return x


@njit
def wrap(a):
    """Angle wrapped to [-pi, pi): np.mod(a + pi, 2 pi) - pi (floor modulo, as np.mod)."""
    return (a + PI) % TWO_PI - PI


@njit
def nan_to_num(x):
    """np.nan_to_num of a float: NaN -> 0, +-inf -> +-largest float."""
    if x != x:
        return 0.0
    if x == math.inf:
        return _FLOAT_MAX
    if x == -math.inf:
        return -_FLOAT_MAX
    return x
