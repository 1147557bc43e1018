"""A ``ray://`` address needs Ray Client (``ray[client]``, in the ``sweep`` extra): without it the
sweep stops before anything runs, with one line naming what to install, exit status 2."""

import subprocess
import sys

import pytest

from tests.sweep.conftest import ROOT

pytest.importorskip("ray")

# the command line with grpc (Ray Client's transport) unimportable, whether or not it is installed
WITHOUT_GRPC = "import sys; sys.modules['grpc'] = None; from cpm_traffic.cli import main; sys.exit(main(sys.argv[1:]))"


def test_a_ray_client_address_without_ray_client_names_the_extra(small_file, tmp_path):
    p = subprocess.run([sys.executable, "-c", WITHOUT_GRPC, "sweep", str(small_file), "--ray-address",
                        "ray://127.0.0.1:10001", "--out", str(tmp_path / "runs"), "-q"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert "ray[client]" in lines[0] and "pip install 'cpm_traffic[sweep]'" in lines[0], lines[0]
    assert not (tmp_path / "runs").exists()


def test_the_sweep_extra_holds_ray_client():
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert any(dep.replace(" ", "").startswith("ray[client]") for dep in extras["sweep"]), extras["sweep"]
