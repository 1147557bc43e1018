"""``cpm-traffic vehicle`` checks every option before Cyclone sees it.

Each bad option is one line naming it, exit 2, no traceback, and at once: checked before Cyclone
sees it, since some (a bad peer address) abort the process inside Cyclone when unchecked (that one
runs as a process of its own) and others (``--x nan``) would start a car that never stops.
"""

import subprocess
import sys
from pathlib import Path

import pytest

from cpm_traffic.cli import main
from cpm_traffic.dds.cli import add_vehicle_parser, check_args
from cpm_traffic.errors import InputError

ROOT = Path(__file__).resolve().parents[2]


def vehicle(*args):
    return subprocess.run([sys.executable, "-m", "cpm_traffic.cli", "vehicle", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=60)


def test_a_bad_peer_address_in_a_process_is_one_line_and_exit_2():
    """Unchecked, Cyclone aborts the process on it: so a process of its own."""
    p = vehicle("--id", "1", "--peers", "not an address", "--duration", "0.1")
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr and "--peers 'not an address'" in lines[0]


def test_a_bad_domain_through_the_command_line_is_one_line_and_exit_2(capsys):
    """Unchecked, Cyclone raises a "Non specific error": the command line's boundary would make it exit 1."""
    assert main(["vehicle", "--id", "1", "--domain", "300", "--duration", "0.1"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--domain 300" in lines[0]


def _args(*argv):
    import argparse

    p = argparse.ArgumentParser()
    add_vehicle_parser(p.add_subparsers(dest="command"))
    return p.parse_args(["vehicle", *argv])


@pytest.mark.parametrize("argv, says", [
    (["--id", "256"], "--id 256"), (["--id", "-1"], "--id -1"),
    (["--domain", "-1"], "--domain -1"), (["--domain", "233"], "--domain 233"),
    (["--peers", "10.0.0.1", "bad host!"], "'bad host!'"), (["--peers", "10.0.0.1:99999"], "port"),
    (["--peers", "999.1.1.1"], "'999.1.1.1'"),
    (["--config", "/nonexistent/cyclone.xml"], "no such file"), (["--config", "<CycloneDDS>"], "not valid XML"),
    (["--config", "<Other/>"], "<CycloneDDS>"),
    (["--x", "nan"], "--x nan"), (["--yaw", "inf"], "--yaw inf"), (["--duration", "-1"], "--duration -1"),
    (["--duration", "nan"], "--duration nan"), (["--drop-commands", "2"], "--drop-commands 2"),
    (["--offset-ms", "25"], "--offset-ms 25"), (["--log-level", "BOGUS"], "--log-level 'BOGUS'"),
])
def test_bad_dds_options_are_named(argv, says):
    if "--id" not in argv:
        argv = ["--id", "1", *argv]
    with pytest.raises(InputError) as exc:
        check_args(_args(*argv))
    assert says in str(exc.value)


@pytest.mark.parametrize("argv", [
    ["--id", "0"], ["--id", "255", "--domain", "232"], ["--id", "3", "--peers", "192.168.1.2", "lab-pc.local", "[::1]:7400"],
    ["--id", "3", "--config", "<CycloneDDS><Domain id='any'/></CycloneDDS>"], ["--id", "1", "--log-level", "debug"],
    ["--id", "1", "--duration", "5", "--drop-commands", "1", "--offset-ms", "19.5"],
])
def test_good_dds_options_pass(argv):
    check_args(_args(*argv))
