"""The compiled makima resampling (``cpm_traffic.kernels.akima``) against scipy's Akima1DInterpolator, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.interpolate import Akima1DInterpolator

from cpm_traffic.kernels.akima import makima

_coord = st.floats(-50.0, 50.0, allow_nan=False, width=64)


@st.composite
def polylines(draw):
    """Arc lengths from 0 (steps from 1e-9 m: the planner keeps steps > 1e-9), 2-d points, some of them
    on a straight line or repeated (Akima's slopes are then undefined and filled), query points on a
    grid, on breakpoints and at both ends."""
    n = draw(st.integers(3, 40))
    steps = draw(hnp.arrays(float, n - 1, elements=st.one_of(st.floats(1e-9, 0.5), st.sampled_from([0.01, 0.1]))))
    x = np.concatenate([[0.0], np.cumsum(steps)])
    y = draw(hnp.arrays(float, (n, 2), elements=_coord))
    kind = draw(st.sampled_from(["free", "straight", "repeated", "step"]))
    if kind == "straight":
        y[:, 1] = 0.5 * x - 2.0
        y[:, 0] = x
    elif kind == "repeated":
        a = draw(st.integers(0, n - 1))
        y[a:a + 4] = y[a]
    elif kind == "step":
        y[: n // 2] = 0.0
        y[n // 2:] = 1.0
    grid = np.arange(0.0, x[-1] + 0.01, 0.01)
    q = np.concatenate([np.minimum(grid, x[-1]), x, draw(hnp.arrays(float, 5, elements=st.floats(0.0, 1.0))) * x[-1]])
    return x, y, q


@settings(max_examples=1500, deadline=None)
@given(polylines())
@example((np.array([0.0, 1.0, 2.0]), np.zeros((3, 2)), np.array([0.0, 0.5, 2.0])))  # all slopes 0: f12 == 0
def test_makima_is_scipys_bit_for_bit(case):
    x, y, q = case
    want = Akima1DInterpolator(x, y, method="makima")(q)
    got = makima(x, y, q)
    assert got.shape == want.shape and got.tobytes() == want.tobytes()


def test_outside_the_breakpoints_is_nan_as_scipy():
    x, y = np.array([0.0, 1.0, 2.0, 3.0]), np.arange(8.0).reshape(4, 2) ** 2
    q = np.array([-0.1, 0.0, 3.0, 3.1])
    got = makima(x, y, q)
    assert np.isnan(got[[0, 3]]).all() and got[[1, 2]].tobytes() == Akima1DInterpolator(x, y, method="makima")(q)[[1, 2]].tobytes()


@pytest.mark.parametrize("x, y, match", [
    (np.array([0.0, 1.0, 1.0, 2.0]), np.zeros((4, 2)), "strictly increasing"),
    (np.array([0.0, 1.0, 2.0]), np.array([[0.0, 0.0], [np.nan, 1.0], [2.0, 2.0]]), "finite"),
    (np.array([0.0, np.inf, 2.0]), np.zeros((3, 2)), "finite"),
])
def test_bad_input_is_scipys_error(x, y, match):
    with pytest.raises(ValueError, match=match):
        makima(x, y, np.array([0.5]))
