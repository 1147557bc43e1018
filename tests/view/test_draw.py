"""The drawing primitives shared by the video and other renderers."""

import numpy as np
from hypothesis import given, strategies as st

from cpm_traffic.trajectory.hermite import hermite
from cpm_traffic.view.draw import car_boxes, hermite_curve, render_rgb
from tests.support.synthetic_run import circling_frames

coord = st.floats(-50, 50, allow_nan=False)


@given(coord, coord, st.floats(-10, 10, allow_nan=False))
def test_car_boxes_are_the_true_cpm_box(x, y, yaw):
    c = car_boxes(x, y, yaw)[0]
    assert np.allclose(c.mean(axis=0), (x, y))
    assert np.isclose(np.linalg.norm(c[0] - c[1]), 0.22) and np.isclose(np.linalg.norm(c[1] - c[2]), 0.108)
    assert np.isclose(np.arctan2(*(c[0] - c[1])[::-1]), np.angle(np.exp(1j * yaw)))


@given(st.lists(st.floats(-2, 2, allow_nan=False), min_size=8, max_size=8), st.floats(0.05, 0.5))
def test_hermite_curve_is_the_projects_hermite(vals, dt):
    pv = np.array(vals).reshape(2, 4)
    t = np.array([1.0, 1.0 + dt])
    curve = hermite_curve(t, pv, 1.0, samples=4)
    tau = np.linspace(0, 1, 5)
    want = hermite(pv[0, :2], pv[0, 2:], pv[1, :2], pv[1, 2:], dt, tau).position
    assert np.allclose(curve, want, atol=1e-9)


def test_render_rgb_draws_the_cars():
    fr = circling_frames(cars=4, minutes=0.1)
    img = render_rgb(fr, 3, size=(400, 400))
    assert img.shape == (400, 400, 3) and img.dtype == np.uint8
    blue = (np.abs(img.astype(int) - (31, 119, 180)).sum(axis=-1) < 30).sum()
    assert blue > 50  # the four boxes, in the trajectory-mode colour
