"""The daemon against a PX4 v1.14+ vehicle (issue 13 items 2-3): preflight gates refuse with exit 2
and one line naming the parameter or message, the value and the fix; in-flight estimator gates (EKF
reset, invalid estimate); a link cut with COM_OBL_RC_ACT 0 and no RC ends in AUTO.RTL at home."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from faultproxy import ProxiedSim, events, fly_mission, hover_mission, mavlink, read_tlog_frames
from inputcheck import check_inputs
from offboard.control.mpc import ControllerConfig
from offboard.daemon import DaemonConfig, Flight, PreflightRefused
from offboard.link import px4
from offboard.link.connection import VehicleLink
from offboard.mission import load_mission
from offboard.model.params import VehicleParams
from offboard.runlog import RunLog
from offboard.simproc import SimProcess
from test_sim_support import sim_yaml

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "config" / "missions"
SAFE = {"COM_OBL_RC_ACT": 4}


def test_actuator_interface_against_the_default_vehicle_exits_2_naming_the_version(tmp_path):
    """`offboard mission run ... --sim --interface actuator`: the built-in vehicle announces PX4
    1.15.0, which ignores SET_ACTUATOR_CONTROL_TARGET: refused before anything is sent, exit 2."""
    p = subprocess.run([sys.executable, "-m", "offboard.cli", "mission", "run", str(MISSIONS / "takeoff_hover_land.yaml"),
                        "--sim", "--interface", "actuator", "--log-dir", str(tmp_path)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if "preflight refused" in ln]
    assert len(lines) == 1 and lines[0].startswith("offboard: preflight refused: "), p.stderr
    assert "AUTOPILOT_VERSION" in lines[0] and "PX4 1.15.0" in lines[0] and "0x010F00FF" in lines[0]
    assert "attitude_rate" in lines[0] and "PX4 <= 1.13" in lines[0]
    assert p.stdout == ""


def _preflight(tmp_path, sim_params: dict, interface: str = "attitude_rate", **cfg_over):
    """Flight.preflight() alone against a lockstep vehicle: (flight, the refusal or None)."""
    params = VehicleParams.load()
    m = load_mission(MISSIONS / "takeoff_hover_land.yaml", params)
    cfg = DaemonConfig.load().with_(interface=interface, lockstep=True, rate_hz=10.0, log_dir=str(tmp_path),
                                    plots=False, **cfg_over)
    with SimProcess(lockstep=True, step_s=0.1, params=sim_params) as sim:
        link = VehicleLink(sim.connect_url)
        try:
            f = Flight(link, params, ControllerConfig.load(), cfg, m.trajectory(), m.duration_s, m.name,
                       RunLog(tmp_path, "preflight"), geofence=m.geofence, start_ned_m=m.start_ned_m)
            try:
                f.preflight()
                return f, None
            except PreflightRefused as exc:
                return f, exc
        finally:
            link.close()


@pytest.mark.parametrize("sim_params,words,fix", [
    (dict(SAFE, MAV_FWDEXTSP=0), "MAV_FWDEXTSP = 0", "set MAV_FWDEXTSP = 1"),
    (dict(SAFE, MAV_TYPE=0), "HEARTBEAT.type = 0 (MAV_TYPE_GENERIC)", "set MAV_TYPE"),
    ({"COM_OBL_RC_ACT": 0}, "COM_OBL_RC_ACT = 0 (Position)", "set COM_OBL_RC_ACT = 4 (Land) or 5 (Hold)"),
])
def test_preflight_refusals_name_the_parameter_the_value_and_the_fix(tmp_path, sim_params, words, fix):
    f, exc = _preflight(tmp_path, sim_params)
    assert isinstance(exc, PreflightRefused), f.stats.events
    assert words in exc.line and fix in exc.line and "\n" not in exc.line
    assert f.preflight_result["refused"] == exc.line
    assert f.summary()["preflight"]["refused"] == exc.line
    assert f.preflight_result["px4_version"] == "1.15.0"  # AUTOPILOT_VERSION was read first


@pytest.mark.parametrize("sim_params, interface, px4_version, words", [
    (dict(SAFE, MAV_FWDEXTSP=0), "attitude_rate", None, "MAV_FWDEXTSP = 0: PX4 drops every SET_ATTITUDE_TARGET"),
    (dict(SAFE, MAV_FWDEXTSP=0), "actuator", "1.13.3", "MAV_FWDEXTSP = 0: PX4 drops every SET_ACTUATOR_CONTROL_TARGET"),
    (dict(SAFE, MAV_TYPE=0), "attitude_rate", None, "HEARTBEAT.type = 0 (MAV_TYPE_GENERIC)"),
    ({"COM_OBL_RC_ACT": 0}, "attitude_rate", None, "COM_OBL_RC_ACT = 0 (Position)"),
])
def test_cli_refusals_exit_2_with_one_line(tmp_path, sim_params, interface, px4_version, words):
    """`offboard mission run` against a vehicle a gate refuses: exit 2, one stderr line naming the
    parameter or message and the value, nothing on stdout; the vehicle is never asked for OFFBOARD or
    arming (the tlog holds every frame sent)."""
    with SimProcess(lockstep=True, step_s=0.1, params=sim_params, px4_version=px4_version) as sim:
        p = subprocess.run([sys.executable, "-m", "offboard.cli", "mission", "run",
                            str(MISSIONS / "takeoff_hover_land.yaml"), "--interface", interface, "--rate", "10",
                            "--lockstep", "--connect", sim.connect_url, "--log-dir", str(tmp_path)],
                           capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 2, (p.stdout, p.stderr[-2000:])
    lines = [ln for ln in p.stderr.splitlines() if "preflight refused" in ln]
    assert len(lines) == 1 and lines[0].startswith("offboard: preflight refused: ") and words in lines[0], p.stderr
    assert p.stdout == ""
    (tlog,) = Path(tmp_path).glob("*/flight.tlog")
    ours = [m for _, m in read_tlog_frames(tlog) if (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)]
    commands = {m.command for m in ours if m.get_type() == "COMMAND_LONG"}
    assert mavlink.MAV_CMD_REQUEST_MESSAGE in commands  # AUTOPILOT_VERSION asked for first
    # never asked for OFFBOARD or arming; the only setpoints are lockstep's idle ones (thrust 0) that
    # step the waiting vehicle's clock
    assert not commands & {mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM}, commands
    thrusts = [m.thrust if m.get_type() == "SET_ATTITUDE_TARGET" else m.controls[3] for m in ours
               if m.get_type() in ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET")]
    assert all(t == 0.0 for t in thrusts), thrusts


def test_unsafe_params_warn_and_the_hover_thrust_is_read_for_the_estimator(tmp_path):
    """PX4's default COM_OBL_RC_ACT 0 passes with preflight.unsafe_params: warn (warned, named);
    MPC_THR_HOVER 0.30 against the model's 0.50: warned beyond 15 %, exposed as the prior."""
    f, exc = _preflight(tmp_path, {"COM_OBL_RC_ACT": 0, "MPC_THR_HOVER": 0.3}, unsafe_params="warn")
    assert exc is None
    pr = f.summary()["preflight"]
    assert pr["COM_OBL_RC_ACT"] == 0 and pr["MPC_THR_HOVER"] == pytest.approx(0.3)
    assert pr["hover_thrust_prior"] == pytest.approx(0.3) and pr["model_hover_thrust"] == pytest.approx(0.5005, abs=1e-4)
    assert any(t.startswith("COM_OBL_RC_ACT = 0 (Position)") for t in pr["findings"]), pr
    assert any(t.startswith("MPC_THR_HOVER = 0.300, the model's hover thrust = 0.501 (40 % apart") for t in pr["findings"])
    texts = [e["text"] for e in f.stats.events]
    assert any(t.startswith("preflight warning: COM_OBL_RC_ACT = 0") for t in texts), texts
    assert "MAV_FWDEXTSP = 1" in texts and "HEARTBEAT.type = 2 (MAV_TYPE_QUADROTOR)" in texts


