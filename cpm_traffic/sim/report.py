"""Summary numbers and plots of a run, from its output files alone.

Everything is recomputed from commands.csv / states.csv / events.csv (and
run.json if present), so a report can be made for any run directory, even
one left by a killed run. Collisions are counted twice, from the events the
runner logged and from the recorded poses, as a cross-check of both.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from cpm_traffic.sim.collisions import find_overlaps
from cpm_traffic.sim.outputs import write_json_atomically
from cpm_traffic.sim.recorder import (
    COMMANDS_HEADER,
    EVENT_AGENT_OUTPUT,
    EVENT_COLLISION,
    EVENT_DEACTIVATION,
    EVENT_LIMIT_VIOLATION,
    EVENT_TELEPORT,
    EVENTS_HEADER,
    STATES_HEADER,
    read_csv,
    read_csv_lenient,
)
from cpm_traffic.sim.statistics import MAX_SPACING_MS, MIN_LEAD_MS, MIN_SPACING_MS

from cpm_traffic.trajectory.hermite import _hermite


def _hermite_position(p0, v0, p1, v1, dt_s, tau):
    """Position on cubic Hermite segments (reference section 4): the project's numpy Hermite arithmetic."""
    return _hermite(p0, v0, p1, v1, dt_s, tau, (True, False, False, False))[0]


__all__ = ["summarize", "plot", "report", "reference_positions", "lanes_from_net", "summary_line", "violations",
           "ReportError"]


class ReportError(ValueError):
    """A run folder or network file a report cannot be made from; the message names it and why."""


TRAJECTORY_MODE = "trajectory"
_CHUNK_ROWS = 200_000  # state rows checked for overlaps per k-d tree


# ------------------------------------------------------------------ reference


def _first_at_or_below(values: np.ndarray, start: np.ndarray, thresh: np.ndarray) -> np.ndarray:
    """Per query, the first index i >= start with values[i] <= thresh (len(values) if none).

    Sparse table of window minima plus binary lifting: O((n + q) log n), no Python loop over rows.
    """
    n = values.size
    if n == 0:
        return np.zeros_like(start)
    levels = [values]
    h = 1
    while 2 * h <= n:
        prev = levels[-1]
        levels.append(np.minimum(prev, prev[np.minimum(np.arange(n) + h, n - 1)]))
        h *= 2
    pos = start.copy()
    for k in range(len(levels) - 1, -1, -1):
        skip = (pos < n) & (levels[k][np.minimum(pos, n - 1)] > thresh)
        pos = np.where(skip, pos + (1 << k), pos)
    return np.minimum(pos, n)


def reference_positions(commands: dict, vehicle_id: np.ndarray, t_ns: np.ndarray):
    """Reference (x, y) of each (vehicle_id, t_ns) query, rebuilt with the merge semantics.

    The merged point set at time t holds every point of every message sent at
    or before t; a repeated timestamp keeps the version sent last (within a
    message, the later row). The segment is (newest point <= t, oldest point
    > t). Returns positions (q, 2) and a mask of the queries that have a
    segment (no segment: the car would brake, there is no reference).
    """
    vehicle_id = np.asarray(vehicle_id, np.int64)
    t_ns = np.asarray(t_ns, np.int64)
    out = np.full((t_ns.size, 2), np.nan)
    ok = np.zeros(t_ns.size, bool)
    cv = commands["vehicle_id"]
    for v in np.unique(vehicle_id):
        rows = np.flatnonzero(cv == v)
        qs = np.flatnonzero(vehicle_id == v)
        if rows.size == 0:
            continue
        send, tp = commands["send_time_ns"][rows], commands["t_ns"][rows]
        pv = np.column_stack([commands[c][rows] for c in ("px", "py", "vx", "vy")])
        tq = t_ns[qs]
        seq = np.arange(rows.size)
        # Segment end: the oldest point > t; ties on t: the newest sent version <= t.
        a = np.lexsort((-seq, -send, tp))
        s1 = np.searchsorted(tp[a], tq, side="right")
        p1 = _first_at_or_below(send[a], s1, tq)
        # Segment start: the newest point <= t, scanning times downwards.
        b = np.lexsort((seq, send, tp))[::-1]
        s0 = rows.size - np.searchsorted(tp[b[::-1]], tq, side="right")
        p0 = _first_at_or_below(send[b], s0, tq)
        have = (p0 < rows.size) & (p1 < rows.size)
        i0, i1 = b[p0[have]], a[p1[have]]
        t0, t1 = tp[i0], tp[i1]
        dt_ns = t1 - t0
        tau = (tq[have] - t0) / dt_ns  # int64 differences: exact even for epoch times
        pos = _hermite_position(pv[i0, :2], pv[i0, 2:], pv[i1, :2], pv[i1, 2:], dt_ns * 1e-9, tau)
        out[qs[have]] = pos
        ok[qs[have]] = True
    return out, ok


