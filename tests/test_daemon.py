"""The daemon flying the real sim-bridge process over real UDP on 127.0.0.1."""
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from offboard.control.mpc import ControllerConfig  # noqa: E402
from offboard.daemon import DaemonConfig, Flight, fly  # noqa: E402
from offboard.link import px4  # noqa: E402
from offboard.link.connection import VehicleLink  # noqa: E402
from offboard.mission import load_mission  # noqa: E402
from offboard.runlog import RunLog  # noqa: E402
from offboard.simproc import SimProcess  # noqa: E402
from offboard.model.params import VehicleParams  # noqa: E402

from inputcheck import check_inputs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "config" / "missions"
SAFE = {"COM_OBL_RC_ACT": 4}
PX4_1_13 = "1.13.3"  # the actuator interface needs a vehicle that announces PX4 <= 1.13
MAX_STEP_HOVER = 0.2  # rotor input change per tick (u units, range 0-7) after 1 s; measured 0.04-0.06
MAX_STEP_HELIX = 0.5  # measured 0.18


def px4_version_for(interface: str) -> str | None:
    return PX4_1_13 if interface == "actuator" else None


def flight(tmp_path, mission, interface="actuator", rate=10.0, lockstep=True, reference="flatness",
           sim_params=SAFE, **cfg_over):
    params_m = load_mission(MISSIONS / mission)
    from offboard.model.params import VehicleParams
    params = VehicleParams.load()
    ctrl = ControllerConfig.load().with_(reference=reference)
    cfg = DaemonConfig.load().with_(interface=interface, rate_hz=rate, lockstep=lockstep,
                                    log_dir=str(tmp_path), plots=False, **cfg_over)
    with SimProcess(lockstep=lockstep, step_s=1.0 / rate, params=sim_params,
                    px4_version=px4_version_for(interface)) as sim:
        s = fly(cfg.with_(connect=sim.connect_url), ctrl, params, params_m.trajectory(), params_m.duration_s,
                params_m.name, geofence=params_m.geofence, start_ned_m=params_m.start_ned_m)
    return s


def read_tlog(path):
    m = mavutil.mavlink_connection(str(path), dialect="common")
    counts = {}
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts


@pytest.mark.parametrize("interface", ["actuator", "attitude_rate"])
def test_full_mission_takeoff_to_landed_and_disarmed(tmp_path, interface):
    s = flight(tmp_path, "takeoff_hover_land.yaml", interface=interface)
    assert s["result"] == "completed", s["events"]
    texts = [e["text"] for e in s["events"]]
    assert "landed and disarmed" in texts
    assert s["overruns"] == 0
    print("inputs:", check_inputs(s, VehicleParams.load(), max_step_change=MAX_STEP_HOVER))
    assert s["guard"]["pass"] > 150 and s["guard"]["hover"] == 0 and s["guard"]["fallback"] == 0
    assert s["rmse_pos_m"] < (0.002 if interface == "actuator" else 0.05)
    # the tlog holds both directions, frame for frame
    counts = read_tlog(s["tlog"])
    sp = "SET_ACTUATOR_CONTROL_TARGET" if interface == "actuator" else "SET_ATTITUDE_TARGET"
    assert counts[sp] == s["tx_by_type"][sp] == s["setpoints_sent"]
    assert counts["ODOMETRY"] == s["rx_by_type"]["ODOMETRY"]
    assert Path(s["run_dir"], "summary.json").exists() and Path(s["files"]["npz"]).exists()


def test_demo_helix_matches_in_process_closed_loop(tmp_path):
    """The paper's helix over UDP in lockstep (actuator, flatness) vs in-process: within 1.5x."""
    from offboard.control.closed_loop import fly_paper_helix
    s = flight(tmp_path, "helix.yaml")
    inproc = fly_paper_helix(duration_s=20.0).rmse_pos_m(5.0)
    assert s["result"] == "completed"
    assert s["rmse_pos_m"] <= 1.5 * inproc
    # the start asks for more than u_max (plan violation 2.2): clipped as sent, under tolerance after 1 s
    print("inputs:", check_inputs(s, VehicleParams.load(), max_step_change=MAX_STEP_HELIX))
    assert s["mission_wall_s"] <= 2.0  # 20 s of flight in <= 1/10 of it