# ---------------------------------------------------------------- in flight: the estimate
def _estimator_flight(tmp_path, estimator: dict, **cfg_over):
    """Lockstep 10 Hz attitude_rate hover mission (2 m, 8 s) against a vehicle whose EKF does
    ``estimator`` (sim.yaml's estimator section); returns the summary and the samples."""
    mission = hover_mission(tmp_path, hover_s=8.0)
    cfg = sim_yaml(tmp_path, estimator=estimator)
    with SimProcess(lockstep=True, step_s=0.1, params=SAFE, extra_args=["--config", cfg]) as sim:
        s = fly_mission(sim, mission, tmp_path, interface="attitude_rate", rate_hz=10.0, lockstep=True, **cfg_over)
    return s, dict(np.load(s["files"]["npz"]))


RESET = {"reset_at_s": 11.0, "reset_position_ned_m": [2.0, 0.0, 0.0], "reset_yaw_rad": 0.3}


def test_ekf_reset_mid_flight_no_setpoint_from_the_jump_then_replan(tmp_path):
    """A 2 m EKF position reset (and 0.3 rad of heading) in the hover: the tick that shows it sends the guard's hover (no
    MPC solve on the jump), the jump is taken out of later states (guard.estimator_reset: shift),
    the MPC is reset and re-plans from the new state; the vehicle does not chase the jump (stays
    level, on the reference) and the flight completes."""
    s, d = _estimator_flight(tmp_path, RESET)
    assert s["result"] == "completed", s["result"]
    ev = events(s, "EKF reset: ODOMETRY reset_counter 0 -> 1: position jumped 2.0")
    assert len(ev) == 1 and "no setpoint from the jump; guard: hover" in ev[0]["text"]
    assert "MPC reset, re-planning from the new state; the mission goes on shifted by the jump" in ev[0]["text"]
    assert s["guard_faults"]["estimator_reset"] == 1
    print("inputs:", check_inputs(s, VehicleParams.load(), max_step_change=0.2))
    assert s["ekf_reset_offset"]["ned_m"] == pytest.approx([2.0, 0.0, 0.0], abs=0.05)
    assert s["ekf_reset_offset"]["yaw_ned_deg"] == pytest.approx(17.19, abs=0.1) and "heading +17.2 deg" in ev[0]["text"]
    m = d["phase"] == "mission"
    hover = np.flatnonzero(d["action"][m] == "hover")
    assert len(hover) == 1  # exactly the reset's tick ...
    k = int(hover[0])
    assert d["replanned"][m][k] == 0  # ... and nothing computed on the jump
    after = d["action"][m][k + 1:]
    n_pass = int(np.argmax(after != "pass")) if np.any(after != "pass") else len(after)
    assert n_pass > 20 and np.all(after[n_pass:] == "idle")  # the MPC's commands, then the touchdown's idle
    assert np.all(d["replanned"][m][k + 1:k + 20] == 1)
    x = np.stack([d[f"x{i}"] for i in range(12)], 1)[m]
    assert np.abs(np.diff(x[:, 0])).max() < 0.1  # the logged (mission-frame) state has no jump
    assert np.degrees(np.abs(x[k:, 6:8]).max()) < 5.0 and np.linalg.norm(x[k:, 3:6], axis=1).max() < 1.1
    assert s["rmse_pos_m"] < 0.05
    assert "landed and disarmed" in [e["text"] for e in s["events"]]


