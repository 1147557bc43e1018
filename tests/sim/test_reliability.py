"""No traceback, no silent success, no lost or mixed-up data: agents, outputs, signals, report, edges.

Each test drives the command line as a user would (``cpm_traffic.cli.main`` in this process, or
``python -m cpm_traffic.cli`` where a signal, an abort or a second process is part of the case)
and checks the exit status, the one line on stderr and what is left in the output folder.
"""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cpm_traffic.cli import main
from cpm_traffic.sim.outputs import OutputError, OutputFolder
from cpm_traffic.sim.recorder import read_csv
from cpm_traffic.sim import runner  # noqa: F401 - imported up front: the timing below is the check, not the import

ROOT = Path(__file__).resolve().parents[2]
TICK_S = 0.02


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "cpm_traffic.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


def one_line(stderr: str) -> str:
    """The single stderr line a failing command may print (and never a traceback)."""
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr and len(lines) == 1, stderr
    return lines[0]


def scenario(tmp_path, **keys) -> str:
    keys = {"network": "grid:3x3", "vehicles": 4, "duration": 3.0, **keys}
    text = "".join(f"{k} = {json.dumps(v)}\n" for k, v in keys.items())
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A short clean run's folder (3 s, 4 cars on grid:3x3)."""
    out = tmp_path_factory.mktemp("run") / "out"
    assert main(["run", "--net", "grid:3x3", "--vehicles", "4", "--duration", "3", "--out", str(out), "-q"]) == 0
    return out


# --- 1: the agent loader checks before it calls -----------------------------------------------------

