"""The scalar helpers of the compiled kernels (``cpm_traffic.kernels.jit``: maximum, minimum, clip,
sign, nan_to_num, wrap) give numpy's values on the edge cases: infinities, NaN, signed zeros."""

import math

import numpy as np

from cpm_traffic.vehicle.controllers import wrap
from tests.support.arrays import same


def test_kernel_helpers_follow_numpy():
    from cpm_traffic.kernels import jit as J

    vals = [-np.inf, -7.0, -math.pi, -1.0, -0.0, 0.0, 0.3, 1.0, math.pi, 3 * math.pi, 1e300, np.inf, np.nan]
    for a in vals:
        for b in vals:
            for got, ref in ((J.maximum(a, b), np.maximum(a, b)), (J.minimum(a, b), np.minimum(a, b))):
                # value and NaN; numpy itself returns either zero of a (-0.0, 0.0) tie, depending on its loop
                assert got == ref or (np.isnan(got) and np.isnan(ref)), (a, b)
        assert same(np.float64(J.clip(a, -1.0, 1.0)), np.clip(np.float64(a), -1.0, 1.0)) or np.isnan(a)
        assert same(np.float64(J.sign(a)), np.sign(np.float64(a))) or np.isnan(a)
        assert same(np.float64(J.nan_to_num(a)), np.nan_to_num(np.float64(a)))
        if np.isfinite(a):
            assert same(np.float64(J.wrap(a)), wrap(np.float64(a)))
