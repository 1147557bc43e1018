"""A sweep stopped by Ctrl-C, then killed outright, resumes: only the missing runs execute, and the
table and the runs equal an uninterrupted sweep's."""

import json
import signal
import subprocess
import sys
import time

import pandas as pd

from tests.sweep.conftest import ROOT, comparable

CSVS = ("commands.csv", "states.csv", "events.csv")


def _finished(sdir):
    """Run folders whose run ended on its own (an interrupted run writes its summary too)."""
    done = set()
    for p in sdir.glob("*/run.json"):
        try:
            meta = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if "wall_time_s" in meta and not meta.get("interrupted") and not meta.get("crashed") \
                and (p.parent / "summary.json").is_file():
            done.add(p.parent.name)
    return done


def _start_and_stop(small_file, out, sdir, sig, wanted, jobs=2):
    p = subprocess.Popen([sys.executable, "-m", "cpm_traffic.cli", "sweep", str(small_file), "--jobs", str(jobs),
                          "--out", str(out), "-q"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 300
    while len(_finished(sdir)) < wanted and p.poll() is None and time.monotonic() < end:
        time.sleep(0.1)
    time.sleep(0.5)  # let the finished run's summary be written whole
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    return p.returncode, err


def test_killed_sweep_resumes_with_only_the_missing_runs(small_local, small_file, tmp_path):
    _, reference = small_local
    sdir = tmp_path / "small"
    rc, err = _start_and_stop(small_file, tmp_path, sdir, signal.SIGINT, 1)
    assert rc == 130 and "interrupted" in err and "resume" in err, (rc, err)
    after_int = _finished(sdir)
    assert 1 <= len(after_int) < 4
    # one run at a time, so that the kill after the next finished run leaves the others unfinished
    rc, _ = _start_and_stop(small_file, tmp_path, sdir, signal.SIGKILL, len(after_int) + 1, jobs=1)
    assert rc == -signal.SIGKILL
    time.sleep(3)  # a worker outliving its sweep would go on writing its run
    before = _finished(sdir)
    assert len(before) < 4, "the sweep finished before it could be killed"
    mtimes = {k: (sdir / k / "summary.json").stat().st_mtime_ns for k in before}
    time.sleep(2)
    assert _finished(sdir) == before, "a worker went on after its sweep was killed"

    p = subprocess.run([sys.executable, "-m", "cpm_traffic.cli", "sweep", str(small_file), "--jobs", "2",
                        "--out", str(tmp_path), "-q"], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    rep = json.loads((sdir / "sweep.json").read_text())
    missing = sorted({f"seed={s}" for s in range(4)} - before)
    assert rep["executed_keys"] == missing and rep["skipped"] == len(before)
    assert {k: (sdir / k / "summary.json").stat().st_mtime_ns for k in before} == mtimes
    pd.testing.assert_frame_equal(comparable(pd.read_csv(sdir / "sweep.csv")),
                                  comparable(pd.read_csv(reference / "sweep.csv")))
    for s in range(4):
        for name in CSVS:
            assert (sdir / f"seed={s}" / name).read_bytes() == (reference / f"seed={s}" / name).read_bytes()
