"""The lane-ahead points of the observation, computed for the whole fleet at once, equal the
per-car ``numpy.interp`` along each car's path (the reference below), step after step, while
cars change lanes and their paths grow."""

from __future__ import annotations

import numpy as np

from cpm_traffic.rl.observation import LANE_AHEAD
from cpm_traffic.rl.simulation import EnvRunner
from cpm_traffic.sim.scenario import from_dict


def per_car(agent, state, distances):
    """Each car's points by ``numpy.interp`` along its path from its current lane on."""
    n = len(agent.paths)
    out = np.full((n, len(distances), 2), np.nan)
    d = np.asarray(distances)
    g = agent.geometry
    for i in range(n):
        path, j = agent.paths[i], int(agent.path_index[i])
        if not path or not state.present[i] or j >= len(path):
            continue
        key = tuple(path[j:])
        shapes = [g.shapes[lane] for lane in key if lane in g.shapes]
        if not shapes:
            continue
        pts = np.concatenate([shapes[0]] + [s[1:] for s in shapes[1:]])
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        sumo_len = g.lengths.get(key[0], 0.0)
        ratio = (np.hypot(*np.diff(shapes[0], axis=0).T).sum() / sumo_len) if sumo_len > 0 else 1.0
        q = float(state.lane_pos[i]) * ratio - agent.half_length + d
        out[i, :, 0] = np.interp(q, s, pts[:, 0])
        out[i, :, 1] = np.interp(q, s, pts[:, 1])
    return out


def test_fleet_lane_ahead_equals_per_car_interp():
    runner = EnvRunner(from_dict({"network": "grid:4x4", "vehicles": 30, "seed": 4, "record_states": False}))
    runner.start()
    try:
        acts = np.tile([1.2, 0.0], (30, 1))
        changes = 0
        for step in range(60):
            before = [list(p) for p in runner.agent.paths], runner.agent.path_index.copy()
            runner.env_step(acts)
            changes += int(np.sum(runner.agent.path_index != before[1]))
            state = runner.world.controlled_state
            got = runner.agent.lane_ahead(state, LANE_AHEAD)
            want = per_car(runner.agent, state, LANE_AHEAD)
            np.testing.assert_array_equal(got, want, err_msg=f"step {step}")
        assert changes > 10  # the cars moved on to new lanes (their polylines were rebuilt)
        assert np.isfinite(got).all()
    finally:
        runner.close()
