"""Sweep files: axes expand to keyed runs in a stable order; a bad file is one line and exit 2."""

import pytest
from hypothesis import given, strategies as st

from cpm_traffic.sweep import spec
from cpm_traffic.cli import main as cli_main
from tests.sweep.conftest import cli


@given(start=st.integers(0, 50), length=st.integers(1, 30), step=st.integers(1, 7),
       vehicles=st.lists(st.integers(1, 40), min_size=1, max_size=4, unique=True))
def test_product_of_axes_gives_one_run_per_combination_ordered_by_value(start, length, step, vehicles):
    stop = start + length
    sw = spec.from_dict({"axes": {"seed": {"range": [start, stop, step]}, "vehicles": vehicles}})
    seeds = list(range(start, stop, step))
    assert len(sw.runs) == len(seeds) * len(vehicles)
    assert [(r.values["seed"], r.values["vehicles"]) for r in sw.runs] == sorted(
        (s, v) for s in seeds for v in vehicles)
    for r in sw.runs:
        assert r.key == f"seed={r.values['seed']},vehicles={r.values['vehicles']}"
        assert (r.scenario.seed, r.scenario.vehicles) == (r.values["seed"], r.values["vehicles"])
    assert len({r.key for r in sw.runs}) == len(sw.runs)


def test_keys_are_file_name_safe_and_list_runs_keep_their_keys():
    sw = spec.from_dict({"scenario": {"duration": 5.0},
                         "runs": [{"network": "grid:3x3", "seed": 1}, {"seed": 10}, {"seed": 2}]})
    assert [r.key for r in sw.runs] == ["seed=2", "seed=10", "network=grid_3x3,seed=1"]
    assert all(r.scenario.duration == 5.0 for r in sw.runs)
    assert sw.axes == ("network", "seed")


def test_base_scenario_file_and_overrides(tmp_path):
    (tmp_path / "base.toml").write_text('vehicles = 7\nduration = 30.0\n')
    sw = spec.from_dict({"base": "base.toml", "scenario": {"duration": 4.0}, "axes": {"seed": [1]}},
                        base_dir=tmp_path)
    assert (sw.runs[0].scenario.vehicles, sw.runs[0].scenario.duration) == (7, 4.0)


@pytest.mark.parametrize("text, message", [
    ("[axes]\nseed = {range = [0]}\n", "range must be 2 or 3 integers"),
    ("[axes]\nspeed = [1, 2]\n", "unknown scenario key(s) 'speed'"),
    ("[axes]\nvehicles = [-1]\n", "run vehicles=-1: scenario key 'vehicles' = -1 is outside"),
    ("[axes]\nseed = []\n", "axis 'seed' has no values"),
    ("[scenario]\nduration = 5.0\n", "not neither"),
    ("[axes]\nseed = [1]\n[[runs]]\nseed = 2\n", "not both"),
    ("colour = 1\n[axes]\nseed = [1]\n", "unknown key(s) 'colour'"),
    ("[axes\n", "is not valid TOML"),
    ('base = "missing.toml"\n[axes]\nseed = [1]\n', "base scenario file"),
    ("[axes]\nnetwork = ['a:b', 'a/b']\n", "share the folder name 'network=a_b'"),
])
def test_bad_sweep_file_is_one_line_and_exit_2(tmp_path, capsys, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    code = cli_main(["sweep", str(f), "--out", str(tmp_path / "runs")])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "runs").exists()


def test_bad_options_are_exit_2(tmp_path, capsys):
    f = tmp_path / "ok.toml"
    f.write_text("[axes]\nseed = [1]\n")
    for options in (["--jobs", "0"], ["--timeout", "-3"]):
        with pytest.raises(SystemExit) as stopped:  # the argument parser's one line
            cli_main(["sweep", str(f), *options])
        assert stopped.value.code == 2, options
        assert capsys.readouterr().err.count("\n") == 1, options
    assert cli_main(["sweep", str(tmp_path / "nope.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_missing_extra_is_one_line_naming_it(tmp_path):
    fake = tmp_path / "site"
    (fake / "pandas").mkdir(parents=True)
    (fake / "pandas" / "__init__.py").write_text("raise ImportError('No module named pandas')\n")
    f = tmp_path / "ok.toml"
    f.write_text("[axes]\nseed = [1]\n")
    import os

    p = cli("sweep", f, "--out", tmp_path / "runs", env={**os.environ, "PYTHONPATH": str(fake)})
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert "pandas" in p.stderr and "cpm_traffic[sweep]" in p.stderr
