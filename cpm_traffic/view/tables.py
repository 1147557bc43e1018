"""A run folder's tables as pandas DataFrames, and as Parquet files.

The CSVs stay the record the loop streams (a killed run leaves them readable
up to their last whole line, see :func:`cpm_traffic.sim.recorder.read_csv`);
this module only reads them, so it works on any run folder.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from cpm_traffic.sim.recorder import read_csv

__all__ = ["Run", "load_run", "write_parquet", "RunError", "TABLES"]

#: tables every run has, then the ones written only when the run has them
TABLES = ("states", "commands", "events")
OPTIONAL_TABLES = ("background", "traffic_lights")
_CATEGORIES = {"mode", "kind", "tls"}  # few distinct values: pandas categoricals


class RunError(ValueError):
    """A folder that holds no run; the message names the folder."""


def _pandas():
    try:
        import pandas as pd
    except ImportError:  # pragma: no cover - pandas comes with the core dependencies
        raise RunError("load_run needs pandas: pip install 'cpm_traffic[view]'") from None
    return pd


@dataclass
class Run:
    """One run's tables (pandas DataFrames) and its summary and metadata (dicts)."""

    path: Path
    states: "object"
    commands: "object"
    events: "object"
    summary: dict
    metadata: dict
    extra: dict = field(default_factory=dict)  #: background / traffic_lights when recorded

    @property
    def background(self):
        return self.extra.get("background")

    @property
    def traffic_lights(self):
        return self.extra.get("traffic_lights")

    def tables(self) -> dict:
        """Every table this run has, by name."""
        return {"states": self.states, "commands": self.commands, "events": self.events, **self.extra}


def _frame(path: Path):
    pd = _pandas()
    cols = read_csv(path)
    df = pd.DataFrame(cols)
    for name in df.columns:
        if name in _CATEGORIES:
            df[name] = df[name].astype("category")
        elif df[name].dtype == object:
            df[name] = df[name].astype("string")
    return df


def _json(path: Path) -> dict:
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RunError(f"{path}: not valid JSON ({exc})") from None


def load_run(run_dir) -> Run:
    """The tables of the run in ``run_dir`` with typed columns: ids and times int64, poses and
    speeds float64, mode / kind categorical, text as strings. A killed run loads up to the last
    whole row of each CSV; a missing summary.json gives an empty dict."""
    run_dir = Path(run_dir)
    if not (run_dir / "states.csv").is_file() and not (run_dir / "commands.csv").is_file():
        raise RunError(f"{run_dir} holds no run (no states.csv or commands.csv)")
    tables = {}
    for name in TABLES + OPTIONAL_TABLES:
        path = run_dir / f"{name}.csv"
        if path.is_file():
            try:
                tables[name] = _frame(path)
            except ValueError as exc:
                raise RunError(f"{path}: {exc}") from None
        elif name in TABLES:
            tables[name] = _frame_empty(name)
    return Run(run_dir, tables.pop("states"), tables.pop("commands"), tables.pop("events"),
               _json(run_dir / "summary.json"), _json(run_dir / "run.json"), tables)


def _frame_empty(name: str):
    from cpm_traffic.sim import recorder

    pd = _pandas()
    header = {"states": recorder.STATES_HEADER, "commands": recorder.COMMANDS_HEADER,
              "events": recorder.EVENTS_HEADER}[name]
    return pd.DataFrame({c: pd.Series([], dtype="int64" if c in ("t_ns", "send_time_ns", "vehicle_id") else
                                      "string" if c in ("mode", "kind", "detail") else "float64") for c in header})


def write_parquet(run_dir, out_dir=None) -> list[Path]:
    """Each table of the run as ``<table>.parquet`` in ``out_dir`` (default: the run folder)."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise RunError("Parquet output needs pyarrow: pip install 'cpm_traffic[view]'") from None
    run = load_run(run_dir)
    out = Path(out_dir) if out_dir is not None else run.path
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, df in run.tables().items():
        path = out / f"{name}.parquet"
        df.to_parquet(path, index=False)
        written.append(path)
    return written