@pytest.mark.parametrize("agent", ["sys:exit", "os:system", "builtins:object"])
def test_an_agent_that_is_not_an_agent_class_is_refused_before_it_is_called(tmp_path, capsys, agent):
    assert main(["run", scenario(tmp_path, agent=agent), "--out", str(tmp_path / "o"), "-q"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "not a subclass" in line and agent in line


def test_an_agent_that_would_abort_the_process_is_refused(tmp_path):
    p = cli("run", scenario(tmp_path, agent="os:abort"), "--out", str(tmp_path / "o"), "-q")
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "not a subclass" in one_line(p.stderr)


# --- 2: an exception in the loop keeps the rows and says where ---------------------------------------

def test_an_agent_that_raises_keeps_the_rows_and_writes_a_crashed_summary(tmp_path, capsys):
    out = tmp_path / "o"
    toml = scenario(tmp_path, agent="tests.support.bad_agents:RaisingAgent", duration=60.0)
    assert main(["run", toml, "--out", str(out), "-q"]) == 1
    line = one_line(capsys.readouterr().err)
    assert "planner exploded on purpose" in line and str(out / "error.log") in line
    assert "Traceback" in (out / "error.log").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["crashed"] == "RuntimeError: planner exploded on purpose"
    states = read_csv(out / "states.csv")
    ticks = len(set(states["t_ns"].tolist()))
    assert ticks > 50 and abs(ticks - summary["simulated_s"] / TICK_S) <= 1  # every simulated tick is there
    assert read_csv(out / "commands.csv")["t_ns"].size > 0
    assert main(["-v", "run", toml, "--out", str(out), "-q"]) == 1  # -v: the traceback as well
    assert "Traceback" in capsys.readouterr().err


# --- 3 and 4: one run per folder; signals stop a run with its data and a non-zero status -----------

def _start_long_run(out: Path):
    p = subprocess.Popen([sys.executable, "-m", "cpm_traffic.cli", "run", "--net", "grid:3x3", "--vehicles", "4",
                          "--duration", "3600", "--out", str(out), "-q"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        f = out / "states.csv"
        if f.is_file() and f.stat().st_size > 50_000:
            return p
        time.sleep(0.2)
    p.kill()
    raise AssertionError("the run never got going")


def test_a_second_run_on_a_busy_folder_is_refused_and_sigterm_keeps_the_first_runs_data(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "run.json").write_text("{}")  # a previous run's folder: its summary and plots are stale now
    (out / "summary.json").write_text('{"stale": true}')
    (out / "paths.png").write_bytes(b"stale")
    p = _start_long_run(out)
    try:
        assert not (out / "summary.json").exists() and not (out / "paths.png").exists()
        assert main(["run", "--net", "grid:3x3", "--vehicles", "2", "--duration", "1", "--out", str(out), "-q"]) == 2
        assert "in use by another run" in one_line(capsys.readouterr().err)
        assert main(["report", str(out)]) == 2
        assert "being written by a running run" in one_line(capsys.readouterr().err)
        p.send_signal(signal.SIGTERM)
        stdout, stderr = p.communicate(timeout=120)
    finally:
        p.kill()
    assert p.returncode == 143, stderr
    assert "SIGTERM" in one_line(stderr)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["signal"] == "SIGTERM"
    ticks = len(set(read_csv(out / "states.csv")["t_ns"].tolist()))
    assert abs(ticks - summary["simulated_s"] / TICK_S) <= 1 and summary["ticks"] == ticks
    assert main(["report", str(out)]) == 0  # the lock went with the run
    assert capsys.readouterr().out.splitlines()[0] == stdout.splitlines()[0]  # report prints run's line


@pytest.mark.parametrize("inherited", ["default", "ignored"])
def test_ctrl_c_during_start_up_is_one_line_and_130(tmp_path, inherited):
    """Also where the process inherited SIGINT ignored, as a background job of a non-interactive
    shell does (a test runner started with ``&``)."""
    out = tmp_path / "o"
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if inherited == "ignored" else None
    p = subprocess.Popen([sys.executable, "-m", "cpm_traffic.cli", "run", "--net", "grid:16x16", "--vehicles", "200",
                          "--duration", "60", "--out", str(out), "-q"], cwd=ROOT, preexec_fn=ignore,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / ".lock").exists() and time.monotonic() < deadline:  # taken just before SUMO starts
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stderr
    assert one_line(stderr) == "cpm-traffic: interrupted (SIGINT)"
    assert not (out / "run.json").exists()  # (still in start-up: no outputs opened)


def test_ctrl_c_that_lands_in_exec_code_during_start_up_is_still_130(tmp_path):
    """``python -m``: CPython takes a KeyboardInterrupt that left ``exec``'d code for unhandled and
    would end the process by SIGINT, after the one line (see cli._forget_caught_interrupt)."""
    toml = scenario(tmp_path, agent="tests.support.bad_agents:CtrlCInExecAgent")
    p = cli("run", toml, "--out", str(tmp_path / "o"), "-q")
    assert p.returncode == 130, (p.returncode, p.stderr)
    assert one_line(p.stderr) == "cpm-traffic: interrupted (SIGINT)"
    assert not (tmp_path / "o" / "run.json").exists()


# the ``cpm-traffic`` script's own lines, with a Ctrl-C that lands as it imports cli.py
CTRL_C_WHILE_IMPORTING = """
import os, signal, sys

class CtrlCOnImport:
    def find_spec(self, name, path=None, target=None):
        if name == "cpm_traffic.cli":  # after the package, before any line of cli.py
            os.kill(os.getpid(), signal.SIGINT)
        return None

sys.meta_path.insert(0, CtrlCOnImport())
sys.argv = ["cpm-traffic", "--help"]
from cpm_traffic.cli import main
sys.exit(main())
"""


def test_ctrl_c_while_the_command_imports_its_modules_is_one_line_and_130():
    p = subprocess.run([sys.executable, "-c", CTRL_C_WHILE_IMPORTING], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 130, p.stderr
    assert one_line(p.stderr) == "cpm-traffic: interrupted (SIGINT)"
    assert p.stdout == ""  # it stopped before the help


def test_stale_summary_and_plots_are_removed_when_a_folder_is_reused(tmp_path):
    (tmp_path / "run.json").write_text("{}")
    for name in ("summary.json", "paths.png", "speed.png", "tracking_error.png"):
        (tmp_path / name).write_text("old")
    folder = OutputFolder.open(tmp_path)
    try:
        assert sorted(p.name for p in tmp_path.iterdir()) == [".lock", "run.json"]
        with pytest.raises(OutputError, match="in use by another run"):
            OutputFolder.open(tmp_path)
    finally:
        folder.release()
    OutputFolder.open(tmp_path).release()


# --- 5: a bad --out is one line, before SUMO starts -------------------------------------------------

def test_bad_output_folders_are_named_before_the_run_starts(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("x")
    cases = {a_file: "is a file", a_file / "sub": "which is a file", Path("/proc/self/cpm_out"): "cannot be made",
             foreign: "no run wrote it"}
    for out, what in cases.items():
        t0 = time.perf_counter()
        # the CPM Lab map with 20 cars and a 10-minute duration: seconds of start-up if it got that far
        assert main(["run", "--out", str(out), "-q"]) == 2
        assert what in one_line(capsys.readouterr().err)
        assert time.perf_counter() - t0 < 2.0
    assert (foreign / "thesis.tex").read_text() == "x" and sorted(p.name for p in foreign.iterdir()) == ["thesis.tex"]


def test_a_run_bigger_than_the_free_space_is_refused(tmp_path):
    free = shutil.disk_usage(tmp_path).free
    with pytest.raises(OutputError, match="MB free"):
        OutputFolder.open(tmp_path / "o", needed_bytes=2 * free)


# --- 6: report on damaged folders ------------------------------------------------------------------

def _damaged(finished_run, tmp_path, how):
    d = tmp_path / "d"
    shutil.copytree(finished_run, d)
    states = (d / "states.csv").read_bytes()
    if how == "short rows":
        (d / "states.csv").write_bytes(states + b"1,2,3\n4\n")
    elif how == "garbage rows":
        cut = states.index(b"\n", 4000) + 1  # between two rows
        (d / "states.csv").write_bytes(states[:cut] + b"x,y,z,w,v,u,t\n" + states[cut:] + b"nan,,,,,,\n")
    elif how == "binary":
        (d / "commands.csv").write_bytes(bytes(range(256)) * 20)
    elif how == "missing commands":
        (d / "commands.csv").unlink()
    elif how == "0-byte":
        for name in ("states.csv", "events.csv"):
            (d / name).write_bytes(b"")
    elif how == "corrupt run.json":
        (d / "run.json").write_text('{"network_file": ')
    return d


@pytest.mark.parametrize("how, says", [("short rows", "states.csv: 2 bad rows skipped"),
                                       ("garbage rows", "states.csv: 2 bad rows skipped"),
                                       ("binary", "commands.csv:"), ("missing commands", "commands.csv: missing"),
                                       ("0-byte", "states.csv: empty"), ("corrupt run.json", "run.json: unreadable")])
def test_report_reads_damaged_folders_and_says_what_it_skipped(finished_run, tmp_path, capsys, how, says):
    d = _damaged(finished_run, tmp_path, how)
    assert main(["report", str(d)]) == 0
    captured = capsys.readouterr()
    assert says in one_line(captured.err)
    assert captured.out.startswith("cars=")
    assert json.loads((d / "summary.json").read_text())["damaged_files"]


def test_report_prints_runs_summary_line_and_gates_like_run(finished_run, tmp_path, capsys):
    summary = json.loads((finished_run / "summary.json").read_text())
    assert main(["report", str(finished_run)]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("cars=4 collisions=0 ") and "None" not in line.split(" real_time_factor")[0]
    assert json.loads((finished_run / "summary.json").read_text())["tracking_error"] == summary["tracking_error"]
    d = tmp_path / "collided"
    shutil.copytree(finished_run, d)
    with open(d / "events.csv", "a") as f:
        f.write("1000000000,0,collision,1.000000,cars 0 and 1 overlap\n")
    assert main(["report", str(d)]) == 3
    captured = capsys.readouterr()
    assert "collisions=1" in captured.out and one_line(captured.err).startswith("SAFETY: 1 collisions")


def test_report_names_a_bad_net_or_folder(finished_run, tmp_path, capsys):
    bad_net = tmp_path / "bad.net.xml"
    bad_net.write_text("<net>")
    for args, what in ((["--net", str(bad_net)], "cannot be read as a SUMO net"),
                       (["--net", str(tmp_path / "none.net.xml")], "does not exist")):
        assert main(["report", str(finished_run), *args]) == 2
        assert what in one_line(capsys.readouterr().err)
    assert main(["report", str(tmp_path / "nowhere")]) == 2
    assert "not a folder" in one_line(capsys.readouterr().err)


# --- 7: agent output that cannot be driven ---------------------------------------------------------

@pytest.mark.parametrize("agent, detail", [("NanAgent", "non-finite point"), ("ShortAgent", "shape (3, 4)")])
def test_agent_output_that_is_not_finite_or_not_one_point_per_car_is_a_safety_break(tmp_path, capsys, agent, detail):
    out = tmp_path / "o"
    # the fault comes after about 1.2 simulated seconds (tests.support.bad_agents.AFTER)
    rc = main(["run", scenario(tmp_path, agent=f"tests.support.bad_agents:{agent}", duration=3.0), "--out", str(out),
               "-q"])
    captured = capsys.readouterr()
    assert rc == 3, captured.err
    assert "agent outputs refused" in one_line(captured.err) and "agent_faults=1" in captured.out
    events = read_csv(out / "events.csv")
    rows = [k for k, kind in enumerate(events["kind"]) if kind == "agent_output"]
    assert len(rows) == 1
    text = events["detail"][rows[0]]
    assert f"tests.support.bad_agents:{agent}" in text and detail in text
    if agent == "NanAgent":
        assert events["vehicle_id"][rows[0]] == 1 and "car 1" in text
    assert main(["report", str(out)]) == 3  # the rebuilt summary gates the same way


# --- 9 (the CLI's part): edges ---------------------------------------------------------------------

def test_edge_inputs_are_one_line_and_exit_2(tmp_path, capsys):
    assert main(["run", "--net", "grid:3000x3000", "--out", str(tmp_path / "o"), "-q"]) == 2
    assert "at most 64 blocks a side" in one_line(capsys.readouterr().err)
    assert main(["run", str(tmp_path), "--out", str(tmp_path / "o"), "-q"]) == 2
    assert "is a folder" in one_line(capsys.readouterr().err)
    assert main(["run", scenario(tmp_path, vehicles=0), "--out", str(tmp_path / "o"), "-q"]) == 2
    assert "'vehicles' = 0" in one_line(capsys.readouterr().err)
    with pytest.raises(SystemExit) as exc:  # the option parser's usage error
        main(["run", "--vehicles", "0", "--out", str(tmp_path / "o"), "-q"])
    assert exc.value.code == 2 and "--vehicles: must be at least 1" in one_line(capsys.readouterr().err)
