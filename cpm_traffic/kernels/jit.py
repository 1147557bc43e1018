"""Compiled per-tick kernels: the numba decorator and scalar helpers with numpy's semantics.

At a fleet of 20 cars a numpy call costs ~1 µs whatever it computes, and a tick in numpy would be
~300 of them; the kernels loop over the cars instead, in one compiled call per stage.

- ``kernel(signature)``: ``numba.njit(signature, cache=True)`` for the kernels called from
  Python (one compiled version each, loaded at import); ``njit`` for the scalar helpers they
  call. No fastmath: IEEE operations in the order written, so a kernel repeats its results
  exactly run after run. Compiled code is cached on disk (the user's cache directory or
  ``NUMBA_CACHE_DIR``, see :func:`_cache_dir`), so only the first process after a change compiles.
- The helpers reproduce the numpy ufuncs the vectorised code used, element by element
  (NaN propagation of ``maximum``/``minimum``/``clip``, ``sign(0) == 0``, ``np.mod``'s
  floor-modulo for :func:`wrap`). Arithmetic is in the same order as the numpy code, so
  only the transcendental functions can differ: numpy may use its own SIMD versions of
  atan2, hypot, pow, sinh (AVX-512 builds), the kernels call the C library's. Results
  agree within a few ulp.
"""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path

import numba
from numba import types

__all__ = ["njit", "kernel", "clip", "maximum", "minimum", "sign", "wrap", "nan_to_num"]

def _kernel_sources() -> list[Path]:
    """The files that compile kernels: every module of this folder.

    Numba checks only the file that defines a cached function, not the helpers and constants it
    uses from other files; so the cache lives in a directory named by a hash of all of them, and
    an edit of any recompiles every kernel (~6 s once) instead of leaving a kernel with a stale
    helper. Every kernel, every helper it calls and every global it reads is defined in this
    folder (``tests/kernels/test_kernel_sources.py`` checks it), so these files are all there is.
    """
    return sorted(Path(__file__).resolve().parent.glob("*.py"))


def _cache_dir() -> str:
    """Where compiled kernels are kept: the user's cache, never the installed package (which may
    be read-only): ``$XDG_CACHE_HOME/cpm_traffic`` or ``~/.cache/cpm_traffic``."""
    h = hashlib.sha256()
    for path in _kernel_sources():
        h.update(path.name.encode())
        h.update(path.read_bytes())
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cpm_traffic"
    return str(root / f"numba-{numba.__version__}-{h.hexdigest()[:16]}")


if not os.environ.get("NUMBA_CACHE_DIR"):  # a directory the user chose is used as it is
    numba.config.CACHE_DIR = _cache_dir()

TWO_PI = 2 * math.pi
PI = math.pi
_FLOAT_MAX = 1.7976931348623157e308


def njit(fn):
    """``numba.njit(cache=True)`` for the scalar helpers: compiled with the kernels that call them."""
    return numba.njit(cache=True, nogil=True)(fn)


def _array(dtype, ndim, writeable):
    return types.Array(dtype, ndim, "A", readonly=not writeable)


# Argument types of the kernels: any layout (views need no copy), inputs read-only (so read-only
# arrays are taken too), outputs writeable (suffix W).
F1, F2, F3 = (_array(types.float64, d, False) for d in (1, 2, 3))
F1W, F2W, F3W = (_array(types.float64, d, True) for d in (1, 2, 3))
I1, I2 = (_array(types.int64, d, False) for d in (1, 2))
I1W, I2W = (_array(types.int64, d, True) for d in (1, 2))
B1, B2 = (_array(types.boolean, d, False) for d in (1, 2))
B1W, B2W = (_array(types.boolean, d, True) for d in (1, 2))
f8, i8, b1, void = types.float64, types.int64, types.boolean, types.void


def kernel(signature):
    """A kernel called from Python: ``numba.njit(signature, cache=True)``, one compiled version.

    With its signature given it is compiled (or loaded from the disk cache) at import, never
    again for other argument types (arguments convert to the signature's types or are refused).
    """
    return numba.njit(signature, cache=True, nogil=True)


@njit
def search_left(a, x):
    """np.searchsorted(a, x) (side "left") in an ascending 1-D array: the first index with a[i] >= x."""
    lo, hi = 0, a.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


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
