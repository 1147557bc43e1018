"""The same sweep file on a local Ray cluster (loopback, started here) gives byte-identical runs."""

import os
import shutil
import socket
import subprocess
import tempfile
import time

import pandas as pd
import pytest

from tests.sweep.conftest import ROOT, cli, comparable, summary_without_wall_clock

pytest.importorskip("ray")

CSVS = ("commands.csv", "states.csv", "events.csv")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _has_ray_client() -> bool:
    try:
        import grpc  # noqa: F401  (Ray Client's transport, from ray[client])
    except ImportError:
        return False
    return True


@pytest.fixture
def ray_cluster():
    """A one-node Ray cluster on loopback with 2 CPUs; its workers import this checkout. Yields its
    address, the environment to reach it with and, with Ray Client installed, its ray:// address."""
    ray = shutil.which("ray")
    assert ray, "the ray command is missing"
    port = _free_port()
    client = _free_port() if _has_ray_client() else None
    # a test cluster on loopback: no token to hand around
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "PYTHONPATH": path, "RAY_AUTH_MODE": "disabled", "RAY_USAGE_STATS_ENABLED": "0"}
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    p = subprocess.run([ray, "start", "--head", "--port", str(port), "--node-ip-address", "127.0.0.1", "--num-cpus", "2",
                        "--include-dashboard=false", "--temp-dir", temp,
                        *(["--ray-client-server-port", str(client)] if client else [])],
                       env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    try:
        yield f"127.0.0.1:{port}", env, client and f"ray://127.0.0.1:{client}"
    finally:
        subprocess.run([ray, "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.ray
def test_ray_runs_equal_local_runs(ray_cluster, small_local, small_file, tmp_path):
    address, env, _ = ray_cluster
    _, local = small_local
    t0 = time.monotonic()
    p = cli("sweep", small_file, "--ray-address", address, "--out", tmp_path, "-q", env=env)
    assert p.returncode == 0, p.stderr
    ray_dir = tmp_path / "small"
    for key in (f"seed={s}" for s in range(4)):
        assert summary_without_wall_clock(ray_dir / key) == summary_without_wall_clock(local / key), key
        for name in CSVS:
            assert (ray_dir / key / name).read_bytes() == (local / key / name).read_bytes(), (key, name)
    pd.testing.assert_frame_equal(comparable(pd.read_csv(ray_dir / "sweep.csv")),
                                  comparable(pd.read_csv(local / "sweep.csv")))
    assert time.monotonic() - t0 < 600


@pytest.mark.ray
@pytest.mark.skipif(not _has_ray_client(), reason="Ray Client (ray[client]: grpcio) is not installed")
def test_a_ray_client_address_runs_the_same_sweep(ray_cluster, small_local, small_file, tmp_path):
    """``--ray-address ray://HOST:PORT`` (Ray Client, the ``sweep`` extra's ``ray[client]``)."""
    _, env, client = ray_cluster
    _, local = small_local
    p = cli("sweep", small_file, "--ray-address", client, "--out", tmp_path, "-q", env=env)
    assert p.returncode == 0, p.stderr
    for key in (f"seed={s}" for s in range(4)):
        for name in CSVS:
            assert (tmp_path / "small" / key / name).read_bytes() == (local / key / name).read_bytes(), (key, name)
