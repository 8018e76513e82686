"""Issue 6, hostile input at the daemon's port while it flies (real-time vehicle, 20 Hz control).

Fuzz and flood come from a separate process (tests/faultproxy.py main): half of it from the
locked vehicle address itself (the proxy's daemon-side port, bound a second time with SO_REUSEPORT),
half from another address. The flight must complete: no exception, control and HEARTBEAT on time,
memory flat, every hostile frame counted and dropped.
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from faultproxy import SAFE, ProxiedSim, events, fly_mission, hover_mission, mavlink
from inputcheck import check_inputs
from offboard.model.params import VehicleParams

pytestmark = pytest.mark.exclusive  # suite on two workers: floods of frames at 20 000/s against a real-time flight

HERE = Path(__file__).resolve().parent
RATE_HZ = 20.0


def _sender(mode, sim, n, rate, seed, share=0.5):
    return subprocess.Popen([sys.executable, str(HERE / "faultproxy.py"), mode, "--daemon-port", str(sim.daemon_port),
                             "--vehicle-port", str(sim.proxy.daemon_side_port), "--n", str(n), "--rate", str(rate),
                             "--seed", str(seed), "--vehicle-share", str(share), "--wait-go"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def hostile_flight(tmp_path, mode, n, rate, seed, start_at_s=3.0, hover_s=None):
    """Fly a hover mission; at mission time start_at_s launch the sender (its pool is prepared
    before the flight, it waits for a go)."""
    send_s = n / rate
    hover_s = hover_s or (send_s + 2.5)
    mission = hover_mission(tmp_path, hover_s=hover_s, land=False)  # ends holding in the air: suite budget
    with ProxiedSim(lockstep=False, params=SAFE) as sim:
        # the sender prepares its frames first, then is stopped until the flight is in the air
        proc = _sender(mode, sim, n, rate, seed)
        ready = proc.stdout.readline()
        assert "ready" in ready
        st = {}

        def progress(flight, t_m, x):
            if "t0" not in st and t_m >= start_at_s:
                st["t0"] = time.monotonic()
                proc.stdin.write("go\n")
                proc.stdin.flush()

        try:
            s = fly_mission(sim, mission, tmp_path, progress=progress, interface="attitude_rate", rate_hz=RATE_HZ,
                            end_action="hold")
        finally:
            if "t0" not in st:
                proc.kill()
        out, _ = proc.communicate(timeout=300)
        px = sim.proxy
    res = json.loads(out.strip().splitlines()[-1])
    return s, px, st, res


def timing(px, t0, t1):
    sp = np.array([t for t in px.setpoint_times() if t0 <= t <= t1])
    hb = np.array([t for t, m in px.up("HEARTBEAT") if t0 - 1.0 <= t <= t1])
    return (float(np.diff(sp).max()) if sp.size > 1 else None, float(np.diff(hb).max()) if hb.size > 1 else None,
            sp.size)


def check_survived(s, px, st, res, n):
    assert s["result"] == "completed", (s["result"], [e["text"] for e in s["events"]][-5:])
    assert res["errors"] == 0 and res["from_vehicle"] + res["from_other"] == n, res
    t0 = st["t0"]
    t1 = t0 + res["wall_s"]
    gap, hb_gap, n_sp = timing(px, t0, t1)
    # >= 95 % of the ticks the attack lasted; less one for the phase at the window's edge (10 ticks in
    # 0.5 s: one tick delayed across t1 by a flooded socket is not a lost setpoint; the gap bound is below)
    assert n_sp >= 0.95 * RATE_HZ * res["wall_s"] - 1, (n_sp, res["wall_s"])
    assert gap <= 0.1, f"setpoint gap {gap:.3f} s during the attack"
    assert hb_gap is None or hb_gap <= 1.5, hb_gap
    lk = s["link"]
    # what reached the daemon's parser (the rest the kernel dropped when its socket buffer was full)
    seen = sum(lk.get(k, 0) for k in ("foreign_address", "bad_data", "foreign_system", "bad_telemetry"))
    assert lk["foreign_address"] > 0 and seen > 0.2 * n, (lk, res)
    inputs = check_inputs(s, VehicleParams.load(), max_step_change=0.2)
    print("inputs:", inputs)
    assert not events(s, "telemetry stale")
    growth = s["rss_mb_mission_end"] - s["rss_mb_mission_start"]
    assert growth < 10.0, growth
    return {"setpoint_gap_max_s": round(gap, 4), "heartbeat_gap_max_s": hb_gap and round(hb_gap, 3),
            "overruns": s["overruns"], "ticks": s["ticks"], "rss_growth_mb": round(growth, 2),
            "link": lk, "sender": res, "hostile_seen_fraction": round(seen / n, 3), "latency_ms_p99": s["latency_ms_p99"]}


@pytest.mark.parametrize("n", [10_000, pytest.param(100_000, marks=pytest.mark.slow)])  # suite budget
def test_fuzz_frames_while_flying(tmp_path, n):
    s, px, st, res = hostile_flight(tmp_path, "fuzz", n, 20_000.0, seed=8)
    r = check_survived(s, px, st, res, n)
    lk = s["link"]
    assert lk["bad_data"] > 0 and lk["foreign_system"] > 0
    # fuzzed ODOMETRY from the vehicle's ids is refused one way or another (stamp or content)
    assert lk.get("bad_telemetry", 0) + lk.get("odometry_time_jump", 0) + lk.get("odometry_not_newer", 0) > 0
    assert s["overruns"] <= 0.01 * s["ticks"]
    print(f"fuzz {n}:", r)


@pytest.mark.slow
def test_fuzz_1m_frames_while_flying(tmp_path):
    n = 1_000_000
    s, px, st, res = hostile_flight(tmp_path, "fuzz", n, 10_000.0, seed=88)
    r = check_survived(s, px, st, res, n)
    assert s["overruns"] <= 0.01 * s["ticks"]
    print("fuzz 1M:", r)


@pytest.mark.slow  # suite budget: the default run keeps the 10k-frame fuzz flight and the sim's flood test
@pytest.mark.parametrize("seconds", [1.5])
def test_flood_20k_per_s_short(tmp_path, seconds):
    n = int(20_000 * seconds)
    s, px, st, res = hostile_flight(tmp_path, "flood", n, 20_000.0, seed=9)
    r = check_survived(s, px, st, res, n)
    assert res["wall_s"] <= seconds * 1.2, res  # the sender kept up
    assert s["overruns"] <= 0.01 * s["ticks"]
    print("flood:", r)


@pytest.mark.slow
def test_flood_20k_per_s_10s(tmp_path):
    n = 200_000
    s, px, st, res = hostile_flight(tmp_path, "flood", n, 20_000.0, seed=99)
    r = check_survived(s, px, st, res, n)
    assert res["wall_s"] <= 12.0, res
    assert s["overruns"] <= 0.01 * s["ticks"]
    print("flood 10 s:", r)


# ---------------------------------------------------------------- peers
def test_intruder_is_never_heard_and_never_answered(tmp_path):
    """udpin, after the lock (the lock itself is first come, first served: docs/reliability.md):
    an intruder on another address sends the vehicle's HEARTBEAT and ODOMETRY 20 m away;
    a second system (sysid 2) speaks from the vehicle's own address. Neither is taken as telemetry,
    the intruder receives nothing, and the flight is flown on the real vehicle's state."""
    from faultproxy import vehicle_address_sender
    mission = hover_mission(tmp_path, hover_s=4.0, land=False)
    with ProxiedSim(lockstep=False, params=SAFE) as sim:
        intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        intruder.bind(("127.0.0.1", 0))
        intruder.setblocking(False)
        twin = vehicle_address_sender(sim.proxy.daemon_side_port)
        fake1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        fake2 = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        stop = threading.Event()
        sent = {"intruder": 0, "twin": 0}
        received = []

        def odo(mav, t_us):
            return mav.odometry_encode(t_us, 1, 12, 20.0, 20.0, -5.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                       [0] * 21, [0] * 21, 0, 0, 0).pack(mav)

        def hb(mav):
            return mav.heartbeat_encode(2, 12, 129, 393216, 4).pack(mav)

        def run():
            k = 0
            dest = ("127.0.0.1", sim.daemon_port)
            while not stop.is_set():
                k += 1
                t_us = int(time.monotonic() * 1e6) + 10**12  # far "newer" than the real vehicle's time
                intruder.sendto(odo(fake1, t_us), dest)
                twin.sendto(odo(fake2, t_us), dest)
                if k % 10 == 0:
                    intruder.sendto(hb(fake1), dest)
                    twin.sendto(hb(fake2), dest)
                sent["intruder"] += 1 + (k % 10 == 0)
                sent["twin"] += 1 + (k % 10 == 0)
                try:
                    while True:
                        received.append(intruder.recv(65535))
                except BlockingIOError:
                    pass
                time.sleep(0.02)

        th = threading.Thread(target=run, daemon=True)

        def progress(flight, t_m, x):  # once the daemon has locked on the vehicle and is tracking
            if not th.is_alive() and not stop.is_set():
                th.start()

        try:
            s = fly_mission(sim, mission, tmp_path, progress=progress, interface="attitude_rate", rate_hz=RATE_HZ,
                            end_action="hold")
        finally:
            stop.set()
            th.join(2)
            intruder.close()
            twin.close()
    assert s["result"] == "completed", s["result"]
    assert received == []
    lk = s["link"]
    assert lk["foreign_address"] >= 0.9 * sent["intruder"] and lk["foreign_system"] >= 0.9 * sent["twin"], (lk, sent)
    assert not events(s, "telemetry stale")  # a forged far-future stamp taken in would freeze telemetry
    from offboard.runlog import RunLog  # noqa: F401
    import csv
    with open(s["files"]["csv"]) as f:
        rows = list(csv.DictReader(f))
    xs = np.array([[float(r["x0"]), float(r["x1"]), float(r["x2"])] for r in rows if r["x0"] not in ("", "nan")])
    assert np.abs(xs[:, :2]).max() < 1.0 and xs[:, 2].max() < 3.0  # never the intruder's 20 m
    assert s["rmse_pos_m"] < 0.1
    print("intruder:", lk, sent)