# ------------------------------------------------------------------ analysis


def _load_table(path: Path, header, damage: dict):
    """A run CSV; a missing, empty or damaged one is read as far as it goes and ``damage`` says how."""
    if not path.is_file():
        damage[path.name] = "missing"
        return read_csv_lenient(b"", header)[0]
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ReportError(f"{path} cannot be read: {exc.strerror}") from None
    if data.startswith((",".join(header) + "\n").encode()):
        try:
            return read_csv(path)
        except (ValueError, OverflowError, UnicodeDecodeError, IndexError):
            pass  # damaged rows: the slow reader below skips and counts them
    table, skipped = read_csv_lenient(data, header)
    damage[path.name] = "empty" if not data else f"{skipped} bad rows skipped"
    return table


def _load(out_dir: Path):
    out_dir = Path(out_dir)
    damage: dict[str, str] = {}
    states = _load_table(out_dir / "states.csv", STATES_HEADER, damage)
    commands = _load_table(out_dir / "commands.csv", COMMANDS_HEADER, damage)
    events = _load_table(out_dir / "events.csv", EVENTS_HEADER, damage)
    meta_path = out_dir / "run.json"
    meta = {}
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError, RecursionError):
            meta = None
        if not isinstance(meta, dict):
            damage["run.json"] = "unreadable, ignored"
            meta = {}
    return states, commands, events, meta, damage


def _by_vehicle_time(states):
    order = np.lexsort((states["t_ns"], states["vehicle_id"]))
    return {k: v[order] for k, v in states.items()}


def _tick_chunks(tick_of_row, rows):
    """Split ``rows`` (sorted by tick) into runs of whole ticks of about _CHUNK_ROWS rows."""
    n_ticks = int(tick_of_row.max()) + 1 if rows.size else 0
    bounds = np.searchsorted(tick_of_row[rows], np.arange(n_ticks + 1))
    lo = 0
    while lo < n_ticks:
        hi = int(np.searchsorted(bounds, bounds[lo] + _CHUNK_ROWS, side="right")) - 1
        hi = min(max(hi, lo + 1), n_ticks)
        yield rows[bounds[lo] : bounds[hi]]
        lo = hi


def _finite_rows_by_tick(states):
    ticks, tick_of_row = np.unique(states["t_ns"], return_inverse=True)
    good = np.isfinite(states["x"]) & np.isfinite(states["y"]) & np.isfinite(states["yaw"])
    rows = np.flatnonzero(good)
    return ticks, tick_of_row, rows[np.argsort(tick_of_row[rows], kind="stable")]


def _overlaps_from_states(states):
    """(tick index, vehicle a, vehicle b) of every overlapping pair, a < b, in all ticks."""
    ticks, tick_of_row, rows = _finite_rows_by_tick(states)
    found = [np.empty((0, 3), np.int64)]
    for r in _tick_chunks(tick_of_row, rows):
        i, j = find_overlaps(states["x"][r], states["y"][r], states["yaw"][r], group=tick_of_row[r])
        va, vb = states["vehicle_id"][r[i]], states["vehicle_id"][r[j]]
        found.append(np.column_stack((tick_of_row[r[i]], np.minimum(va, vb), np.maximum(va, vb))))
    return ticks, np.concatenate(found)


def _count_onsets(hits):
    """Collisions = pair overlaps that begin (the pair did not overlap at the previous tick)."""
    if len(hits) == 0:
        return 0, 0
    h = hits[np.lexsort((hits[:, 0], hits[:, 2], hits[:, 1]))]
    same_pair = (h[1:, 1] == h[:-1, 1]) & (h[1:, 2] == h[:-1, 2])
    continued = same_pair & (h[1:, 0] == h[:-1, 0] + 1)
    pairs = 1 + int(np.count_nonzero(~same_pair))
    return 1 + int(np.count_nonzero(~continued)), pairs


