"""Run outputs written as the run goes: commands.csv, states.csv, events.csv, run.json.

For the replay viewer (:mod:`cpm_traffic.view`) also network.json (the lanes,
junctions and traffic lights, written at start) and, when the run has them,
background.csv (SUMO's background vehicles at every SUMO step) and
traffic_lights.csv (each signal state as it changes).

Rows are buffered as numpy arrays and formatted in one vectorized pass per
flush (every ``flush_interval_s`` of wall-clock time and at close), then
written as whole lines with one unbuffered write, so a run that is killed,
even with SIGKILL, leaves files that end in at most one partial line, which
:func:`read_csv` drops. Formatting is fixed (ints as ints, floats with 6
decimals, rounded half-to-even), so identical input gives byte-identical
files however the rows were split into flushes.
"""

from __future__ import annotations

import io
import json
import os
import time
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = [
    "Recorder",
    "read_csv",
    "DEFAULT_MODE_NAMES",
    "COMMANDS_HEADER",
    "STATES_HEADER",
    "EVENTS_HEADER",
    "EVENT_COLLISION",
    "EVENT_DEACTIVATION",
    "EVENT_LIMIT_VIOLATION",
    "EVENT_TELEPORT",
    "EVENT_AGENT_OUTPUT",
]

DEFAULT_MODE_NAMES = ("stop", "direct", "speed_curvature", "path_tracking", "trajectory")
COMMANDS_HEADER = ("send_time_ns", "vehicle_id", "t_ns", "px", "py", "vx", "vy")
STATES_HEADER = ("t_ns", "vehicle_id", "x", "y", "yaw", "speed", "mode")
EVENTS_HEADER = ("t_ns", "vehicle_id", "kind", "value", "detail")
BACKGROUND_HEADER = ("t_ns", "vehicle_id", "x", "y", "yaw")  # vehicle_id: index into run.json's background_ids
TRAFFIC_LIGHTS_HEADER = ("t_ns", "tls", "state")

# Event kinds the report counts (any other kind is kept and counted by name).
EVENT_COLLISION = "collision"  # one row per pair at the first tick of overlap; detail "other=<id>"
EVENT_DEACTIVATION = "deactivation"  # detail = reason
EVENT_LIMIT_VIOLATION = "limit_violation"  # detail = which limit, value = the offending value
EVENT_TELEPORT = "teleport"
EVENT_AGENT_OUTPUT = "agent_output"  # the agent's point for a car was refused (not finite, wrong shape)

FLOAT_DECIMALS = 6
_INT_COLUMNS = {"t_ns", "send_time_ns", "vehicle_id"}
_STR_COLUMNS = {"mode", "kind", "detail", "tls", "state"}

# ---------------------------------------------------------------- formatting
# A row is laid out as 4-byte words (little-endian uint32): digit groups from
# lookup tables, signs, separators, labels, with unused bytes NUL. The batch's
# word grid is turned to bytes and the NULs dropped: variable-width CSV text
# with a handful of numpy passes over the whole batch and no per-row Python.
# The layout may differ between batches; the text does not.

_W = np.dtype("<u4")


def _words(strings) -> np.ndarray:
    return np.frombuffer(b"".join(s.encode().ljust(4, b"\0") for s in strings), _W)


_FULL = _words(f"{k:04d}" for k in range(10000))  # all four digits
_LEAD = _words(str(k) if k else "" for k in range(10000))  # leading group: no zero padding
_LEAD_ZERO = _LEAD.copy()
_LEAD_ZERO[0] = _words(["0"])[0]  # the lowest group of the number 0 still prints "0"
_FRAC_HI = _words(f".{k:03d}" for k in range(1000))  # "." + decimals 1-3
_FRAC_LO = {end: _words(f"{k:03d}{end}" for k in range(1000)) for end in ",\n"}  # decimals 4-6 + separator
_MINUS = _words(["-"])[0]
_END = {end: _words([end])[0] for end in ",\n"}
_NAN_W, _INF_W = _words(["nan", "inf"])
_SAT = 2**62  # scaled magnitudes beyond this are written as inf
assert FLOAT_DECIMALS == 6  # the two 3-decimal word tables above


