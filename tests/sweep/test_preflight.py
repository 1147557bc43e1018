"""A setting every run with it would fail on at its start (a missing or damaged network, a bad grid
spec, an agent that does not load, more cars than the net holds) stops the sweep before any run:
one stderr line naming the setting and the reason, exit status 2, no run folder written."""

import pytest

from cpm_traffic.sweep import SweepError, from_dict, preflight, run_sweep
from cpm_traffic.cli import main as cli_main

SWEEP = """\
name = "doomed"
[scenario]
duration = 3.0
vehicles = 4
network = "{network}"
[axes]
seed = {{range = [0, 3]}}
"""


@pytest.mark.parametrize("network, reason", [
    ("missing.net.xml", "network file not found"),
    ("corrupt.net.xml", "is not valid XML"),
    ("grid:3by3", "bad grid spec 'grid:3by3'"),
])
def test_a_bad_network_stops_the_sweep_before_any_run(tmp_path, capsys, network, reason):
    (tmp_path / "corrupt.net.xml").write_text("<net><edge id=")
    f = tmp_path / "doomed.toml"
    f.write_text(SWEEP.format(network=network))
    code = cli_main(["sweep", str(f), "--jobs", "2", "--out", str(tmp_path / "runs"), "-q"])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"cpm-traffic: {f}: every run with network = \"{network}\" (3 runs, e.g. seed=0)")
    assert reason in lines[0]
    assert out == ""
    assert not (tmp_path / "runs").exists()  # not one run started


def _sweep(**data):
    return from_dict({"scenario": {"duration": 3.0, "vehicles": 4}, **data}, name="doomed")


def test_only_the_runs_with_the_bad_setting_are_named():
    sw = _sweep(axes={"network": ["cpm_lab", "grid:1x1"], "seed": {"range": [0, 5]}})
    with pytest.raises(SweepError, match=r'every run with network = "grid:1x1" \(5 runs, e.g. network=grid_1x1,seed=0\) '
                                         r"would fail at its start: grid:1x1: grid needs at least 2x2 blocks"):
        preflight.check(sw)
    preflight.check(sw, [r for r in sw.runs if r.values["network"] == "cpm_lab"])  # the good ones pass


def test_too_many_cars_and_an_agent_that_does_not_load_are_found_before_the_sweep(tmp_path):
    with pytest.raises(SweepError, match=r'network = "cpm_lab", vehicles = 500 \(run vehicles=500\) would fail at its '
                                         r"start: 500 cars do not fit on cpm_lab"):
        run_sweep(_sweep(axes={"vehicles": [4, 500]}), tmp_path / "runs")
    with pytest.raises(SweepError, match=r"agent = \"nosuchmodule:Agent\" \(2 runs, e.g. seed=0\) would fail at its "
                                         r"start: agent 'nosuchmodule:Agent' cannot be loaded"):
        run_sweep(_sweep(scenario={"duration": 3.0, "agent": "nosuchmodule:Agent"}, axes={"seed": [0, 1]}),
                  tmp_path / "runs")
    assert not (tmp_path / "runs").exists()

