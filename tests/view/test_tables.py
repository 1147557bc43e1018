"""load_run: the run's tables as typed DataFrames, equal to the CSVs; partial CSVs; Parquet."""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import cpm_traffic
from cpm_traffic.sim.recorder import read_csv
from cpm_traffic.view.tables import RunError, load_run

from tests.view.conftest import ROOT, cli


def test_load_run_equals_the_csvs(default_run):
    run = cpm_traffic.load_run(default_run)
    for name in ("states", "commands", "events"):
        cols = read_csv(default_run / f"{name}.csv")
        df = getattr(run, name)
        assert list(df.columns) == list(cols)
        assert len(df) == len(next(iter(cols.values())))
        for c, v in cols.items():
            if v.dtype.kind in "if":
                assert df[c].dtype == v.dtype, c
                np.testing.assert_array_equal(df[c].to_numpy(), v)
            else:
                assert df[c].astype(str).tolist() == v.tolist(), c
    assert len(run.states) == 20 * 3000
    assert run.states["mode"].dtype == "category"
    assert run.summary["vehicles"] == 20 and run.summary["ticks"] == 3000
    assert run.metadata["vehicles"] == 20


def test_a_killed_runs_partial_csvs_load(run_copy):
    path = run_copy / "states.csv"
    data = path.read_bytes()
    cut = data[: len(data) // 2]
    cut = cut[: cut.rfind(b"\n") + 15]  # ends inside a row, as a SIGKILL can leave it
    path.write_bytes(cut)
    (run_copy / "summary.json").unlink()
    run = load_run(run_copy)
    assert len(run.states) == cut.count(b"\n") - 1  # whole rows only (the header is not one)
    assert run.summary == {}
    full = pd.read_csv(run_copy / "commands.csv")
    assert len(run.commands) == len(full)


def test_load_run_of_a_folder_without_a_run(tmp_path):
    with pytest.raises(RunError, match="holds no run"):
        load_run(tmp_path)
    proc = cli("report", tmp_path, "--format", "parquet", check=False)
    assert proc.returncode == 2 and "holds no run" in proc.stderr and "Traceback" not in proc.stderr


def test_report_writes_parquet_tables_equal_to_load_run(run_copy):
    proc = cli("report", run_copy, "--format", "parquet")
    assert "states.parquet" in proc.stdout
    run = load_run(run_copy)
    for name in ("states", "commands", "events"):
        back, df = pd.read_parquet(run_copy / f"{name}.parquet"), getattr(run, name)
        if len(df):
            pd.testing.assert_frame_equal(back, df, check_categorical=False)
        else:  # (an empty categorical comes back as object)
            assert list(back.columns) == list(df.columns) and len(back) == 0
    assert len(pd.read_parquet(run_copy / "states.parquet")) == 20 * 3000


def test_pyarrow_is_the_version_libsumo_accepts_and_a_run_with_both_warns_nothing(tmp_path):
    """libsumo 1.28 ships libarrow 23; a different pyarrow in the same process makes it warn."""
    import pyarrow

    assert pyarrow.__version__.split(".")[0] == "23"
    script = (
        "import pyarrow, pyarrow.parquet\n"
        "from cpm_traffic.sim.scenario import Scenario\n"
        "from cpm_traffic.sim.runner import run\n"
        "from cpm_traffic.view.tables import write_parquet\n"
        f"run(Scenario(duration=2.0, vehicles=4), {str(tmp_path)!r}, progress=False)\n"
        f"print(len(write_parquet({str(tmp_path)!r})))\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "3"
    assert proc.stderr.strip() == "", proc.stderr
