"""Array comparisons shared by the tests: the same bits, or equal within a relative tolerance.

``same`` is what "bit for bit" means in the fast-path and kernel tests (shape, dtype and bytes,
so -0.0 differs from 0.0 and NaN payloads count); ``close`` is for code that calls the C
library's atan2, pow, sinh where numpy may use its own SIMD versions.
"""

import numpy as np


def same(a, b) -> bool:
    """True if ``a`` and ``b`` have the same shape, dtype and bytes."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def close(a, b, rtol=1e-12) -> bool:
    """Equal within ``rtol`` relative to the larger magnitude (NaN where the other is NaN); same shape, dtype."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind != "f":
        return same(a, b)
    scale = np.maximum(np.abs(a), np.abs(b))
    with np.errstate(invalid="ignore"):
        ok = (a == b) | (np.abs(a - b) <= rtol * scale) | (np.isnan(a) & np.isnan(b))
    return bool(ok.all())