def test_ekf_reset_falls_back_when_configured(tmp_path):
    from dataclasses import replace
    s, d = _estimator_flight(tmp_path, RESET, guard=replace(DaemonConfig.load().guard, estimator_reset="fallback"))
    assert s["result"].startswith("aborted: guard fallback: EKF reset: ODOMETRY reset_counter 0 -> 1"), s["result"]
    assert "(guard.estimator_reset: fallback)" in s["result"]
    texts = [e["text"] for e in s["events"]]
    assert "DO_SET_MODE AUTO.LAND: ACCEPTED" in texts and "landed and disarmed" in texts


@pytest.mark.parametrize("report, named", [("flags", "ESTIMATOR_STATUS flags 0x"),
                                            ("variances", "ODOMETRY position variance 100 m^2 > 1")])
def test_invalid_estimate_hovers_then_resumes(tmp_path, report, named):
    """1 s of a bad estimate, reported by ESTIMATOR_STATUS alone (GPS_GLITCH, no position or velocity
    solution) or by ODOMETRY's variances alone (100 m^2): the guard hovers (shorter than
    hover_timeout_s 2 s), then the MPC re-plans and the flight completes."""
    s, d = _estimator_flight(tmp_path, {"invalid_at_s": 11.0, "invalid_s": 1.0, "invalid_report": report})
    assert s["result"] == "completed", s["result"]
    bad = [e["text"] for e in events(s, "estimate invalid: ") if "guard:" not in e["text"]]
    assert len(bad) == 1 and named in bad[0], bad
    if report == "flags":
        assert "GPS_GLITCH" in bad[0] and "missing" in bad[0], bad
    assert events(s, "estimate invalid: guard: hover") and events(s, "estimate valid again")
    n = s["guard_faults"]["estimate_invalid"]
    assert 9 <= n <= 12, n  # 1 s at 10 Hz
    m = d["phase"] == "mission"
    assert np.sum((d["action"][m] == "hover") & (d["replanned"][m] == 0)) == n


