"""The separating-axis overlap test in numpy over given pairs: the reference the compiled all-pairs and
k-d tree paths of ``cpm_traffic.sim.collisions.find_overlaps`` must reproduce exactly.

This copy stays as it is: changing it changes what the equivalence tests guard.
"""

import numpy as np

def numpy_sat(x, y, yaw, hl, hw, i, j):
    """The separating-axis test's previous numpy code."""
    ci, si = np.cos(yaw[i]), np.sin(yaw[i])
    cj, sj = np.cos(yaw[j]), np.sin(yaw[j])
    dx, dy = x[j] - x[i], y[j] - y[i]
    c_ll = np.abs(ci * cj + si * sj)
    c_lw = np.abs(-ci * sj + si * cj)
    if np.ndim(hl):
        hli, hwi, hlj, hwj = hl[i], hw[i], hl[j], hw[j]
    else:
        hli = hlj = hl
        hwi = hwj = hw
    ok = np.abs(dx * ci + dy * si) <= hli + hlj * c_ll + hwj * c_lw
    ok &= np.abs(-dx * si + dy * ci) <= hwi + hlj * c_lw + hwj * c_ll
    ok &= np.abs(dx * cj + dy * sj) <= hlj + hli * c_ll + hwi * c_lw
    ok &= np.abs(-dx * sj + dy * cj) <= hwj + hli * c_lw + hwi * c_ll
    return ok
