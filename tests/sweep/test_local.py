"""A small sweep on 2 local worker processes: every row, the verdict, the outputs, the Python API."""

import io
import json

import pandas as pd

import cpm_traffic
from tests.sweep.conftest import comparable

CSVS = ("commands.csv", "states.csv", "events.csv")


def test_every_run_has_a_row_and_the_sweep_passes(small_local):
    p, sdir = small_local
    assert p.returncode == 0, p.stderr
    assert "4 runs (4 executed, 0 already finished), 4 ok" in p.stdout and "PASS" in p.stdout
    df = pd.read_csv(sdir / "sweep.csv")
    assert list(df["key"]) == [f"seed={s}" for s in range(4)]
    assert list(df["seed"]) == [0, 1, 2, 3]
    assert (df["status"] == "ok").all()
    assert (df[["collisions", "limit_violations", "deactivations"]] == 0).all().all()
    assert (df["ticks"] == 1500).all() and (df["vehicles"] == 5).all()
    assert (df["mean_speed_mps"] > 0).all() and (df["tracking_error_mean_m"] > 0).all()
    # the seeds differ, so the runs do: one figure per run, not one run copied four times
    assert df["live.distance_per_car_mean"].nunique() == 4
    parquet = pd.read_parquet(sdir / "sweep.parquet")
    assert list(parquet["key"]) == list(df["key"]) and list(parquet.columns) == list(df.columns)
    rep = json.loads((sdir / "sweep.json").read_text())
    assert rep["verdict"] == "pass" and rep["runs"] == 4 and rep["failed"] == 0 and rep["worst"] == []
    assert rep["totals"] == {"collisions": 0, "limit_violations": 0, "deactivations": 0}
    assert (sdir / "plot_seed.png").stat().st_size > 10_000
    for key in df["key"]:
        assert (sdir / key / "scenario.toml").is_file()


def test_python_api_skips_finished_runs_and_returns_the_table(small_local, small_file):
    _, sdir = small_local
    before = {k: (sdir / k / "states.csv").stat().st_mtime_ns for k in ("seed=0", "seed=3")}
    df = cpm_traffic.sweep(small_file, sdir.parent)
    assert isinstance(df, pd.DataFrame) and list(df["key"]) == [f"seed={s}" for s in range(4)]
    assert json.loads((sdir / "sweep.json").read_text())["executed"] == 0
    assert {k: (sdir / k / "states.csv").stat().st_mtime_ns for k in before} == before
    as_written = pd.read_csv(io.StringIO(df.to_csv(index=False)))  # the same table, as the CSV holds it
    pd.testing.assert_frame_equal(comparable(as_written), comparable(pd.read_csv(sdir / "sweep.csv")))
