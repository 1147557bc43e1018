"""A sweep stopped by Ctrl-C, then killed outright, resumes: only the missing runs execute, and the
table and the runs equal an uninterrupted sweep's."""

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd

from tests.sweep.conftest import ROOT, comparable

CSVS = ("commands.csv", "states.csv", "events.csv")


def _run_metadata(sdir):
    """Each run folder's parsed run.json (one being rewritten reads as absent)."""
    metas = {}
    for p in sdir.glob("*/run.json"):
        try:
            metas[p.parent] = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
    return metas


def _finished(sdir):
    """Run folders whose run ended on its own (an interrupted run writes its summary too)."""
    return {folder.name for folder, meta in _run_metadata(sdir).items()
            if "wall_time_s" in meta and not meta.get("interrupted") and not meta.get("crashed")
            and (folder / "summary.json").is_file()}


def _running(sdir):
    """Run folders whose run has started and not yet ended (run.json without its ending)."""
    return {folder.name for folder, meta in _run_metadata(sdir).items() if "wall_time_s" not in meta}


def _start_and_stop(small_file, out, sdir, sig, ready, jobs=2):
    """Start the sweep, send ``sig`` as soon as ``ready(sdir)`` holds, return (exit status, stderr)."""
    p = subprocess.Popen([sys.executable, "-m", "cpm_traffic.cli", "sweep", str(small_file), "--jobs", str(jobs),
                          "--out", str(out), "-q"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 300
    while not ready(sdir) and p.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    return p.returncode, err


def test_killed_sweep_resumes_with_only_the_missing_runs(small_local, small_file, tmp_path):
    _, reference = small_local
    sdir = tmp_path / "small"
    rc, err = _start_and_stop(small_file, tmp_path, sdir, signal.SIGINT, lambda d: len(_finished(d)) >= 1)
    assert rc == 130 and "interrupted" in err and "resume" in err, (rc, err)
    assert "Traceback" not in err, err  # (stopping the executor's workers under its management thread)
    after_int = _finished(sdir)
    assert 1 <= len(after_int) < 4
    # One run at a time, killed while a run is under way: after one more finished run when one
    # can still finish, otherwise while the last run goes.
    def killable(d):
        more = len(_finished(d) - after_int) >= 1 or len(after_int) == 3
        return more and bool(_running(d) - _finished(d))
    rc, _ = _start_and_stop(small_file, tmp_path, sdir, signal.SIGKILL, killable, jobs=1)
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


HANGING = """\
name = "hanging"
[scenario]
duration = 3.0
vehicles = 2
agent = "tests.support.sweep_agents:SleepingAgent"
[axes]
seed = [0]
"""


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


def test_a_sweep_killed_outright_takes_its_running_worker_with_it(tmp_path):
    """The worker watches the sweep's process itself: it ends with the sweep even while its parent,
    the forkserver (whose exit also ends it, late), is held stopped here."""
    f = tmp_path / "hanging.toml"
    f.write_text(HANGING)
    p = subprocess.Popen([sys.executable, "-m", "cpm_traffic.cli", "sweep", str(f), "--out", str(tmp_path), "-q"],
                         cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    lock = tmp_path / "hanging" / "seed=0" / ".lock"
    end = time.monotonic() + 120
    while not (lock.is_file() and lock.read_text().strip()) and time.monotonic() < end:  # the run holds it
        time.sleep(0.05)
    worker = int(lock.read_text())
    with open(f"/proc/{worker}/stat") as stat:
        forkserver = int(stat.read().rpartition(")")[2].split()[1])
    os.kill(forkserver, signal.SIGSTOP)
    try:
        p.kill()
        p.wait(30)
        end = time.monotonic() + 10
        while _alive(worker) and time.monotonic() < end:
            time.sleep(0.02)
        assert not _alive(worker), "the worker went on after its sweep was killed"
    finally:
        os.kill(forkserver, signal.SIGCONT)  # it sees the sweep gone and exits
        if _alive(worker):
            os.kill(worker, signal.SIGKILL)


def test_ctrl_c_while_runs_are_going_is_one_line_without_a_traceback(tmp_path):
    """Ctrl-C while both workers are mid-run: the executor's workers are stopped under its management
    thread, which must end before the executor's state is cleared (else a TypeError traceback)."""
    sweep = tmp_path / "long.toml"
    sweep.write_text('name = "long"\n[scenario]\nduration = 600.0\nvehicles = 4\nplots = false\n'
                     '[axes]\nseed = {range = [0, 2]}\n')
    p = subprocess.Popen([sys.executable, "-m", "cpm_traffic.cli", "sweep", str(sweep), "--jobs", "2",
                          "--out", str(tmp_path / "out"), "-q"], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 120
    while len(list((tmp_path / "out" / "long").glob("*/commands.csv"))) < 2 and time.monotonic() < end:
        time.sleep(0.2)  # both runs started (their outputs open)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
