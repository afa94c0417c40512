"""`bench campaign --scheduler`: a separately started Dask cluster on 127.0.0.1, one worker killed mid-campaign.

Real processes throughout: `dask scheduler`, two `dask worker`s (no nanny, so a killed
worker stays dead) and `bench campaign` itself. When the first row is recorded, the worker
that is running a run is SIGKILLed; the campaign must still finish with every row, every log
verifying, no partial log left, and the killed worker's run done by the other worker.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.campaign import spec
from bench.campaign.engine import RECORDS, load_records
from logs.verify import verify

pytestmark = pytest.mark.crossprocess

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = """
[campaign]
name = "killed-worker"
seeds = [0, 1, 2, 3, 4, 5, 6, 7]
[run]
procedure = "play"
rig = "demo"
[grid]
cycles = [4]
[summary]
figure = "peak_error.0"
rows = "cycles"
"""
_BOUND_S = 180.0  # a bound so a broken cluster fails the test instead of hanging it; never a speed claim


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(condition, what: str) -> None:
    """Poll ``condition`` until it holds (bounded: a dead cluster must not hang the suite)."""
    deadline = time.monotonic() + _BOUND_S
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"gave up waiting for {what}")
        time.sleep(0.05)


@pytest.fixture
def cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes on loopback; yields (address, {pid: Popen})."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                              stderr=open(tmp_path / "scheduler.err", "w"))]
    for name in ("w1", "w2"):
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--host", "127.0.0.1",
                                       "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", name],
                                      env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                                      stderr=open(tmp_path / f"{name}.err", "w")))
    try:
        yield address, {p.pid: p for p in procs[1:]}
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_a_killed_worker_loses_no_run(cluster, tmp_path):
    from distributed import Client

    address, workers = cluster
    toml = tmp_path / "killed.toml"
    toml.write_text(CAMPAIGN)
    folder = tmp_path / "out"
    with Client(address, timeout="60s") as client:
        client.wait_for_workers(2, timeout=_BOUND_S)
        pids = client.run(os.getpid)  # worker address → pid
        assert set(pids.values()) == set(workers)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        with open(tmp_path / "campaign.err", "w") as err:
            campaign = subprocess.Popen([sys.executable, "-m", "bench", "campaign", str(toml), "--scheduler", address,
                                         "--out", str(folder), "--json"], env=env, cwd=tmp_path,
                                        stdout=subprocess.PIPE, stderr=err, text=True)
            try:
                _wait_for(lambda: (folder / RECORDS).exists() and (folder / RECORDS).read_text().count("\n") >= 1,
                          "the first row")
                busy = {addr: keys for addr, keys in client.processing().items() if keys}
                assert busy, "no worker was running a run when the first row came: nothing to kill mid-run"
                victim = max(busy, key=lambda addr: len(busy[addr]))
                in_flight = {str(k) for k in busy[victim]}
                recorded_before = set(load_records(folder))
                os.kill(pids[victim], signal.SIGKILL)
                out, _ = campaign.communicate(timeout=_BOUND_S)
            finally:
                if campaign.poll() is None:
                    campaign.kill()
                    campaign.wait()
    assert campaign.returncode == 0, (tmp_path / "campaign.err").read_text()
    summary = json.loads(out.splitlines()[-1])
    assert summary["runs"] == 8 and summary["ran"] == 8
    records = load_records(folder)
    assert set(records) == {run.run_id for run in spec.load(toml).runs}
    assert all(r["verdict"] == "ok" and r["exit_code"] == 0 for r in records.values())
    assert all(verify(str(folder / r["log"]))["ok"] for r in records.values())
    assert not list((folder / "logs").glob("*.partial"))
    survivor = next(pid for addr, pid in pids.items() if addr != victim)
    redone = [r for r in records.values() if f"bench-run-{r['run_id']}" in in_flight and r["run_id"] not in recorded_before]
    # (any, not all: a run of the victim's may have ended in the instant between asking and killing)
    assert any(r["worker"].endswith(f":{survivor}") for r in redone)