def test_offboard_refused_without_setpoints_is_reported(tmp_path):
    """A flight whose stream never starts is refused OFFBOARD by the vehicle: reported by name. No
    setpoint goes out before the hand-over (the hand-over's own hover keep-alive, while its LAND
    command waits for an ACK in OFFBOARD, may send one when the ACK is slower than a control period:
    seen once beside the other test worker)."""
    from offboard.model.params import VehicleParams

    class NoStream(Flight):
        sent_before_handover = None

        def _idle_setpoint(self):  # claims to stream but sends nothing
            self.feed.mark_used()
            return True

        def finish(self, aborted, stopped=False):
            self.sent_before_handover = self.stats.setpoints_sent
            super().finish(aborted, stopped)

    params = VehicleParams.load()
    m = load_mission(MISSIONS / "takeoff_hover_land.yaml")
    cfg = DaemonConfig.load().with_(interface="actuator", lockstep=False, log_dir=str(tmp_path), plots=False)
    with SimProcess(lockstep=False, params=SAFE, px4_version=PX4_1_13) as sim:
        link = VehicleLink(sim.connect_url)
        try:
            f = NoStream(link, params, ControllerConfig.load(), cfg, m.trajectory(), m.duration_s, m.name,
                         RunLog(tmp_path, "refused"))
            s = f.run()
        finally:
            link.close()
    # PX4 v1.14+ accepts OFFBOARD while disarmed whatever the stream; arming is what the missing
    # offboard signal refuses
    assert s["result"] == "aborted: arming refused: TEMPORARILY_REJECTED"
    assert f.sent_before_handover == 0


def test_vehicle_leaving_offboard_is_detected_and_not_fought(tmp_path):
    """A ground station switches the vehicle to Hold mid-mission: the daemon reports it and stops
    sending setpoints (it does not re-take OFFBOARD)."""
    from offboard.model.params import VehicleParams
    params = VehicleParams.load()
    m = load_mission(MISSIONS / "takeoff_hover_land.yaml")
    cfg = DaemonConfig.load().with_(interface="actuator", lockstep=False, rate_hz=20.0, log_dir=str(tmp_path),
                                    plots=False)
    with SimProcess(lockstep=False, params=SAFE, px4_version=PX4_1_13) as sim:
        link = VehicleLink(sim.connect_url)
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sim.vehicle_port}", source_system=255,
                                         source_component=190, dialect="common")

        def other_pilot(f):
            # wait until the flight is tracking, then switch to Hold from another system
            deadline = time.monotonic() + 30
            while f.stats.ticks < 40 and time.monotonic() < deadline:
                time.sleep(0.05)
            main, sub = px4.decode_custom_mode(px4.HOLD)
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 129, main, sub, 0, 0, 0, 0)

        try:
            f = Flight(link, params, ControllerConfig.load(), cfg, m.trajectory(), m.duration_s, m.name,
                       RunLog(tmp_path, "left"))
            th = threading.Thread(target=other_pilot, args=(f,), daemon=True)
            th.start()
            s = f.run()
            sent_at_end = link.tx_by_type.get("SET_ACTUATOR_CONTROL_TARGET", 0)
            time.sleep(0.3)
            link.poll(0.0)
            assert link.tx_by_type.get("SET_ACTUATOR_CONTROL_TARGET", 0) == sent_at_end
        finally:
            link.close()
            gcs.close()
    assert s["result"].startswith("aborted: vehicle left OFFBOARD (now AUTO.LOITER)")
    assert any("leaving it there" in e["text"] for e in s["events"])