@pytest.mark.parametrize("bad_estimate", ["hover", "fallback"])
def test_invalid_estimate_falls_back(tmp_path, bad_estimate):
    """3 s of a bad estimate (ESTIMATOR_STATUS): with guard.bad_estimate hover (the default) the guard hovers for
    hover_timeout_s (2 s), then falls back; with fallback it falls back at once. The fallback is
    Land (guard.fallback), accepted, and the vehicle lands and disarms."""
    from dataclasses import replace
    guard = replace(DaemonConfig.load().guard, bad_estimate=bad_estimate)
    s, d = _estimator_flight(tmp_path, {"invalid_at_s": 11.0, "invalid_s": 3.0, "invalid_report": "flags"},
                             guard=guard)
    if bad_estimate == "hover":
        assert s["result"].startswith("aborted: guard fallback: estimate invalid (ESTIMATOR_STATUS flags"), s["result"]
        assert s["result"].endswith("for more than 2.0 s"), s["result"]
        n = s["guard_faults"]["estimate_invalid"]
        assert 20 <= n <= 23, n  # 2 s of hover at 10 Hz, then the fallback
    else:
        assert s["result"].startswith("aborted: guard fallback: estimate invalid: ESTIMATOR_STATUS flags"), s["result"]
        assert s["result"].endswith("(guard.bad_estimate: fallback)"), s["result"]
        assert s["guard_faults"]["estimate_invalid"] == 1
    texts = [e["text"] for e in s["events"]]
    assert "DO_SET_MODE AUTO.LAND: ACCEPTED" in texts and "landed and disarmed" in texts


def test_unknown_variances_are_not_judged(tmp_path):
    """ODOMETRY covariances all NaN (MAVLink: unknown) through a window where a known variance would be
    100 m^2: nothing is judged on them, no hover, the flight completes."""
    s, d = _estimator_flight(tmp_path, {"invalid_at_s": 11.0, "invalid_s": 1.0, "invalid_report": "variances",
                                        "variances_unknown": True})
    assert s["result"] == "completed", s["result"]
    assert not events(s, "estimate invalid"), [e["text"] for e in events(s, "estimate invalid")]
    assert "estimate_invalid" not in s["guard_faults"], s["guard_faults"]
    m = d["phase"] == "mission"
    assert not np.any(d["action"][m] == "hover")
    assert s["rmse_pos_m"] < 0.01, s["rmse_pos_m"]