def _nearest_distance(states):
    """Per row, the centre distance to the nearest other car in the same tick (inf if alone)."""
    x, y = states["x"], states["y"]
    out = np.full(x.size, np.inf)
    _, tick_of_row, rows = _finite_rows_by_tick(states)
    if rows.size < 2:
        return out
    span = float(np.hypot(np.ptp(x[rows]), np.ptp(y[rows])))
    gap = 2.0 * span + 1.0  # ticks on planes this far apart: a neighbour in the same tick is always nearer
    for r in _tick_chunks(tick_of_row, rows):
        pts = np.column_stack((x[r], y[r], (tick_of_row[r] - tick_of_row[r[0]]) * gap))
        d = cKDTree(pts).query(pts, k=2)[0][:, 1]
        out[r] = np.where(d < 0.5 * gap, d, np.inf)
    return out


def _message_stats(commands):
    send, vid, tp = commands["send_time_ns"], commands["vehicle_id"], commands["t_ns"]
    if send.size == 0:
        return {"messages": 0, "points": 0, "spacing_min_ms": None, "spacing_max_ms": None, "lead_min_ms": None}
    o = np.lexsort((tp, send, vid))
    send, vid, tp = send[o], vid[o], tp[o]
    new_msg = np.r_[True, (send[1:] != send[:-1]) | (vid[1:] != vid[:-1])]
    starts = np.flatnonzero(new_msg)
    last = np.r_[starts[1:], send.size] - 1
    gaps = np.diff(tp)[~new_msg[1:]]
    lead = tp[last] - send[last]
    return {
        "messages": int(starts.size),
        "points": int(send.size),
        "spacing_min_ms": float(gaps.min()) / 1e6 if gaps.size else None,
        "spacing_max_ms": float(gaps.max()) / 1e6 if gaps.size else None,
        "lead_min_ms": float(lead.min()) / 1e6,
    }


def _counts(values) -> dict:
    keys, n = np.unique(np.asarray(values, dtype=str), return_counts=True)
    return {str(k): int(c) for k, c in zip(keys, n)}


def _analyse(out_dir):
    """Summary dict plus the per-row series the plots need."""
    states, commands, events, meta, damage = _load(out_dir)
    s = _by_vehicle_time(states)
    vid, t = s["vehicle_id"], s["t_ns"]
    vehicles = np.unique(vid)
    first = np.r_[True, vid[1:] != vid[:-1]][: vid.size]  # (no states: record_states = false)
    step = np.hypot(np.diff(s["x"], prepend=np.nan), np.diff(s["y"], prepend=np.nan))
    step[first] = 0.0
    veh_idx = np.searchsorted(vehicles, vid)
    distance = np.bincount(veh_idx, weights=np.nan_to_num(step), minlength=vehicles.size)
    nearest = _nearest_distance(s)
    min_dist = np.full(vehicles.size, np.inf)
    np.minimum.at(min_dist, veh_idx, nearest)
    speed_max = np.full(vehicles.size, -np.inf)
    np.maximum.at(speed_max, veh_idx, np.where(np.isnan(s["speed"]), -np.inf, s["speed"]))

    traj = np.flatnonzero(s["mode"] == TRAJECTORY_MODE)
    ref, have = reference_positions(commands, vid[traj], t[traj])
    err_rows = traj[have]
    err = np.hypot(s["x"][err_rows] - ref[have, 0], s["y"][err_rows] - ref[have, 1])

    ticks, hits = _overlaps_from_states(s)
    onsets, pairs = _count_onsets(hits)
    kind = events["kind"]
    detail = events["detail"]

    duration_s = float(ticks[-1] - ticks[0]) / 1e9 if ticks.size else 0.0
    wall = _meta_number(meta, "wall_time_s")
    rtf = _meta_number(meta, "real_time_factor")
    if rtf is None and wall:
        rtf = duration_s / wall

    def per_vehicle(a):
        return {str(int(v)): _num(x) for v, x in zip(vehicles, a)}

    summary = {
        "vehicles": int(vehicles.size),
        "ticks": int(ticks.size),
        "sim_duration_s": duration_s,
        "wall_time_s": wall,
        "real_time_factor": rtf,
        "collisions": {
            "events": int(np.count_nonzero(kind == EVENT_COLLISION)),
            "recomputed": onsets,  # overlaps that begin, per pair (see _count_onsets)
            "recomputed_pair_ticks": int(len(hits)),
            "recomputed_pairs": pairs,
        },
        "limit_violations": _counts(detail[kind == EVENT_LIMIT_VIOLATION]),
        "deactivations": _counts(detail[kind == EVENT_DEACTIVATION]),
        "teleports": int(np.count_nonzero(kind == EVENT_TELEPORT)),
        "events_by_kind": _counts(kind),
        "trajectory": _message_stats(commands),
        "tracking_error": {
            "rows": int(err.size),
            "rows_without_reference": int(traj.size - err.size),
            "mean_m": _num(err.mean()) if err.size else None,
            "max_m": _num(err.max()) if err.size else None,
        },
        "distance_m": per_vehicle(distance),
        "min_distance_m": per_vehicle(min_dist),
        "speed_max_mps": _num(speed_max.max()) if vehicles.size else None,
        "speed_max_per_vehicle_mps": per_vehicle(speed_max),
        "agent_faults": int(np.count_nonzero(kind == EVENT_AGENT_OUTPUT)),
        # how the run ended, from run.json (a run killed outright never wrote its end)
        "simulated_s": _meta_number(meta, "simulated_s"),
        "interrupted": meta.get("interrupted") if isinstance(meta.get("interrupted"), bool) else None,
        "signal": meta.get("signal") if isinstance(meta.get("signal"), str) else None,
        "crashed": meta.get("crashed") if isinstance(meta.get("crashed"), str) else None,
        "damaged_files": damage,
    }
    series = {"states": s, "error_rows": err_rows, "error": err, "vehicles": vehicles, "veh_idx": veh_idx}
    return summary, series