@pytest.mark.parametrize("sig,group", [("SIGTERM", False), ("SIGINT", True)])
def test_signal_mid_flight_lands_and_leaves_a_readable_tlog(tmp_path, sig, group):
    """SIGTERM to the daemon, or Ctrl-C (SIGINT to the whole process group, the --sim vehicle
    included): the daemon lands the vehicle, which must still be there to answer, and exits 0."""
    p = subprocess.Popen([sys.executable, "-m", "offboard.cli", "mission", "run",
                          str(MISSIONS / "takeoff_hover_land.yaml"), "--sim", "--lockstep", "--rate", "10",
                          "--log-dir", str(tmp_path), "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                         start_new_session=True)
    # lockstep is fast: wait for the run folder's CSV to show the mission under way
    deadline = time.monotonic() + 60
    csv = None
    while time.monotonic() < deadline:
        found = list(Path(tmp_path).glob("*/samples.csv"))
        if found and found[0].stat().st_size > 20000:
            csv = found[0]
            break
        time.sleep(0.02)
    assert csv is not None, "flight did not start"
    signum = getattr(signal, sig)
    t_sig = time.monotonic()
    if group:
        os.killpg(p.pid, signum)
    else:
        p.send_signal(signum)
    out, err = p.communicate(timeout=60)
    exit_s = time.monotonic() - t_sig
    assert p.returncode == 0, err
    assert exit_s < 3.0, exit_s  # Land acknowledged, logs flushed and fsynced, exit 0 within 3 s
    s = json.loads(out)
    assert s["result"] == f"stopped by {sig}"
    # the plots (the slow part of finishing) are left for later, and drawn by `offboard plots`
    assert s["plots_skipped"].startswith(f"stopped by {sig}") and "position_error" not in s["files"]
    if not group:
        p2 = subprocess.run([sys.executable, "-m", "offboard.cli", "plots", s["run_dir"]], capture_output=True,
                            text=True, timeout=120, cwd=ROOT)
        assert p2.returncode == 0, p2.stderr
        after = json.loads((Path(s["run_dir"]) / "summary.json").read_text())
        assert "plots_skipped" not in after and Path(after["files"]["position_error"]).stat().st_size > 10_000
    texts = [e["text"] for e in s["events"]]
    assert "DO_SET_MODE AUTO.LAND: ACCEPTED" in texts
    assert "vehicle in AUTO.LAND; not waiting for touchdown (stopped)" in texts
    counts = read_tlog(s["tlog"])
    assert s["interface"] == "attitude_rate"  # config/daemon.yaml's default
    assert counts["SET_ATTITUDE_TARGET"] == s["setpoints_sent"] > 0
    assert s["guard"]["pass"] > 0


@pytest.mark.exclusive  # asserts overruns and latency: alone on the machine
def test_real_time_loop_at_50_hz(tmp_path):
    """Real-time pacing (vehicle at wall-clock speed), 50 Hz control: on time, tracking."""
    from faultproxy import hover_mission
    # take off to 2 m, hover, end in the air holding (landing: the full-mission tests; 5-min soak: -m slow)
    mission = hover_mission(tmp_path, hover_s=3.0, land=False)
    s = flight(tmp_path, str(mission), interface="attitude_rate", rate=50.0, lockstep=False, end_action="hold")
    assert s["result"] == "completed", s["events"]
    assert s["overruns"] <= 2  # of ~500 ticks: a scheduling hiccup on a busy 2-core machine, not a pattern
    assert s["latency_ms_p99"] < 20.0
    assert s["rmse_pos_m"] < 0.05
    ticks_expected = s["duration_s"] * 50.0
    assert abs(s["ticks"] - ticks_expected) <= 3
    # the daemon asked for ODOMETRY at 2 x 50 Hz and got it (PX4's onboard 30 Hz until the request;
    # tests/test_reliability_link.py flies the case where the vehicle keeps 30 Hz)
    from faultproxy import odometry_hz
    hz = odometry_hz(s["tlog"], skip_s=2.0)  # from 2 s on (the request goes out in preflight)
    print("odometry", round(hz, 1), "Hz")
    assert hz == pytest.approx(100.0, rel=0.05), hz


@pytest.mark.parametrize("text,words", [
    ("name: x\nsegments:\n  - type: teleport\n", ":3"),
    ("name: x\nsegments:\n  - type: hover\n", "duration_s"),
])
def test_mission_validation_errors_reach_the_user(tmp_path, text, words):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    p = subprocess.run([sys.executable, "-m", "offboard.cli", "mission", "run", str(f), "--sim"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 2
    assert str(f) in p.stderr and words in p.stderr


def mismatch_flight(tmp_path, mission_file: str, seed: int, ctrl=None):
    """``mission_file`` flown at 50 Hz, lockstep, attitude_rate against config/sim_mismatch.yaml at
    ``seed`` (the truth is not the model): (summary, mission, samples)."""
    from offboard.runlog import load_samples
    m = load_mission(MISSIONS / mission_file)
    cfg = DaemonConfig.load().with_(interface="attitude_rate", rate_hz=50.0, lockstep=True, log_dir=str(tmp_path),
                                    plots=False)
    with SimProcess(lockstep=True, step_s=0.02, extra_args=["--config", str(ROOT / "config" / "sim_mismatch.yaml"),
                                                            "--seed", str(seed)]) as sim:
        s = fly(cfg.with_(connect=sim.connect_url), ctrl or ControllerConfig.load(), VehicleParams.load(),
                m.trajectory(), m.duration_s, m.name, geofence=m.geofence, start_ned_m=m.start_ned_m)
    return s, m, load_samples(Path(s["run_dir"]) / "samples.csv")


def test_landing_in_wind_idles_the_rotors_at_touchdown_and_the_vehicle_stays_put(tmp_path):
    """sim_mismatch.yaml (2.8 m/s of wind on drag, gusts, weak rotors, telemetry noise): after the
    land segment's touchdown the rotors idle (logged ``idle``, zero thrust) instead of holding the
    weight on the ground, where the wind slid the vehicle (a lemniscate: 10 cm in its last second)."""
    from offboard.control.ground import touchdown_time_s
    from offboard.control.mpc import tabulate_for
    s, m, d = mismatch_flight(tmp_path, "takeoff_hover_land.yaml", seed=2)
    params, ctrl = VehicleParams.load(), ControllerConfig.load()
    assert s["result"] == "completed", s["events"]
    texts = [e["text"] for e in s["events"]]
    assert any(t.startswith("touchdown at mission time") for t in texts), texts
    assert "landed and disarmed" in texts
    idle = d["action"] == "idle"
    assert 5 <= idle.sum() and np.all(idle[np.argmax(idle):])   # idle from touchdown to the mission's end
    t_idle = d["t_mission_s"][idle]
    # the descent's last 5 cm: the reference of this mission lands at rest at its start height
    t_td = touchdown_time_s(tabulate_for(params, ctrl, m.trajectory(), m.duration_s, extra_knots=2), m.duration_s)
    assert t_td is not None and t_td - 0.05 <= t_idle[0] <= m.duration_s
    u = np.stack([d[f"u{i}"] for i in range(4)], 1)[idle]
    assert np.all(u == params.u_min)
    rest = idle & (d["t_mission_s"] >= t_idle[0] + 0.2)   # the last centimetre of the fall is over
    xy = np.stack([d["x0"], d["x1"]], 1)[rest]
    z = d["x2"][rest]
    assert rest.sum() >= 20
    # means of 10 samples: the telemetry's 2 mm noise averages to 0.6 mm per axis
    drift_m = float(np.linalg.norm(xy[-10:].mean(axis=0) - xy[:10].mean(axis=0)))
    print(f"touchdown at {t_idle[0]:.2f} s (reference's last 5 cm from {t_td:.2f} s), "
          f"{idle.sum()} idle ticks, drift {drift_m * 1e3:.1f} mm, height mean {z.mean() * 1e3:.1f} max {z.max() * 1e3:.1f} mm")
    assert drift_m < 0.005                                        # no sliding in the wind
    assert abs(float(z.mean())) < 0.002 and float(np.max(np.abs(z))) < 0.012   # resting: no hop


def test_a_command_the_encoder_refuses_sends_the_guard_s_hover_not_silence(tmp_path):
    """Weights ten times stiffer than Table 1's on the paper helix's 1.4 m entry jump (a mismatched
    truth): the plan diverges and asks for body rates beyond the encoder's 20 rad/s. Each refused
    command is replaced by the guard's hover (logged ``hover``, counted in ``commands_refused``),
    never by silence: before, nothing went out, PX4's offboard loss loomed and the lockstep vehicle
    stopped ("no HEARTBEAT within 3 s")."""
    stiff = ControllerConfig.load().with_(q_diag=[1000.0] * 3 + [1.0] * 3 + [10.0] * 3 + [1.0] * 3)
    s, _, d = mismatch_flight(tmp_path, "helix.yaml", seed=1, ctrl=stiff)
    texts = [e["text"] for e in s["events"]]
    refused = [t for t in texts if t.startswith("setpoint refused by encoder")]
    print(s["result"], s["commands_refused"], s["guard"], len(refused))
    assert s["commands_refused"] >= 3 and len(refused) == s["commands_refused"]
    assert not any("no setpoint sent for" in t or "no HEARTBEAT" in t for t in texts), texts
    assert s["held_after_silence"] == 0
    mission = d["phase"] == "mission"
    # every tick of the mission sent something: the MPC's command, or the hover in its place
    assert set(d["action"][mission]) <= {"pass", "hover", "idle", "fallback"}
    assert int(np.sum(d["action"][mission] == "hover")) >= s["commands_refused"]
    # a setpoint for every tick the MPC ran (SET_ATTITUDE_TARGET counted on the wire)
    assert s["tx_by_type"]["SET_ATTITUDE_TARGET"] >= int(np.sum(mission & (d["action"] != "fallback")))
