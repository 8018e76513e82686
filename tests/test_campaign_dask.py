"""A campaign on a Dask cluster started here (`dask scheduler`, `dask worker` on 127.0.0.1): the
table equals the local one, and a worker killed mid-campaign loses no flight (docs/campaigns.md)."""
from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from offboard.campaign.flight import columns
from offboard.campaign.runner import read_rows, run_campaign
from offboard.campaign.spec import load_campaign

pytest.importorskip("distributed")
sys.path.insert(0, str(Path(__file__).parent))
from test_campaign_run import CAMPAIGN, reference_rows, without_timing, write_campaign  # noqa: E402

pytestmark = pytest.mark.exclusive  # suite on two workers: a two-worker cluster: both cores

DASK = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")


class Cluster:
    """dask scheduler + n dask workers (no nanny: a killed worker stays dead) on 127.0.0.1."""

    def __init__(self, folder: Path, n_workers: int = 2):
        self.folder = folder
        self.sched_file = folder / "scheduler.json"
        env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="2")
        self.log = open(folder / "cluster.log", "w")
        self.scheduler = subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                           "--scheduler-file", str(self.sched_file), "--no-dashboard",
                                           "--dashboard-address", "127.0.0.1:0"],
                                          stdout=self.log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        deadline = time.monotonic() + 60
        while not self.sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        import json
        time.sleep(0.1)
        self.address = json.loads(self.sched_file.read_text())["address"]
        self.workers = [subprocess.Popen([DASK, "worker", "--scheduler-file", str(self.sched_file), "--nthreads", "1",
                                          "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"],
                                         stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)
                        for _ in range(n_workers)]
        from distributed import Client
        with Client(self.address, timeout="60s") as c:
            c.wait_for_workers(n_workers, timeout=60)

    def close(self):
        for p in self.workers + [self.scheduler]:
            if p.poll() is None:
                p.terminate()
        for p in self.workers + [self.scheduler]:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        self.log.close()


@pytest.fixture
def cluster(tmp_path):
    if DASK is None:
        pytest.skip("no `dask` command")
    cl = Cluster(tmp_path, 2)
    yield cl
    cl.close()


def _kill_first_worker_after_rows(cluster, table: Path, n_rows: int, killed: list):
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if table.exists() and len(table.read_text().splitlines()) >= 1 + n_rows:
            w = cluster.workers[0]
            os.kill(w.pid, signal.SIGKILL)
            killed.append(time.monotonic())
            return
        time.sleep(0.02)


def _run_with_kill(c, cluster, out: Path):
    killed = []
    t = threading.Thread(target=_kill_first_worker_after_rows, args=(cluster, out / "flights.csv", 1, killed),
                         daemon=True)
    t.start()
    summary = run_campaign(c, out, scheduler=cluster.address, progress=False, plots=False)
    t.join(5)
    assert killed, "the worker was never killed"
    assert cluster.workers[0].wait(10) == -signal.SIGKILL
    return summary


def test_cluster_table_equals_local_and_survives_a_killed_worker(tmp_path, cluster):
    text = CAMPAIGN.replace("flight_delay_s: 0.6", "flight_delay_s: 0.5").replace(
        "  - {name: px4, type: px4_position}\n", "")
    c = load_campaign(write_campaign(tmp_path, text))
    assert len(c.controllers) == 1 and c.flight_delay_s == 0.5
    out = tmp_path / "out"
    s = _run_with_kill(c, cluster, out)
    rows = read_rows(out / "flights.csv", columns(c))
    assert [int(r["flight"]) for r in rows] == list(range(6))          # every flight, once
    assert not any(r["result"].startswith("error") for r in rows)
    assert s["completed"] == 6 and s["workers"] == 2
    assert max(int(r["attempts"]) for r in rows) == 2, [r["attempts"] for r in rows]   # the one it was flying
    assert without_timing(rows) == without_timing(reference_rows(c))


@pytest.mark.slow
def test_cluster_100_flights_equal_local_and_a_killed_worker(tmp_path, cluster):
    c = load_campaign(Path(__file__).parents[1] / "config" / "campaigns" / "robustness.yaml", flights=100)
    c = dataclasses.replace(c, controllers=c.controllers[:1])
    local = tmp_path / "local"
    run_campaign(c, local, workers=2, progress=False, plots=False)
    remote = tmp_path / "remote"
    run_campaign(c, remote, scheduler=cluster.address, progress=False, plots=False)
    a = read_rows(local / "flights.csv", columns(c))
    b = read_rows(remote / "flights.csv", columns(c))
    assert len(a) == len(b) == 100 and without_timing(a, drop=()) == without_timing(b, drop=())
    killed = tmp_path / "killed"
    _run_with_kill(c, cluster, killed)
    k = read_rows(killed / "flights.csv", columns(c))
    assert [int(r["flight"]) for r in k] == list(range(100))
    assert without_timing(k) == without_timing(a)
