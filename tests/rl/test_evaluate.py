"""``agents/evaluate.py`` with constant policies (no Ray, no torch) and the scripts' bad input
(each case through the script's ``main`` here, one case per script as a process of its own).

The checkpoint path (a trained policy reloaded in a fresh process) is in ``test_training.py``
(``pytest -m training``).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def script(name, *args, timeout=300):
    return subprocess.run([sys.executable, str(ROOT / "agents" / name), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


def in_process(capsys, name, *args):
    """The script's ``main`` in this process (its argument checks need no fresh Python): exit status and stderr."""
    path = ROOT / "agents" / name
    spec = importlib.util.spec_from_file_location(f"agents_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    def past_the_checks(*args, **kwargs):
        raise AssertionError(f"{name} {args} went past its checks")

    for work in ("train", "run_episodes"):  # what a case that passed the checks would go on to
        if hasattr(module, work):
            setattr(module, work, past_the_checks)
    capsys.readouterr()
    with pytest.raises(SystemExit) as stopped:
        module.main([str(a) for a in args])
    return stopped.value.code, capsys.readouterr().err


def test_constant_policies_side_by_side_on_held_out_seeds(tmp_path):
    out = tmp_path / "eval.json"
    done = script("evaluate.py", "--constant", "1.2,0", "--constant", "0,0", "--task", "reach_goal",
                  "--vehicles", "2", "--max-cycles", "40", "--seeds", "1000-1001", "--json", out,
                  "--record", tmp_path / "replay")
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(out.read_text())
    fast, still = summary["policies"]["constant_1.2_0"], summary["policies"]["constant_0_0"]
    assert summary["headline"] == "success_rate" and summary["seeds"] == [1000, 1001]
    assert fast["episodes"] == still["episodes"] == 2
    assert fast["progress_m"] > still["progress_m"] + 0.5  # full speed drives on; speed factor 0 stops
    assert fast["return"] > still["return"]
    for policy in ("constant_1.2_0", "constant_0_0"):
        for seed in (1000, 1001):
            run = tmp_path / "replay" / policy / f"seed_{seed}"
            assert (run / "states.csv").stat().st_size > 0 and (run / "commands.csv").exists()


@pytest.mark.parametrize("args, message", [
    (["--constant", "1,0", "--seeds", "20000-20001"], "not a held-out seed"),
    (["--constant", "1", "--seeds", "1000"], "give two numbers"),
    (["--constant", "1,0", "--seeds", "10-a"], "FIRST-LAST"),
    ([], "give a CHECKPOINT"),
    (["no/such/checkpoint"], "not a checkpoint"),
    (["--constant", "1,0", "--task", "lane_keeping", "--vehicles", "0"], "vehicles"),
])
def test_evaluate_bad_input_is_one_line_exit_2(capsys, args, message):
    code, err = in_process(capsys, "evaluate.py", *args)
    assert code == 2, err[-2000:]
    assert message in err.strip().splitlines()[-1] and "Traceback" not in err


def test_evaluate_bad_input_as_a_process_is_one_line_exit_2():
    done = script("evaluate.py", "--constant", "1,0", "--seeds", "20000-20001", timeout=120)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "not a held-out seed" in done.stderr.strip().splitlines()[-1] and "Traceback" not in done.stderr


@pytest.mark.parametrize("args, message", [
    (["--resume", "no/such/dir", "--out", "x"], "no such checkpoint"),
    (["--checkpoint-every", "2"], "need --out"),
    (["--env-runners", "-1"], "--env-runners must be at least 0"),
    (["--task", "lane_keeping", "--action-mode", "high"], "played in 'low' mode"),
])
def test_train_bad_input_is_one_line_exit_2(capsys, args, message):
    code, err = in_process(capsys, "train_rllib.py", *args)
    assert code == 2, err[-2000:]
    assert message in err.strip().splitlines()[-1] and "Traceback" not in err


def test_train_bad_input_as_a_process_is_one_line_exit_2():
    done = script("train_rllib.py", "--task", "lane_keeping", "--action-mode", "high", timeout=120)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "played in 'low' mode" in done.stderr.strip().splitlines()[-1] and "Traceback" not in done.stderr
