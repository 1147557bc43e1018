"""The network cache under concurrent builders: processes that generate the same new grid at the
same moment (a sweep's workers starting together on a fresh cache) all succeed and leave one
complete file, byte for byte the one a lone process writes."""

import subprocess
import sys
import time
from pathlib import Path

from cpm_traffic.network import cache, resolve_network

ROOT = Path(__file__).resolve().parents[2]
BUILDERS = 3
# waits for the start file, so every builder calls resolve_network at the same moment
BUILD = """\
import sys, time
from pathlib import Path
from cpm_traffic.network import resolve_network
go = Path(sys.argv[2])
while not go.exists():
    time.sleep(0.005)
print(resolve_network("grid:6x6", workdir=Path(sys.argv[1]), connectivity=False).net_file)
"""


def test_builders_of_the_same_grid_at_once_all_succeed_with_identical_files(tmp_path):
    workdir, go = tmp_path / "cache", tmp_path / "go"
    procs = [subprocess.Popen([sys.executable, "-c", BUILD, str(workdir), str(go)], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(BUILDERS)]
    time.sleep(2.0)  # every builder imported and waiting
    go.touch()
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0] * BUILDERS, [err for _, err in outs]
    paths = {out.strip() for out, _ in outs}
    assert paths == {str(workdir / "grid_6x6.net.xml")}
    alone = resolve_network("grid:6x6", workdir=tmp_path / "alone", connectivity=False).net_file
    assert Path(paths.pop()).read_bytes() == alone.read_bytes()
    assert sorted(p.name for p in workdir.iterdir()) == ["grid_6x6.net.xml"]  # no temporary file left


def test_a_failed_build_leaves_neither_the_file_nor_its_temporary(tmp_path):
    target = tmp_path / "x.net.xml"
    try:
        with cache.building(target) as tmp:
            assert tmp.parent == tmp_path and tmp.name.endswith(".x.net.xml") and tmp != target
            tmp.write_text("half")
            raise RuntimeError("build failed")
    except RuntimeError:
        pass
    assert list(tmp_path.iterdir()) == []
    cache.write_text(target, "whole")
    assert target.read_text() == "whole" and list(tmp_path.iterdir()) == [target]
