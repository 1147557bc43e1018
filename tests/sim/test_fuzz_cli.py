"""Hostile use of the command line: random damage to a run's files for ``report``,
random scenario keys for ``run``. Whatever the input: exit status 0, 2 or 3, at most one line on
stderr, never a traceback."""

import json
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from cpm_traffic.cli import main

FILES = ("states.csv", "commands.csv", "events.csv", "run.json")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fuzz") / "run"
    assert main(["run", "--net", "grid:3x3", "--vehicles", "3", "--duration", "2", "--out", str(out), "-q"]) == 0
    return out


garbage_rows = st.lists(st.one_of(
    st.binary(max_size=40),
    st.lists(st.one_of(st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=6),
                       st.sampled_from(["nan", "inf", "-", "", '"', "trajectory", "collision"])),
             max_size=9).map(lambda row: ",".join(map(str, row)).encode()),
), max_size=6)
damage = st.one_of(
    st.tuples(st.just("truncate"), st.sampled_from(FILES), st.floats(0, 1)),
    st.tuples(st.just("garbage"), st.sampled_from(FILES), garbage_rows),
    st.tuples(st.just("binary"), st.sampled_from(FILES), st.binary(max_size=300)),
    st.tuples(st.just("delete"), st.sampled_from(FILES), st.none()),
)


def _apply(folder: Path, how) -> None:
    kind, name, arg = how
    path = folder / name
    data = path.read_bytes() if path.exists() else b""
    if kind == "truncate":
        path.write_bytes(data[: int(len(data) * arg)])
    elif kind == "garbage":
        rows = data.split(b"\n")
        for k, row in enumerate(arg):
            rows.insert(1 + (k * 7919) % max(1, len(rows) - 1), row)
        path.write_bytes(b"\n".join(rows))
    elif kind == "binary":
        path.write_bytes(arg)
    else:
        path.unlink(missing_ok=True)


def _check(rc: int, err: str) -> None:
    assert rc in (0, 2, 3), err
    assert "Traceback" not in err and len(err.strip().splitlines()) <= 1, err


@settings(max_examples=15, suppress_health_check=[HealthCheck.function_scoped_fixture])  # capsys is read per example
@given(st.lists(damage, min_size=1, max_size=3))
def test_report_of_a_damaged_run_is_a_status_and_one_line(finished_run, tmp_path_factory, capsys, damages):
    folder = tmp_path_factory.mktemp("damaged") / "run"
    shutil.copytree(finished_run, folder)
    for how in damages:
        _apply(folder, how)
    capsys.readouterr()
    rc = main(["report", str(folder)])
    _check(rc, capsys.readouterr().err)


#: near-valid values so that the runs that start are short and some get through every check
scenario_values = {
    "network": st.sampled_from(["grid:2x2", "grid:3x3", "grid:0x3", "grid:99x99", "cpm_lab", "missing.net.xml", ""]),
    "vehicles": st.sampled_from([1, 2, 3, 0, -1, 10**6, 2.5, "3"]),
    "background": st.sampled_from([0, 1, -1, True]),
    "seed": st.integers(-1, 5),
    "agent": st.sampled_from(["default", "os:abort", "sys:exit", "tests.support.bad_agents:NanAgent", "nope:X", "x"]),
    "tracker": st.sampled_from(["cpm_lab", "pure_pursuit", "os:system", "nope"]),
    "transport": st.sampled_from(["sim", "bogus"]),
    "step_length": st.sampled_from([0.1, 0.2, 0.05, 0.0]),
    "trajectory_period": st.sampled_from([0.2, 0.4, 0.3, 0.5]),
    "routes": st.sampled_from(["random", [["a"]], "x"]),
    "record_states": st.booleans(),
    "time_to_teleport": st.sampled_from([-1, 0, 5]),
    "unknown_key": st.integers(),
}
scenarios = st.fixed_dictionaries({"duration": st.sampled_from([0.2, 0.6, 0.2, 0.6, -1.0, float("nan"), "1"])},
                                  optional=scenario_values)


def _toml(keys: dict) -> str:
    def value(v):
        if isinstance(v, float) and v != v:
            return "nan"
        return json.dumps(v)

    return "".join(f"{k} = {value(v)}\n" for k, v in keys.items())


@settings(max_examples=20, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scenarios)
def test_run_of_a_random_scenario_is_a_status_and_one_line(tmp_path_factory, capsys, keys):
    folder = tmp_path_factory.mktemp("scenario")
    (folder / "s.toml").write_text(_toml(keys))
    capsys.readouterr()
    rc = main(["run", str(folder / "s.toml"), "--out", str(folder / "out"), "-q"])
    _check(rc, capsys.readouterr().err)
