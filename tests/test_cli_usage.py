"""Usage errors of every command line (``cpm-traffic`` with its subcommands, the standalone
``cpm_traffic.dds.cli``, the CommonRoad converter): one stderr line naming the problem and
pointing to ``--help``, exit status 2, nothing on stdout."""

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from cpm_traffic import cli
from cpm_traffic.dds import cli as dds_cli
from cpm_traffic.network import commonroad

ROOT = Path(__file__).resolve().parents[1]


def usage_error(main, argv, capsys) -> str:
    """The one stderr line ``main(argv)`` prints before exiting with status 2."""
    with pytest.raises(SystemExit) as stop:
        main(argv)
    out, err = capsys.readouterr()
    assert stop.value.code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and out == "", err
    return lines[0]


@pytest.mark.parametrize("main, argv, says", [
    (cli.main, [], "cpm-traffic: the following arguments are required: command"),
    (cli.main, ["frobnicate"], "invalid choice: 'frobnicate'"),
    (cli.main, ["--frobnicate", "run"], "unrecognized arguments: --frobnicate"),
    (cli.main, ["run", "--vehicles", "0"], "cpm-traffic run: argument --vehicles: must be at least 1, got 0"),
    (cli.main, ["run", "--duration", "soon"], "cpm-traffic run: argument --duration: expected a number of seconds"),
    (cli.main, ["run", "--transport", "udp"], "cpm-traffic run: argument --transport: invalid choice: 'udp'"),
    (cli.main, ["run", "a.toml", "b.toml"], "unrecognized arguments: b.toml"),
    (cli.main, ["report"], "cpm-traffic report: the following arguments are required: out"),
    (cli.main, ["report", "out", "--format", "xls"], "cpm-traffic report: argument --format: invalid choice"),
    (cli.main, ["net-info"], "cpm-traffic net-info: the following arguments are required: net"),
    (cli.main, ["sweep", "s.toml", "--jobs", "-3"], "cpm-traffic sweep: argument --jobs: must be at least 1"),
    (cli.main, ["view", "out", "--fps", "ten"], "cpm-traffic view: argument --fps: invalid float value: 'ten'"),
    (cli.main, ["track", "square"], "cpm-traffic track: argument shape: invalid choice: 'square'"),
    (cli.main, ["vehicle"], "cpm-traffic vehicle: the following arguments are required: --id"),
    (cli.main, ["vehicle", "--id", "1", "--loopback", "--peers", "a"], "not allowed with argument --loopback"),
    (dds_cli.main, ["vehicle", "--id", "one"], "cpm-traffic vehicle: argument --id: invalid int value: 'one'"),
    (dds_cli.main, [], "cpm-traffic: the following arguments are required: command"),
    (commonroad.main, ["map.xml"], "the following arguments are required: outdir"),
])
def test_a_usage_error_is_one_line_pointing_to_help(main, argv, says, capsys):
    line = usage_error(main, argv, capsys)
    assert says in line, line
    prog = line.split(": ", 1)[0]
    assert line.endswith(f"(see {prog} --help)"), line


@given(value=st.one_of(st.integers(max_value=0).map(str), st.text(max_size=8).filter(lambda s: not s.strip().isdigit())))
def test_any_bad_vehicle_count_is_one_line(value):
    """Numbers below 1 and text that is no whole number: the same one line, never argparse's usage block."""
    err = io.StringIO()
    with pytest.raises(SystemExit) as stop, contextlib.redirect_stderr(err):
        cli.main(["run", f"--vehicles={value}"])
    assert stop.value.code == 2
    lines = err.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cpm-traffic run: argument --vehicles: "), lines
    assert lines[0].endswith("(see cpm-traffic run --help)")


def test_the_installed_entry_point_prints_one_line_and_exits_2():
    """As a process: the exit status the shell sees, and no usage block on stderr."""
    p = subprocess.run([sys.executable, "-m", "cpm_traffic.cli", "run", "--vehicles", "0"], capture_output=True,
                       text=True, cwd=ROOT, timeout=60)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.splitlines() == ["cpm-traffic run: argument --vehicles: must be at least 1, got 0 "
                                     "(see cpm-traffic run --help)"]


@pytest.mark.parametrize("where", ["missing.net.xml", "."])
def test_a_network_that_is_no_file_is_named_before_the_simulator_loads(where, tmp_path):
    """One line and 2, without loading SUMO or the compiled kernels (a second, before)."""
    probe = ("import sys; from cpm_traffic.cli import main; code = main(sys.argv[1:]); "
             "print(sorted(m for m in ('libsumo', 'numba', 'cpm_traffic.sim.runner') if m in sys.modules)); "
             "sys.exit(code)")
    p = subprocess.run([sys.executable, "-c", probe, "run", "--net", where, "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=tmp_path, timeout=60,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2, p.stderr
    assert p.stderr.splitlines() in ([f"cpm-traffic: network file not found: {tmp_path / 'missing.net.xml'}"],
                                     [f"cpm-traffic: network path {tmp_path} is not a file"]), p.stderr
    assert p.stdout.strip() == "[]"
    assert not (tmp_path / "o").exists()
