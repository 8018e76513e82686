"""The campaign driver on a local Dask pool: Ctrl-C keeps finished rows, --resume flies only the
rest, and the table equals each flight flown alone whatever the worker count (runner.py)."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offboard.campaign.flight import columns, fly_flight
from offboard.campaign.runner import fmt, need_dask, read_rows, run_campaign
from offboard.campaign.spec import load_campaign
from offboard.config import default_config_dir

pytestmark = pytest.mark.exclusive  # suite on two workers: a campaign on two worker processes: both cores

CFG = default_config_dir()
MISSION = """\
name: hop
frame: local
start: {north_m: 0.0, east_m: 0.0, up_m: 0.0}
geofence: {north_min_m: -3.0, north_max_m: 3.0, east_min_m: -3.0, east_max_m: 3.0, up_max_m: 4.0}
segments:
  - type: takeoff
    up_m: 1.0
  - type: hover
    duration_s: 1.0
"""
CAMPAIGN = f"""\
name: run-test
flights: 6
seed: 5
missions: hop.yaml
controllers:
  - {{name: mpc, interface: attitude_rate}}
  - {{name: px4, type: px4_position}}
parameters:
  mass_kg: {{uniform: [0.9, 1.1]}}
  wind_speed_m_s: {{uniform: [0.0, 2.0]}}
  wind_from_deg: {{uniform: [0.0, 360.0]}}
  wind_drag_coeff_n_s_m: 0.3
  gust_std_m_s: {{uniform: [0.0, 0.4]}}
  noise_position_std_m: 0.002
success: {{rmse_from_s: 1.0}}
testing: {{flight_delay_s: 0.6}}   # wall time per flight (the Ctrl-C test sets 1.0 s)
"""


def write_campaign(folder: Path, text: str = CAMPAIGN) -> Path:
    (folder / "hop.yaml").write_text(MISSION)
    p = folder / "campaign.yaml"
    p.write_text(text)
    return p


def reference_rows(c) -> list[dict]:
    """Every (flight, controller) flown alone in this process, formatted as flights.csv stores it."""
    import dataclasses
    cols = columns(c)
    c = dataclasses.replace(c, flight_delay_s=0.0)
    out = []
    for i in range(c.flights):
        for j in range(len(c.controllers)):
            row = fly_flight(c, i, j)
            out.append({k: fmt(row.get(k)) for k in cols})
    return out


def without_timing(rows, drop=("attempts",)):
    return [{k: v for k, v in r.items() if not k.endswith("_wall_s") and k not in drop} for r in rows]


def test_ctrl_c_keeps_rows_resume_flies_only_the_rest_and_tables_match(tmp_path):
    # 1 s per flight: 12 flights on 2 workers last >= 6 s, so Ctrl-C after 3 rows lands mid-campaign
    # even when the rows come in a burst (0.6 s let a loaded machine finish first now and then)
    path = write_campaign(tmp_path, CAMPAIGN.replace("flight_delay_s: 0.6", "flight_delay_s: 1.0"))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "-m", "offboard.cli", "campaign", str(path), "--workers", "2",
                          "--out", str(out), "--json", "--no-plots"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, start_new_session=True,
                         # a shell's background job (a CI runner's) inherits SIGINT ignored; a terminal's
                         # campaign has it at its default, which is what this test is about
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    table = out / "flights.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if table.exists() and len(table.read_text().splitlines()) >= 1 + 3:
            break
        time.sleep(0.05)
    else:
        p.kill()
        pytest.fail(f"no rows in 60 s: {p.communicate()}")
    os.killpg(p.pid, signal.SIGINT)   # a terminal's Ctrl-C: the whole process group, workers included
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr, stderr   # the workers leave Ctrl-C to the driver
    s = json.loads(stdout)
    assert s["stopped"] and s["completed"] < s["flights"]
    c = load_campaign(path)
    first = read_rows(table, columns(c))
    assert 3 <= len(first) < 12
    assert [(int(r["flight"]), r["controller"]) for r in first] == sorted(
        [(int(r["flight"]), r["controller"]) for r in first], key=lambda k: (k[0], ["mpc", "px4"].index(k[1])))
    assert "--resume" in stderr

    # resume with another worker count (2 -> 2 processes of a new cluster): the rows already there are not
    # flown again (their timing stays as it was, byte for byte) and every missing one is
    summary = run_campaign(c, out, workers=2, resume=True, progress=False, plots=True)
    assert summary["stopped"] is None and summary["flown_this_run"] == 12 - len(first)
    final = read_rows(table, columns(c))
    assert len(final) == 12
    by_key = {(r["flight"], r["controller"]): r for r in final}
    for r in first:
        assert by_key[(r["flight"], r["controller"])] == r
    assert all(r["attempts"] == "1" for r in final)

    # the same table as every flight flown alone in this process (direct mode is deterministic)
    assert without_timing(final) == without_timing(reference_rows(c))

    # the outputs
    s = json.loads((out / "summary.json").read_text())
    for key in ("flights", "completed", "success_rate", "success_ci95", "rmse_p50_m", "rmse_p95_m", "rmse_max_m",
                "crashes", "failsafes", "wall_s", "flown_s", "realtime_factor_per_core", "workers", "out_dir",
                "controllers"):
        assert key in s, key
    assert s["flights"] == 6 and s["completed"] == 6 and set(s["controllers"]) == {"mpc", "px4"}
    assert s["controllers"]["px4"]["completed"] == 6
    lo, hi = s["success_ci95"]
    assert 0.0 <= lo <= s["success_rate"] <= hi <= 1.0
    for f in ("rmse_cdf.png", "rmse_vs_parameters.png", "worst_flight.png", "replay.txt", "campaign.json"):
        assert (out / f).stat().st_size > 0, f
    replay = [ln for ln in (out / "replay.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(replay) == 12 and "--fly 3 --controller mpc --mode wire" in replay[6]
    assert "--fly 3 --controller px4 --mode direct" in replay[7]
    hdr = next(csv.reader([table.read_text().splitlines()[0]]))
    assert hdr[:4] == ["flight", "controller", "seed", "mission"] and hdr[-3:] == [
        "setup_wall_s", "flight_wall_s", "warmup_wall_s"]

    # resume refuses another campaign's folder; a new run refuses to overwrite
    other = write_campaign(tmp_path, CAMPAIGN.replace("seed: 5", "seed: 6"))
    with pytest.raises(ValueError, match="not the same flights"):
        run_campaign(load_campaign(other), out, workers=1, resume=True, progress=False)
    with pytest.raises(ValueError, match="use --resume"):
        run_campaign(c, out, workers=1, progress=False)


def test_missing_dask_names_the_extra(monkeypatch):
    import builtins
    real = builtins.__import__

    def fake(name, *a, **k):
        if name == "dask" or name.startswith("dask."):
            raise ImportError("No module named 'dask'")
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(RuntimeError, match=r"ilqr-offboard\[campaign\]"):
        need_dask()