def _meta_number(meta: dict, key: str):
    v = meta.get(key)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _num(x):
    """JSON-safe float: nan and inf become None."""
    x = float(x)
    return x if math.isfinite(x) else None


def summarize(out_dir) -> dict:
    """Summary of a run directory, also written to out_dir/summary.json."""
    summary, _ = _analyse(out_dir)
    _write_summary(out_dir, summary)
    return summary


def _write_summary(out_dir, summary):
    try:
        write_json_atomically(Path(out_dir) / "summary.json", summary)
    except OSError as exc:
        raise ReportError(f"{out_dir}: cannot write summary.json: {exc.strerror}") from None


def summary_line(summary: dict) -> str:
    """The one-line summary ``run`` and ``report`` both print, from a (CSV-rebuilt) summary."""
    traj, err = summary.get("trajectory", {}), summary.get("tracking_error", {})
    distances = [d for d in summary.get("distance_m", {}).values() if d is not None]
    values = {
        "cars": summary.get("vehicles"),
        "collisions": summary.get("collisions", {}).get("events"),
        "background_collisions": summary.get("events_by_kind", {}).get("background_collision", 0),
        "limit_violations": sum(summary.get("limit_violations", {}).values()),
        "deactivations": sum(summary.get("deactivations", {}).values()),
        "agent_faults": summary.get("agent_faults", 0),
        "rejected": summary.get("events_by_kind", {}).get("rejected", 0),
        "tracking_error_mean": err.get("mean_m"),
        "tracking_error_max": err.get("max_m"),
        "min_lead_ms": traj.get("lead_min_ms"),
        "min_spacing_ms": traj.get("spacing_min_ms"),
        "max_spacing_ms": traj.get("spacing_max_ms"),
        "distance_per_car_min": min(distances) if distances else None,
        "real_time_factor": summary.get("real_time_factor"),
    }
    return " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items())


def violations(summary: dict) -> list[str]:
    """The safety breaks a (CSV-rebuilt) summary shows, one line per kind; the same gate as a run's."""
    out = []
    col = summary.get("collisions", {})
    cars = max(col.get("events", 0), col.get("recomputed", 0))
    background = summary.get("events_by_kind", {}).get("background_collision", 0)
    if cars or background:
        out.append(f"{cars} collisions between cars, {background} with background vehicles")
    limits = sum(summary.get("limit_violations", {}).values())
    if limits:
        out.append(f"{limits} trajectory segments beyond the curvature/acceleration limits")
    deactivations = sum(summary.get("deactivations", {}).values())
    if deactivations:
        out.append(f"{deactivations} trajectory controller deactivations")
    if summary.get("agent_faults"):
        out.append(f"{summary['agent_faults']} agent outputs refused (not finite, or not one point per car)")
    traj = summary.get("trajectory", {})
    lo, hi, lead = traj.get("spacing_min_ms"), traj.get("spacing_max_ms"), traj.get("lead_min_ms")
    if lo is not None and (lo < MIN_SPACING_MS or hi > MAX_SPACING_MS):
        out.append(f"point spacing {lo}..{hi} ms outside 100..400 ms")
    if lead is not None and lead < MIN_LEAD_MS:
        out.append(f"lead {lead} ms below 1000 ms")
    return out


