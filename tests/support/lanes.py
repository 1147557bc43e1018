"""Random lane sets for the lane-geometry and conflict-map tests (shapes, lengths, successors)."""

import math

import numpy as np


def chained_lanes(rng, lanes=24):
    """Random smooth-ish lanes that continue one another (two successors each), some of them short."""
    shapes, succ = {}, {}
    for k in range(lanes):
        start = rng.uniform(-2, 2, 2)
        h, length = rng.uniform(-math.pi, math.pi), (0.1 if k % 4 == 0 else rng.uniform(0.3, 1.5))
        n = int(rng.integers(2, 9))
        turn = rng.uniform(-2.5, 2.5) * length / max(n - 1, 1)
        pts = [start]
        for i in range(n - 1):
            h += turn
            pts.append(pts[-1] + length / (n - 1) * np.array([math.cos(h), math.sin(h)]))
        shapes[f"l{k}"] = np.array(pts)
    names = sorted(shapes)
    for k, name in enumerate(names):
        succ[name] = [names[(k + 1) % lanes], names[(k + 5) % lanes]]
    lengths = {l: float(np.hypot(*np.diff(s, axis=0).T).sum()) * 1.01 for l, s in shapes.items()}
    return shapes, lengths, succ
