"""A relative mission with headings flown by the daemon over real UDP against the sim-bridge process
(lockstep, 10 Hz), the vehicle starting 12 m from the EKF origin with heading 60 deg: it flies where
it should (the reference starts at the vehicle, the circle lies ahead of its start heading) and the
heading follows yaw_deg, face: velocity and yaw_rate_deg_s segments within 2 deg RMSE on both
interfaces (attitude_rate against the default vehicle through `offboard mission run`, which places the
mission itself; actuator through fly() against a vehicle announcing PX4 1.13.3)."""
import functools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.control.mpc import ControllerConfig
from offboard.daemon import DaemonConfig, fly
from offboard.mission import load_mission, place_mission
from offboard.model.params import VehicleParams
from offboard.runlog import load_samples
from offboard.simproc import SimProcess

ROOT = Path(__file__).resolve().parents[1]
START_NED_M = (7.2, 9.6, 0.0)   # 12.0 m from the EKF origin
HEADING_DEG = 60.0


def heading_rmse_deg(d, t0, t1) -> float:
    m = (d["phase"] == "mission") & (d["t_mission_s"] >= t0) & (d["t_mission_s"] < t1)
    e = (d["x8"][m] - d["xr8"][m] + math.pi) % (2 * math.pi) - math.pi
    assert m.sum() > 10
    return float(np.degrees(np.sqrt(np.mean(e ** 2))))


def _fly_cli(tmp_path, sim):
    """`offboard mission run` as a user types it: the CLI places the relative mission itself."""
    daemon_yaml = tmp_path / "daemon.yaml"
    daemon_yaml.write_text((ROOT / "config" / "daemon.yaml").read_text().replace("  plots: true", "  plots: false"))
    p = subprocess.run([sys.executable, "-m", "offboard.cli", "mission", "run",
                        str(ROOT / "config" / "missions" / "yaw_tour.yaml"), "--interface", "attitude_rate",
                        "--rate", "10", "--lockstep", "--connect", sim.connect_url, "--daemon", str(daemon_yaml),
                        "--log-dir", str(tmp_path / "runs"), "--json"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("interface, via", [("attitude_rate", "cli"), ("actuator", "fly")])
def test_relative_yaw_mission_12_m_from_the_ekf_origin(tmp_path, interface, via):
    sim_yaml = tmp_path / "sim.yaml"
    sim_yaml.write_text(f"physics:\n  start_heading_deg: {HEADING_DEG}\n"
                        f"estimator:\n  start_local_ned_m: {list(START_NED_M)}\n")
    params = VehicleParams.load()
    m = load_mission(ROOT / "config" / "missions" / "yaw_tour.yaml", params)
    cfg = DaemonConfig.load().with_(interface=interface, rate_hz=10.0, lockstep=True, log_dir=str(tmp_path),
                                    plots=False)
    with SimProcess(lockstep=True, step_s=0.1, params={"COM_OBL_RC_ACT": 4},
                    px4_version="1.13.3" if interface == "actuator" else None,
                    extra_args=["--config", str(sim_yaml)]) as sim:
        if via == "cli":
            s = _fly_cli(tmp_path, sim)
        else:
            s = fly(cfg.with_(connect=sim.connect_url), ControllerConfig.load(), params, m.trajectory(),
                    m.duration_s, m.name, geofence=m.geofence, start_ned_m=m.start_ned_m,
                    place=functools.partial(place_mission, m))
    assert s["result"] == "completed", s["events"]
    assert s["guard"]["fallback"] == 0 and s["guard"]["hover"] == 0
    assert s["rmse_pos_m"] < 0.01
    d = load_samples(Path(s["run_dir"]) / "samples.csv")
    mm = d["phase"] == "mission"
    ned = np.stack([d["x0"], -d["x1"], -d["x2"]], 1)[mm]
    ref_ned = np.stack([d["xr0"], -d["xr1"], -d["xr2"]], 1)[mm]
    # the mission starts at the vehicle, 12 m from the EKF origin, heading as it heads
    np.testing.assert_allclose(ref_ned[0], START_NED_M, atol=1e-5)
    assert -math.degrees(d["xr8"][mm][0]) == pytest.approx(HEADING_DEG, abs=1e-3)
    # the circle's center is 1.5 m ahead of the start heading, 2 m up: its points lie 1.5 m from it
    circle = next(seg for seg in m.segments if seg.type == "circle")
    h = math.radians(HEADING_DEG)
    center = np.array(START_NED_M) + [1.5 * math.cos(h), 1.5 * math.sin(h), -2.0]
    t = d["t_mission_s"][mm]
    k = (t > circle.t_start_s + 0.5) & (t < circle.t_end_s - 0.5)
    radius = np.linalg.norm(ned[k] - center, axis=1)
    assert np.max(np.abs(radius - 1.5)) < 0.02, (radius.min(), radius.max())
    # headings: each yaw segment tracked within 2 deg RMSE (against x_d's psi, the flown reference)
    segs = {seg.type + str(i): seg for i, seg in enumerate(m.segments)}
    figures = {name: heading_rmse_deg(d, seg.t_start_s, seg.t_end_s) for name, seg in segs.items()
               if name in ("hover1", "circle2", "hover3")}
    print(interface, "heading RMSE deg", {k: round(v, 3) for k, v in figures.items()})
    assert all(v <= 2.0 for v in figures.values()), figures
    # and the reference did turn: 90 deg right, a whole turn left along the circle, 30 deg/s left
    yaw_end = {name: -math.degrees(np.interp(seg.t_end_s - 0.2, t, np.unwrap(d["xr8"][mm])))
               for name, seg in segs.items()}
    assert yaw_end["hover1"] == pytest.approx(HEADING_DEG + 90.0, abs=0.5)
    assert yaw_end["circle2"] == pytest.approx(HEADING_DEG + 90.0 - 360.0, abs=0.5)
