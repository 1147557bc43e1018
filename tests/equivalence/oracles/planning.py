"""LaneGeometry without its fast paths (``cpm_traffic.planning.geometry``): lengths measured again and no
window cache (``OldLengths``), every context built alone (``OneAtATime``). The references of the
lane-geometry equivalence tests, bit for bit.

These copies stay as they are: changing one changes what the equivalence tests guard.
"""

import numpy as np

from cpm_traffic.planning import geometry


class OldLengths(geometry.LaneGeometry):
    """LaneGeometry measuring every length again, with no window cache (the reference of its caches)."""

    def _len(self, lane):
        return geometry._length(self.shapes[lane])

    def window_curvature(self, key, s0, s1):
        grid, kappa, lb = self._build(key, None, full=True)
        sel = (grid - lb >= s0) & (grid - lb <= s1)
        return float(np.abs(kappa[sel]).max(initial=0.0))


class OneAtATime(geometry.LaneGeometry):
    """LaneGeometry building every context alone and densifying the joined polyline as a whole (the
    reference of building contexts together and of the lanes' cached densified segments)."""

    def _densified(self, lanes, parts):
        return geometry._densify_straights(np.concatenate([parts[0]] + [q[1:] for q in parts[1:]]))

    def entries(self, keys):
        return [self.entry(k) for k in keys]

    def _alias(self, key):  # every key built, also one whose filled context an earlier key has
        return False