def _int_words(a: np.ndarray) -> list[np.ndarray]:
    """Word columns for non-negative int64 ``a``, most significant group first."""
    top = int(a.max()) if a.size else 0
    groups = max(1, -(-len(str(top)) // 4))
    out = []
    rest = a
    for g in range(groups):
        rest, r = np.divmod(rest, 10000)
        lead = _LEAD_ZERO if g == 0 else _LEAD
        out.append(np.where(rest > 0, _FULL[r], lead[r]))
    return out[::-1]


def _int_field(v, end: str) -> list[np.ndarray]:
    v = np.asarray(v, dtype=np.int64)
    return [*_sign(v), *_int_words(np.abs(v)), np.full(v.shape, _END[end])]


def _sign(q) -> list[np.ndarray]:
    """Sign word column, or none at all when the chunk has no negatives (fewer NULs to drop)."""
    return [np.where(q < 0, _MINUS, 0).astype(_W)] if q.size and q.min() < 0 else []


def _float_field(v, end: str) -> list[np.ndarray]:
    """'%.6f'-style words (round half to even); nan/inf written as nan, inf, -inf."""
    v = np.asarray(v, dtype=np.float64)
    scaled = v * 1e6
    special = ~(np.abs(scaled) < _SAT)
    q = np.rint(np.where(special, 0.0, scaled)).astype(np.int64)
    s = np.flatnonzero(special)
    q[s] = np.where(v[s] < 0, -1, 0)  # so -inf keeps its sign word
    ip, fp = np.divmod(np.abs(q), 1000000)
    hi, lo = np.divmod(fp, 1000)
    sign = _sign(q)
    digits = [*_int_words(ip), _FRAC_HI[hi], _FRAC_LO[end][lo]]
    if s.size:
        for c in digits:
            c[s] = 0
        digits[0][s] = np.where(np.isnan(v[s]), _NAN_W, _INF_W)
        digits[-1][s] = _END[end]
    return sign + digits


def _label_words(names: Sequence[str], end: str) -> np.ndarray:
    """(len(names), k) words per label + separator, NUL padded, for indexing by code."""
    enc = [(n + end).encode() for n in names]
    k = max(1, -(-max(len(e) for e in enc) // 4))
    return np.frombuffer(b"".join(e.ljust(4 * k, b"\0") for e in enc), _W).reshape(len(enc), k)


_CHUNK_ROWS = 4096  # rows formatted together: keeps the word grid in cache


def _csv_rows(columns) -> bytes:
    """CSV text for columns ("int", a) | ("float", a) | ("label", (names, codes)), all same length."""
    labels = {k: _label_words(a[0], "\n" if k == len(columns) - 1 else ",") for k, (kind, a) in enumerate(columns) if kind == "label"}
    rows = len(columns[0][1][1] if columns[0][0] == "label" else columns[0][1])
    parts = []
    for lo in range(0, rows, _CHUNK_ROWS):
        sl = slice(lo, lo + _CHUNK_ROWS)
        cols = []
        for k, (kind, a) in enumerate(columns):
            end = "\n" if k == len(columns) - 1 else ","
            if kind == "int":
                cols.extend(_int_field(a[sl], end))
            elif kind == "float":
                cols.extend(_float_field(a[sl], end))
            else:
                cols.extend(labels[k][a[1][sl]].T)
        grid = np.empty((len(cols), len(cols[0])), _W)
        for k, c in enumerate(cols):
            grid[k] = c
        parts.append(grid.T.tobytes().translate(None, b"\0"))
    return b"".join(parts)


def _csv_text_field(s: str) -> str:
    """One CSV text field, quoted when needed; newlines become spaces so a row stays one line."""
    s = str(s).replace("\r", " ").replace("\n", " ")
    if any(ch in s for ch in ',"') or s != s.strip():
        s = '"' + s.replace('"', '""') + '"'
    return s


# ---------------------------------------------------------------- recorder


class _CsvFile:
    """An unbuffered CSV file that only ever receives whole lines."""

    def __init__(self, path: Path, header: Sequence[str]):
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.write((",".join(header) + "\n").encode())

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view) :]

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _same_arrays(shape, *arrays) -> bool:
    """Every one of ``arrays`` a numpy array of numbers of this shape (what a state block takes)."""
    for a in arrays:
        if type(a) is not np.ndarray or a.shape != shape or a.dtype.kind not in "fiu":
            return False
    return True


class _StateBlock:
    """States of one set of cars, tick after tick, in preallocated (ticks, cars) arrays: a tick's
    row costs a few array assignments instead of new arrays per column (50 rows a second per car).
    ``columns`` gives the rows as ``Recorder.record_states`` would have appended them one by one."""

    TICKS = 64  #: rows per block (a flush every second takes 50 ticks' rows)

    def __init__(self, ids: np.ndarray):
        n = ids.shape[0]
        self.ids = ids
        self.shape = (n,)
        self.rows = 0
        self.t = np.empty(self.TICKS, dtype=np.int64)
        self.vid = np.empty((self.TICKS, n), dtype=np.int64)
        self.xyys = np.empty((4, self.TICKS, n))
        self.mode = np.empty((self.TICKS, n), dtype=np.int64)

    def add(self, rec: "Recorder", t_ns, vehicle_ids, x, y, yaw, speed, mode) -> bool:
        """Write one tick's row; False (nothing written) where the generic path must take it."""
        k = self.rows
        if k == self.TICKS:
            rec._seal_states()
            return rec._state_block.add(rec, t_ns, vehicle_ids, x, y, yaw, speed, mode)
        if mode.dtype.kind not in "iu":
            return False
        m = self.mode[k]
        m[:] = mode
        if m.view(np.uint64).max() >= len(rec.mode_names):  # (a negative code is a huge unsigned one)
            raise ValueError(f"mode codes must be in [0, {len(rec.mode_names)})")
        self.t[k] = int(t_ns)
        self.vid[k] = vehicle_ids
        c = self.xyys
        c[0, k], c[1, k], c[2, k], c[3, k] = x, y, yaw, speed
        self.rows = k + 1
        return True

    def columns(self) -> tuple:
        k, n = self.rows, self.ids.shape[0]
        c = self.xyys[:, :k]
        return (np.repeat(self.t[:k], n), self.vid[:k].ravel(), *(c[j].ravel() for j in range(4)),
                self.mode[:k].ravel())


class Recorder:
    """Writes one run's outputs into ``out_dir`` while the run goes.

    ``mode_names[k]`` is what states.csv shows for mode code ``k``. Files are
    truncated at construction (a new run), headers written at once. Data
    reaches the OS at each flush; no fsync (a killed process loses nothing
    flushed, a power cut may).
    """

    def __init__(
        self,
        out_dir,
        *,
        flush_interval_s: float = 1.0,
        mode_names: Sequence[str] = DEFAULT_MODE_NAMES,
    ):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.flush_interval_s = float(flush_interval_s)
        self.mode_names = tuple(mode_names)
        self._commands = _CsvFile(self.out_dir / "commands.csv", COMMANDS_HEADER)
        self._states = _CsvFile(self.out_dir / "states.csv", STATES_HEADER)
        self._events = _CsvFile(self.out_dir / "events.csv", EVENTS_HEADER)
        self._pending_commands: list[tuple] = []
        self._pending_states: list[tuple] = []
        self._state_block: _StateBlock | None = None  # states of the ticks since the last row of other cars
        self._pending_events: list[str] = []
        self._background: _CsvFile | None = None  # (opened by the first record_background)
        self._pending_background: list[tuple] = []
        self._traffic_lights: _CsvFile | None = None  # (opened by the first record_traffic_lights)
        self._pending_traffic_lights: list[str] = []
        self._signal_states: dict[str, str] = {}
        self._metadata: dict = {}
        self._last_flush = time.monotonic()
        self._closed = False

    # -- recording
    def record_commands(self, send_time_ns: int, vehicle_ids, t_ns, pv) -> None:
        """One row per sent trajectory point: ``vehicle_ids``, ``t_ns`` (m,), ``pv`` (m, 4)."""
        self._check_open()
        vid = np.array(vehicle_ids, dtype=np.int64).ravel()
        t = np.array(t_ns, dtype=np.int64).ravel()
        pv = np.array(pv, dtype=np.float64).reshape(-1, 4)
        if not (vid.size == t.size == pv.shape[0]):
            raise ValueError("vehicle_ids, t_ns and pv must have the same number of rows")
        if t.size:
            self._pending_commands.append((np.full(t.size, int(send_time_ns), np.int64), vid, t, pv))
        self._maybe_flush()

    def record_states(self, t_ns: int, vehicle_ids, x, y, yaw, speed, mode) -> None:
        """One row per car for the tick at ``t_ns``; ``mode`` holds codes into ``mode_names``."""
        self._check_open()
        b = self._state_block
        if b is not None and _same_arrays(b.shape, vehicle_ids, x, y, yaw, speed, mode) \
                and b.add(self, t_ns, vehicle_ids, x, y, yaw, speed, mode):
            # (the runner's call every tick: the row written into the block's arrays as they are)
            self._maybe_flush()
            return
        vid = np.array(vehicle_ids, dtype=np.int64).ravel()
        n = vid.size
        cols = [np.array(c, dtype=np.float64).ravel() for c in (x, y, yaw, speed)]
        m = np.array(mode, dtype=np.int64).ravel()
        if any(c.size != n for c in cols) or m.size != n:
            raise ValueError("all state columns must have one entry per vehicle")
        if n and (m.min() < 0 or m.max() >= len(self.mode_names)):
            raise ValueError(f"mode codes must be in [0, {len(self.mode_names)})")
        if n:
            self._seal_states()
            self._pending_states.append((np.full(n, int(t_ns), np.int64), vid, *cols, m))
            # the next ticks of these cars go into a block (the same rows, in order)
            self._state_block = _StateBlock(vid)
        self._maybe_flush()

    def _seal_states(self) -> None:
        """The block's rows join the pending states (in order, before anything recorded later)."""
        b = self._state_block
        if b is not None and b.rows:
            self._pending_states.append(b.columns())
            self._state_block = _StateBlock(b.ids)

    def record_event(self, t_ns: int, vehicle_id: int, kind: str, value: float = float("nan"), detail: str = "") -> None:
        """One event row (collision, deactivation, limit violation, teleport, ...)."""
        self._check_open()
        self._pending_events.append(
            f"{int(t_ns)},{int(vehicle_id)},{_csv_text_field(kind)},{float(value):.{FLOAT_DECIMALS}f},"
            f"{_csv_text_field(detail)}\n"
        )
        self._maybe_flush()

    def record_background(self, t_ns: int, x, y, yaw) -> None:
        """SUMO's background vehicles' centres at ``t_ns``; row ``k`` of the arrays is vehicle ``k``
        (absent vehicles are NaN and skipped)."""
        self._check_open()
        cols = [np.array(c, dtype=np.float64).ravel() for c in (x, y, yaw)]
        keep = np.flatnonzero(np.isfinite(cols[0]))
        if self._background is None:
            self._background = _CsvFile(self.out_dir / "background.csv", BACKGROUND_HEADER)
        if keep.size:
            self._pending_background.append((np.full(keep.size, int(t_ns), np.int64), keep.astype(np.int64),
                                             *(c[keep] for c in cols)))
        self._maybe_flush()

    def record_traffic_lights(self, t_ns: int, states: dict[str, str]) -> None:
        """Each traffic light's state string, written only when it differs from the last one."""
        self._check_open()
        for tls, state in states.items():
            if self._signal_states.get(tls) != state:
                self._signal_states[tls] = state
                self._pending_traffic_lights.append(f"{int(t_ns)},{_csv_text_field(tls)},{_csv_text_field(state)}\n")
        if self._pending_traffic_lights and self._traffic_lights is None:
            self._traffic_lights = _CsvFile(self.out_dir / "traffic_lights.csv", TRAFFIC_LIGHTS_HEADER)
        self._maybe_flush()

    def write_network(self, layout: dict) -> None:
        """network.json: the lanes, junctions and traffic lights the viewer draws (compact JSON)."""
        path = self.out_dir / "network.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(layout, separators=(",", ":"), default=_json_default))
        os.replace(tmp, path)

    def write_metadata(self, metadata: dict) -> None:
        """Merge ``metadata`` into run.json and rewrite it atomically (call again to add wall time etc.)."""
        self._metadata.update(metadata)
        path = self.out_dir / "run.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self._metadata, indent=2, sort_keys=True, default=_json_default) + "\n")
        os.replace(tmp, path)

    # -- flushing
    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Format and write everything pending, as whole lines."""
        self._last_flush = time.monotonic()
        if self._pending_commands:
            cols = [np.concatenate(c) for c in zip(*self._pending_commands)]
            self._pending_commands = []
            s, vid, t, pv = cols
            cols = [("int", s), ("int", vid), ("int", t)] + [("float", pv[:, k]) for k in range(4)]
            self._commands.write(_csv_rows(cols))
        self._seal_states()
        if self._pending_states:
            cols = [np.concatenate(c) for c in zip(*self._pending_states)]
            self._pending_states = []
            t, vid, x, y, yaw, speed, m = cols
            cols = [("int", t), ("int", vid)] + [("float", c) for c in (x, y, yaw, speed)]
            self._states.write(_csv_rows(cols + [("label", (self.mode_names, m))]))
        if self._pending_events:
            text = "".join(self._pending_events)
            self._pending_events = []
            self._events.write(text.encode())
        if self._pending_background:
            t, vid, x, y, yaw = (np.concatenate(c) for c in zip(*self._pending_background))
            self._pending_background = []
            self._background.write(_csv_rows([("int", t), ("int", vid), ("float", x), ("float", y), ("float", yaw)]))
        if self._pending_traffic_lights:
            text = "".join(self._pending_traffic_lights)
            self._pending_traffic_lights = []
            self._traffic_lights.write(text.encode())

    def close(self) -> None:
        """Flush and close the files; safe to call twice."""
        if self._closed:
            return
        self.flush()
        for f in (self._commands, self._states, self._events, self._background, self._traffic_lights):
            if f is not None:
                f.close()
        self._closed = True

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError("Recorder is closed")

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# ---------------------------------------------------------------- reader


def read_csv(path) -> dict[str, np.ndarray]:
    """Columns of a run CSV, up to its last complete row.

    A trailing line without its newline (a run killed mid-write) is ignored.
    Columns t_ns, send_time_ns, vehicle_id are int64; mode, kind, detail are
    str arrays; every other column is float64.
    """
    data = Path(path).read_bytes()
    end = data.rfind(b"\n")
    if end < 0:
        raise ValueError(f"{path}: no complete header line")
    nl = data.find(b"\n")
    names = data[:nl].decode().strip().split(",")
    body = data[nl + 1 : end + 1]
    dtypes = [np.int64 if n in _INT_COLUMNS else str if n in _STR_COLUMNS else np.float64 for n in names]
    if not body.strip():
        return {n: np.empty(0, dtype=d) for n, d in zip(names, dtypes)}
    if b'"' in body:
        return _read_quoted(body, names, dtypes)
    num = [k for k, d in enumerate(dtypes) if d is not str]
    out: dict[str, np.ndarray] = {}
    if num:
        rec = np.loadtxt(
            io.BytesIO(body),
            delimiter=",",
            usecols=num,
            ndmin=1,
            dtype=np.dtype([(names[k], dtypes[k]) for k in num]),
        )
        out.update({names[k]: np.ascontiguousarray(rec[names[k]]) for k in num})
    text_cols = [k for k, d in enumerate(dtypes) if d is str]
    if text_cols:
        # Unquoted text columns: cut fields at the commas, vectorized (states.csv
        # can hold millions of rows, so no per-row Python).
        buf = np.frombuffer(body, np.uint8)
        seps = np.flatnonzero((buf == ord(",")) | (buf == ord("\n")))
        if seps.size % len(names):
            raise ValueError(f"{path}: rows with a wrong number of fields")
        seps = seps.reshape(-1, len(names))
        for k in text_cols:
            start = seps[:, k - 1] + 1 if k else np.r_[0, seps[:-1, -1] + 1]
            length = seps[:, k] - start
            w = max(int(length.max()), 1)
            idx = start[:, None] + np.arange(w)
            grid = np.where(np.arange(w) < length[:, None], buf[np.minimum(idx, buf.size - 1)], 0).astype(np.uint8)
            out[names[k]] = grid.view(f"S{w}").ravel().astype(str)
    return {n: out[n] for n in names}


def read_csv_lenient(data: bytes, header) -> tuple[dict[str, np.ndarray], int]:
    """Columns ``header`` of damaged CSV text, row by row: a row that does not parse (wrong field
    count, not a number, not UTF-8, an absurd integer) is skipped. Returns the columns and the
    number of rows skipped; the header line and a trailing partial line are not counted."""
    import csv

    names = list(header)
    kinds = [int if n in _INT_COLUMNS else str if n in _STR_COLUMNS else float for n in names]
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        lines.pop()  # the trailing line without its newline (a killed run)
    if lines and lines[0].strip() == ",".join(names).encode():
        lines = lines[1:]
    rows, skipped = [], 0
    for raw in lines:
        try:
            fields = next(csv.reader([raw.decode("utf-8")]))
            if len(fields) != len(names):
                raise ValueError("wrong number of fields")
            row = [kind(f) for kind, f in zip(kinds, fields)]
            if any(kind is int and not -(2**63) <= v < 2**63 for kind, v in zip(kinds, row)):
                raise ValueError("integer out of range")
            rows.append(row)
        except (ValueError, UnicodeDecodeError, StopIteration, csv.Error):
            skipped += 1
    dtypes = [np.int64 if k is int else str if k is str else np.float64 for k in kinds]
    cols = {n: np.array([r[k] for r in rows], dtype=d) if rows else np.empty(0, dtype=d)
            for k, (n, d) in enumerate(zip(names, dtypes))}
    return cols, skipped


def _read_quoted(body: bytes, names, dtypes) -> dict[str, np.ndarray]:
    """Per-row path for files with quoted text (events.csv: few rows)."""
    import csv

    rows = list(csv.reader(io.StringIO(body.decode(), newline="")))
    if any(len(r) != len(names) for r in rows):
        raise ValueError("rows with a wrong number of fields")
    return {n: np.array([r[k] for r in rows], dtype=d) for k, (n, d) in enumerate(zip(names, dtypes))}
