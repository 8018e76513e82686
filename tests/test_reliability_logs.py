"""Issue 6, logging under abuse: SIGKILL at random moments, an unwritable log directory, a full disk.

SIGKILL: `offboard mission run ... --sim` (real time) is killed at seeded random moments. The tlog
must parse with pymavlink (a torn last record is all that may be lost), its last frame at most 1 s
before the kill (the writer flushes every 0.5 s), and every earlier run folder survives the next
start byte for byte (folders are never reused).
"""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from faultproxy import MISSIONS, ROOT, SAFE, hover_mission, read_tlog_frames

PY = sys.executable


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(p) for p in f.read().split()]
    except OSError:
        return []


def _digest(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def _logging(log_dir: Path, before: set) -> bool:
    """A new run folder whose tlog holds at least one byte."""
    for folder in set(log_dir.iterdir()) - before:
        tlog = folder / "flight.tlog"
        if tlog.exists() and tlog.stat().st_size > 0:
            return True
    return False


def kill_trial(log_dir: Path, at_s: float, from_log: bool = False) -> dict:
    """SIGKILL the daemon at_s after its start, or (from_log) after its tlog's first bytes: a machine
    loaded by other work starts the process slower, and the default test's kills must land mid-flight."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    before = set(log_dir.iterdir())
    p = subprocess.Popen([PY, "-m", "offboard.cli", "mission", "run", str(MISSIONS / "takeoff_hover_land.yaml"),
                          "--sim", "--rate", "20", "--log-dir", str(log_dir), "--json"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT, env=env)
    kids = []
    if from_log:
        t_wait = time.monotonic() + 60.0
        while not _logging(log_dir, before) and time.monotonic() < t_wait and p.poll() is None:
            time.sleep(0.01)
    t_end = time.monotonic() + at_s
    while time.monotonic() < t_end and p.poll() is None:
        kids = _children(p.pid) or kids
        time.sleep(0.01)
    kids = _children(p.pid) or kids
    assert p.poll() is None, f"the run ended before the kill at {at_s:.2f} s"
    t_kill = time.time()
    p.send_signal(signal.SIGKILL)
    p.wait(10)
    for k in kids:  # the orphaned sim-bridge this run started
        try:
            os.kill(k, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return {"t_kill": t_kill, "at_s": at_s}


def check_folder(folder: Path, t_kill: float) -> dict:
    tlog = folder / "flight.tlog"
    if not tlog.exists():  # killed between mkdir and the tlog's open: nothing was logged yet
        return {"frames": 0, "lost_s": None}
    frames = read_tlog_frames(tlog)
    bad = [m for _, m in frames if m.get_type() == "BAD_DATA"]
    good = [(t, m) for t, m in frames if m.get_type() != "BAD_DATA"]
    # a torn final record is the only damage allowed (pymavlink stops at it)
    assert len(bad) <= 1, f"{len(bad)} bad records in {tlog}"
    if good:
        lost = t_kill - good[-1][0]
    else:
        lost = t_kill - tlog.stat().st_mtime
    assert lost <= 1.0, f"{tlog}: last frame {lost:.2f} s before the kill"
    return {"frames": len(good), "lost_s": round(lost, 3)}


def kill_run(tmp_path, n: int, seed: int, lo_s: float, hi_s: float, from_log: bool = False):
    rng = np.random.default_rng(seed)
    log_dir = tmp_path / "runs"
    log_dir.mkdir()
    seen = {}
    results = []
    for i in range(n):
        at = float(rng.uniform(lo_s, hi_s))
        before = set(log_dir.iterdir())
        r = kill_trial(log_dir, at, from_log)
        new = sorted(set(log_dir.iterdir()) - before)
        assert len(new) <= 1
        # every earlier folder untouched by this start
        for folder, digest in seen.items():
            assert _digest(folder) == digest, f"{folder} changed"
        if new:
            r.update(check_folder(new[0], r["t_kill"]))
            seen[new[0]] = _digest(new[0])
        results.append(r)
    return results


def test_sigkill_three_random_moments(tmp_path):
    # mid-flight by construction: 0.2-3 s after the tlog's first bytes (the slow test below, from the start)
    res = kill_run(tmp_path, 3, seed=6, lo_s=0.2, hi_s=3.0, from_log=True)
    print("sigkill:", [(round(r["at_s"], 2), r.get("frames"), r.get("lost_s")) for r in res])
    assert all(r.get("frames", 0) > 0 for r in res), res   # each killed tlog still reads, up to <= 1 s before


@pytest.mark.slow
def test_sigkill_twenty_random_moments(tmp_path):
    res = kill_run(tmp_path, 20, seed=66, lo_s=0.5, hi_s=14.0)
    print("sigkill x20:", [(round(r["at_s"], 2), r.get("frames"), r.get("lost_s")) for r in res])
    lost = [r["lost_s"] for r in res if r.get("lost_s") is not None]
    print("max lost", max(lost), "runs with a tlog", len(lost))


# ---------------------------------------------------------------- disk trouble
def test_unwritable_log_dir_is_a_clear_error_at_start(tmp_path):
    """Root ignores permission bits, so 'unwritable' is a path below a regular file (ENOTDIR)."""
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x")
    bad = blocker / "runs"
    p = subprocess.run([PY, "-m", "offboard.cli", "mission", "run", str(MISSIONS / "takeoff_hover_land.yaml"),
                        "--sim", "--log-dir", str(bad)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "logging.dir" in p.stderr and str(bad) in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_read_only_log_dir_as_non_root(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root can write anywhere: covered by the ENOTDIR test")
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    p = subprocess.run([PY, "-m", "offboard.cli", "mission", "run", str(MISSIONS / "takeoff_hover_land.yaml"),
                        "--sim", "--log-dir", str(d)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 2 and "logging.dir" in p.stderr and str(d) in p.stderr


@pytest.mark.exclusive  # real time, asserts 0 overruns: alone on the machine
def test_disk_full_during_flight_is_reported_and_control_goes_on(tmp_path):
    """The tlog goes to /dev/full (every flush fails with ENOSPC) through the Flight seam (a link
    with its own TlogWriter): the flight completes exactly as without logs, and the failure is an
    event and a counter."""
    from offboard.control.mpc import ControllerConfig
    from offboard.daemon import DaemonConfig, Flight
    from offboard.link.connection import VehicleLink
    from offboard.link.tlog import TlogWriter
    from offboard.mission import load_mission
    from offboard.model.params import VehicleParams
    from offboard.runlog import RunLog
    from offboard.simproc import SimProcess
    params = VehicleParams.load()
    m = load_mission(hover_mission(tmp_path, hover_s=2.0), params)
    cfg = DaemonConfig.load().with_(interface="attitude_rate", rate_hz=25.0, lockstep=True, log_dir=str(tmp_path),
                                    plots=False)
    tlog = TlogWriter("/dev/full")
    with SimProcess(lockstep=True, step_s=0.04, params=SAFE) as sim:
        link = VehicleLink(sim.connect_url, tlog=tlog)
        try:
            f = Flight(link, params, ControllerConfig.load(), cfg, m.trajectory(), m.duration_s, m.name,
                       RunLog(tmp_path, "full"), geofence=m.geofence, start_ned_m=m.start_ned_m)
            s = f.run()
        finally:
            link.close()
            try:
                tlog.close()
            except OSError:
                pass  # a known defect, pinned by test_tlog_close_on_a_full_disk_does_not_raise
    assert s["result"] == "completed", s["result"]
    assert s["overruns"] == 0  # (the inputs are not checked here: the disk that fails holds the CSV)
    assert s["tlog_errors"] > 0
    alerts = [e for e in s["events"] if "log write failed" in e["text"]]
    assert len(alerts) == 1 and "No space left on device" in alerts[0]["text"], alerts
    print("disk full:", s["tlog_errors"], "tlog write errors,", alerts[0]["text"])


def test_tlog_close_on_a_full_disk_does_not_raise():
    """file.close() flushes again and fails again on a full disk: counted, never raised (fly() must
    still write its summary)."""
    from offboard.link.tlog import TlogWriter
    t = TlogWriter("/dev/full")
    t.write(b"\xfd" * 40)
    t.close()
    assert t.errors >= 1


def test_csv_close_on_a_full_disk_does_not_raise(tmp_path):
    from offboard.runlog import RunLog
    from offboard.logwriter import BackgroundWriter
    r = RunLog(tmp_path, "full")
    r._writer.close()
    r._writer = BackgroundWriter("/dev/full", "wb")  # the seam: the CSV's writer on a full disk
    r.row(["1"] * 10)
    r.close()
    assert r.write_errors >= 1