# ------------------------------------------------------------------ plots


def lanes_from_net(net_file) -> list[np.ndarray]:
    """Lane centre lines (n, 2) of a SUMO net, internal (junction) lanes included (ReportError if unreadable)."""
    import xml.sax

    import sumolib

    if not Path(net_file).is_file():
        raise ReportError(f"network file {net_file} does not exist")
    try:
        net = sumolib.net.readNet(str(net_file), withInternal=True)
    except (xml.sax.SAXException, OSError, ValueError, KeyError, AttributeError, TypeError) as exc:
        raise ReportError(f"network file {net_file} cannot be read as a SUMO net: {exc}") from None
    return [np.asarray(lane.getShape(), float) for edge in net.getEdges(withInternal=True) for lane in edge.getLanes()]


def _per_vehicle_lines(veh_idx, xs, ys, max_points=2000):
    """One (n, 2) line per vehicle, thinned to max_points so big runs still plot quickly."""
    lines = []
    bounds = np.flatnonzero(np.r_[True, veh_idx[1:] != veh_idx[:-1], True])
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        step = max(1, (hi - lo) // max_points)
        lines.append(np.column_stack((xs[lo:hi:step], ys[lo:hi:step])))
    return lines


def _plot(out_dir, series, lanes):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    out_dir = Path(out_dir)
    s, vi = series["states"], series["veh_idx"]
    colors = plt.get_cmap("tab20")(np.arange(max(1, series["vehicles"].size)) % 20)
    t_s = (s["t_ns"] - (s["t_ns"].min() if s["t_ns"].size else 0)) / 1e9
    written = []

    fig, ax = plt.subplots(figsize=(8, 8))
    if lanes:
        ax.add_collection(LineCollection([np.asarray(l)[:, :2] for l in lanes], colors="0.75", linewidths=1))
    ax.add_collection(LineCollection(_per_vehicle_lines(vi, s["x"], s["y"]), colors=colors, linewidths=1.2))
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="Driven paths")
    written.append(_save(fig, out_dir / "paths.png"))

    rows, err = series["error_rows"], series["error"]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    if rows.size:
        ax.add_collection(LineCollection(_per_vehicle_lines(vi[rows], t_s[rows], err), colors=colors, alpha=0.3, linewidths=0.8))
        tick, inv = np.unique(t_s[rows], return_inverse=True)
        ax.plot(tick, np.bincount(inv, weights=err) / np.bincount(inv), "k", lw=2, label="fleet mean")
        ax.legend()
        ax.autoscale()
    ax.set(xlabel="time (s)", ylabel="tracking error (m)", title="Distance to trajectory reference")
    written.append(_save(fig, out_dir / "tracking_error.png"))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    if t_s.size:
        sp = np.nan_to_num(s["speed"])
        ax.add_collection(LineCollection(_per_vehicle_lines(vi, t_s, sp), colors=colors, alpha=0.3, linewidths=0.8))
        tick, inv = np.unique(t_s, return_inverse=True)
        ax.plot(tick, np.bincount(inv, weights=sp) / np.bincount(inv), "k", lw=2, label="fleet mean")
        ax.legend()
        ax.autoscale()
    ax.set(xlabel="time (s)", ylabel="speed (m/s)", title="Speed")
    written.append(_save(fig, out_dir / "speed.png"))
    return written


def _save(fig, path):
    import matplotlib.pyplot as plt

    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise ReportError(f"cannot write {path}: {exc.strerror}") from None
    finally:
        plt.close(fig)
    return path


def plot(out_dir, lanes=None, net_file=None) -> list[Path]:
    """paths.png, tracking_error.png, speed.png in out_dir; lanes given or read from net_file."""
    if lanes is None and net_file is not None:
        lanes = lanes_from_net(net_file)
    _, series = _analyse(out_dir)
    return _plot(out_dir, series, lanes)


def report(out_dir, net_file=None) -> dict:
    """summary.json plus the plots (backs `cpm-traffic report OUT`)."""
    summary, series = _analyse(out_dir)
    _write_summary(out_dir, summary)
    _plot(out_dir, series, lanes_from_net(net_file) if net_file is not None else None)
    return summary
