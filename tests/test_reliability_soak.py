"""Issue 6 item 12, soak: a long looping mission flown by `offboard mission run --sim` as a
subprocess; its RSS sampled from /proc every 0.5 s; at the end the tlog must hold exactly the frames
the summary says were sent and received, per message type. Slow only (run with -m slow)."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from faultproxy import MISSIONS, ROOT, read_tlog_frames, rss_kb
from inputcheck import check_inputs
from offboard.model.params import VehicleParams

SOAK = (MISSIONS / "soak_1h.yaml").read_text()


def replaced_once(text: str, old: str, new: str) -> str:
    """``text`` with its one ``old`` replaced; an error when ``old`` is not there exactly once (the
    shipped mission changed: a silent no-op would fly 1 h under the name of 5 min)."""
    n = text.count(old)
    if n != 1:
        raise AssertionError(f"soak_1h.yaml holds {old!r} {n} times, expected once")
    return text.replace(old, new)


def soak(tmp_path, turns: int, lockstep: bool, rate: float):
    m = tmp_path / "soak.yaml"
    m.write_text(replaced_once(replaced_once(SOAK, "turns: 425", f"turns: {turns}"),
                               "name: soak-1h", f"name: soak-{turns}"))
    args = [sys.executable, "-m", "offboard.cli", "mission", "run", str(m), "--sim", "--rate", str(rate),
            "--log-dir", str(tmp_path / "runs"), "--json"] + (["--lockstep"] if lockstep else [])
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
    rss = []
    t0 = time.monotonic()
    while p.poll() is None and time.monotonic() - t0 < 2 * 3600:
        try:
            rss.append((round(time.monotonic() - t0, 1), rss_kb(p.pid) / 1024.0))
        except OSError:
            break
        time.sleep(0.5)  # a 5-min lockstep flight takes under 20 s of wall time
    out, _ = p.communicate(timeout=60)
    s = json.loads(out)
    return s, rss


def check(s, rss):
    assert s["result"] == "completed", s["result"]
    assert s["guard"]["fallback"] == 0
    inputs = check_inputs(s, VehicleParams.load(), max_step_change=0.2)
    frames = read_tlog_frames(s["tlog"])
    assert not [m for _, m in frames if m.get_type() == "BAD_DATA"]
    ours, theirs = {}, {}
    for _, m in frames:
        d = ours if (m.get_srcSystem(), m.get_srcComponent()) == (1, 191) else theirs
        d[m.get_type()] = d.get(m.get_type(), 0) + 1
    assert ours == s["tx_by_type"], (ours, s["tx_by_type"])
    assert theirs == s["rx_by_type"], (theirs, s["rx_by_type"])
    # memory flat while flying: the daemon's own RSS at mission start and end (from /proc) ...
    growth_flight = s["rss_mb_mission_end"] - s["rss_mb_mission_start"]
    assert growth_flight < 5.0, (s["rss_mb_mission_start"], s["rss_mb_mission_end"])
    print("rss curve (s, MiB):", [(t, round(v, 1)) for t, v in rss[:: max(1, len(rss) // 40)]])
    # ... and, when the flight is most of the process's life (real time, 1 h lockstep), sampled from
    # outside from 25 % to 85 % of the run (the start imports and warms up, the end loads the CSV for
    # the NPZ and plots); a 5-min lockstep flight takes ~8 s of a ~14 s process: the first check only
    growth = None
    if s["wall_s"] >= 60.0:
        mid = [v for t, v in rss[len(rss) // 4:int(len(rss) * 0.85)]]
        assert len(mid) >= 10, f"too few RSS samples to judge growth: {rss}"  # 0.5 s apart
        growth = max(mid) - mid[0]
        assert growth < 5.0, rss
    return {"wall_s": s["wall_s"], "duration_s": s["duration_s"], "ticks": s["ticks"], "overruns": s["overruns"],
            "tick_late_ms_max": s["tick_late_ms_max"], "latency_ms_p99": s["latency_ms_p99"],
            "compute_ms_p99": s["compute_ms_p99"], "rss_mb": [rss[0], rss[len(rss) // 2], rss[-1]] if rss else None,
            "rss_growth_flight_mb": round(growth_flight, 2),
            "rss_growth_sampled_mb": None if growth is None else round(growth, 2), "inputs": inputs, "rmse_pos_m": s["rmse_pos_m"], "tlog_frames": len(frames)}


@pytest.mark.slow
def test_soak_5min_lockstep(tmp_path):
    s, rss = soak(tmp_path, 35, True, 10.0)
    print("soak 5 min lockstep:", check(s, rss))


@pytest.mark.slow
def test_soak_5min_real_time_20hz(tmp_path):
    s, rss = soak(tmp_path, 35, False, 20.0)
    r = check(s, rss)
    assert s["overruns"] == 0
    print("soak 5 min real time:", r)


@pytest.mark.slow
def test_soak_1h_lockstep(tmp_path):
    s, rss = soak(tmp_path, 425, True, 10.0)
    r = check(s, rss)
    print("soak 1 h lockstep:", r)