# ---------------------------------------------------------------- link cut, PX4's default failsafe
@pytest.mark.slow  # suite budget: 21 s; by default the Land cut (test_reliability_link) and the sim's RTL (test_sim_px4)
def test_link_cut_with_com_obl_rc_act_0_vehicle_returns_home_and_lands(tmp_path):
    """Real time, COM_OBL_RC_ACT 0 (PX4's default, allowed here with unsafe_params: warn), no RC:
    a 2 s link cut 2 m north of home -> the vehicle goes to AUTO.RTL, climbs to RTL_RETURN_ALT, flies
    home and lands there; the daemon sees AUTO.RTL, stops and does not fight it."""
    mission = tmp_path / "north.yaml"
    mission.write_text("""name: north
frame: local
start: {north_m: 0.0, east_m: 0.0, up_m: 0.0}
limits: {max_speed_m_s: 1.5, max_accel_m_s2: 1.5, max_climb_m_s: 1.0}
geofence: {north_min_m: -3.0, north_max_m: 5.0, east_min_m: -3.0, east_max_m: 3.0, up_max_m: 6.0}
segments:
  - type: takeoff
    up_m: 2.0
  - type: waypoints
    points:
      - {north_m: 2.0, east_m: 0.0, up_m: 2.0}
  - type: hover
    duration_s: 5.0
  - type: land
""")
    m = load_mission(mission, VehicleParams.load())
    # (a brisk descent and disarm keep the test short: MPC_LAND_SPEED 1.5 m/s, COM_DISARM_LAND 0.5 s)
    with ProxiedSim(lockstep=False, params={"COM_OBL_RC_ACT": 0, "RTL_RETURN_ALT": 3.0, "MPC_LAND_SPEED": 1.5,
                                            "COM_DISARM_LAND": 0.5}, seed=3) as sim:
        px = sim.proxy
        st = {}
        track = []  # (t, north, east, down) of every LOCAL_POSITION_NED the vehicle sent (relayed or not)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True

        def watch(data):
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "LOCAL_POSITION_NED":
                    track.append((time.monotonic(), msg.x, msg.y, msg.z))
            return [data]
        px.mutate_down = watch

        def progress(flight, t_m, x):
            if "t_cut" not in st and x[0] > 1.9 and abs(x[3]) < 0.1:  # arrived 2 m north: hovering
                st["t_cut"] = px.cut(2.0)
                st["north_m"] = float(x[0])

        t0 = time.monotonic()
        s = fly_mission(sim, mission, tmp_path, progress=progress, interface="attitude_rate", rate_hz=20.0,
                        unsafe_params="warn")
        print(f"cut at {st['t_cut'] - t0:.1f} s, daemon done at {time.monotonic() - t0:.1f} s")
        assert st["north_m"] == pytest.approx(2.0, abs=0.3)
        t_cut = st["t_cut"]
        assert s["result"].startswith("aborted: vehicle left OFFBOARD (now AUTO.RTL); not fighting it"), s["result"]
        assert events(s, "vehicle already in AUTO.RTL; leaving it there")
        assert any(t.startswith("COM_OBL_RC_ACT = 0") for t in s["preflight"]["findings"])
        # the vehicle lands at home by itself: watch its downlink at the proxy
        deadline = time.monotonic() + 40.0
        while time.monotonic() < deadline:
            hbs = [msg for t, msg in px.down("HEARTBEAT") if t > t_cut]
            if hbs and not hbs[-1].base_mode & 128:
                break
            time.sleep(0.25)
        modes = [mode for t, mode in px.modes() if t > t_cut]
        assert [md for md in modes if md != px4.OFFBOARD][0] == px4.RTL
        assert not hbs[-1].base_mode & 128, "not disarmed within 40 s"
        print(f"disarmed at {time.monotonic() - t0:.1f} s")
        texts = [msg.text for t, msg in px.down("STATUSTEXT") if t > t_cut]
        assert any("offboard lost, activating Return" in tx for tx in texts), texts
        assert any("RTL: home reached, landing" in tx for tx in texts), texts
        # the daemon never asked for a mode after the cut (no OFFBOARD, no Land)
        assert not [msg for t, msg in px.up("COMMAND_LONG") if t > t_cut and msg.command == 176]
        tr = np.array([p[1:] for p in track if p[0] > t_cut + 2.0])  # relayed after the cut (the proxy
    assert tr[:, 2].min() == pytest.approx(-3.0, abs=0.3)          # mutates only what it delivers)
    top = int(np.argmax(tr[:, 2] < -2.8))
    assert tr[top, 0] > 1.5                                          # climbed to RTL_RETURN_ALT first
    assert np.hypot(tr[-1, 0], tr[-1, 1]) < 0.3 and tr[-1, 2] == 0.0  # landed at home
