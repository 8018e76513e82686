"""sim-bridge speaks PX4 v1.14+ on the wire (docs/px4-behaviour.md, issue 13 item 1): one test per
fact, a pymavlink client against the real bridge process; lockstep where the fact allows it (exact
and fast), real time where rates are the fact."""
from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest

from offboard.link import px4
from sim_bridge.config import SimConfig
from test_sim_support import HOLD, HOVER_THRUST_01, LAND, OFFBOARD, POSCTL, RTL, BridgeProcess, mavlink, sim_yaml

LOCKSTEP = ("--lockstep", "--lockstep-step", "0.02", "--idle-after", "0")  # time moves only when driven


def _param(c, name: str):
    c.send(c.mav.param_request_read_encode(1, 1, name.encode(), -1))
    p = c.recv("PARAM_VALUE", 3, cond=lambda v: v.param_id == name)
    assert p is not None, f"no PARAM_VALUE {name}"
    if p.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", p.param_value))[0]
    return p.param_value


def _set_param(c, name: str, value) -> None:
    if isinstance(value, int):
        c.send(c.mav.param_set_encode(1, 1, name.encode(), struct.unpack("<f", struct.pack("<i", value))[0],
                                      mavlink.MAV_PARAM_TYPE_INT32))
    else:
        c.send(c.mav.param_set_encode(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))
    assert c.recv("PARAM_VALUE", 3, cond=lambda v: v.param_id == name) is not None


def _no_step(c, send, wait_s: float = 0.3) -> None:
    """Lockstep: ``send()`` a setpoint that must be ignored: no step (no newer ODOMETRY) follows."""
    t_last = c.last["ODOMETRY"].time_usec
    send()
    assert c.recv("ODOMETRY", wait_s, cond=lambda m: m.time_usec > t_last) is None


def _heartbeat_after_steps(c, drive, max_steps: int, seconds: float | None = None):
    """Lockstep: drive step by step until a HEARTBEAT arrives; (heartbeat, sim time it came with).
    ``seconds``: how far each drive advances (its step's end ODOMETRY is awaited)."""
    for _ in range(max_steps):
        msgs = c.after_step(drive, seconds=seconds)
        hb = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
        if hb:
            return hb[-1], msgs[-1].time_usec * 1e-6
    pytest.fail(f"no HEARTBEAT within {max_steps} steps")


# ---------------------------------------------------------------- version and the actuator interface
@pytest.mark.parametrize("version,actuator_ok", [(None, False), ("1.13.3", True), ("yaml:1.13.3", True)])
def test_autopilot_version_and_actuator_interface(tmp_path, version, actuator_ok):
    """AUTOPILOT_VERSION.flight_sw_version = (major<<24)|(minor<<16)|(patch<<8)|255 (default 1.15.0;
    --px4-version or the YAML's autopilot.px4_version); SET_ACTUATOR_CONTROL_TARGET is applied and
    proof of life only below 1.14."""
    if version is None:
        extra = ()
    elif version.startswith("yaml:"):
        extra = ("--config", sim_yaml(tmp_path, autopilot={"px4_version": version[5:]}))
    else:
        extra = ("--px4-version", version)
    with BridgeProcess(*LOCKSTEP, *extra, tmp_path=tmp_path) as b, b.client() as c:
        c.wait_heartbeat()
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
        av = c.recv("AUTOPILOT_VERSION", 2)
        want = (1, 13, 3) if version else (1, 15, 0)
        assert av.flight_sw_version == (want[0] << 24) | (want[1] << 16) | (want[2] << 8) | 255
        assert px4.decode_flight_sw_version(av.flight_sw_version) == (want, mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL)
        c.recv("ODOMETRY", 3)
        hover = [0.0, 0.0, 0.0, HOVER_THRUST_01]
        if actuator_ok:
            for _ in range(5):  # each accepted setpoint is one lockstep step
                c.after_step(lambda: c.actuator(hover))
        else:
            _no_step(c, lambda: c.actuator(hover))
        assert c.set_mode(OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED  # disarmed: always accepted
        if actuator_ok:
            assert c.arm() == mavlink.MAV_RESULT_ACCEPTED
        else:  # the actuator stream is no offboard signal on v1.14+
            assert c.arm() == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            c.recv("STATUSTEXT", 0.3)
            assert any("no offboard signal" in t.lower() for t in c.texts), c.texts
    assert b.proc.returncode == 0, b.log_text()


# ---------------------------------------------------------------- ODOMETRY, ESTIMATOR_STATUS
def test_odometry_is_px4_v114_local_ned_with_nan_covariance(tmp_path):
    """frame_id and child_frame_id LOCAL_NED, velocity in NED (equal to LOCAL_POSITION_NED's while
    yawed and moving sideways), q body->NED, pose diagonal and linear-velocity diagonal filled (the
    noise variances), everything else NaN, reset_counter 0; ESTIMATOR_STATUS flags all good."""
    noise = {"position_std_m": 0.01, "velocity_std_m_s": 0.02, "attitude_std_rad": 0.001, "rate_std_rad_s": 0.001}
    cfg = sim_yaml(tmp_path, physics={"noise": noise})
    with BridgeProcess("--config", cfg, *LOCKSTEP, tmp_path=tmp_path) as b, b.client() as c:
        c.recv("ODOMETRY", 5)
        for _ in range(5):
            c.after_step(lambda: c.rates(0.3))
        assert c.set_mode(OFFBOARD) == 0 and c.arm() == 0
        msgs = []
        for k in range(110):  # climb while yawing at 1 rad/s, then tilt: a sideways velocity in NED
            rates = (0.0, 0.0, 1.0) if k < 60 else ((0.0, -0.6, 0.0) if k < 75 else (0.0, 0.0, 0.0))
            msgs = c.after_step(lambda: c.rates(0.62, rates))
        od = msgs[-1]
        lp = next(m for m in reversed(msgs) if m.get_type() == "LOCAL_POSITION_NED")
        aq = next(m for m in reversed(msgs) if m.get_type() == "ATTITUDE_QUATERNION")
        assert (od.frame_id, od.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED)
        assert (od.vx, od.vy, od.vz) == (lp.vx, lp.vy, lp.vz)  # the same NED velocity, same step
        assert math.hypot(od.vx, od.vy) > 0.2 and abs(aq.q4) > 0.3  # really moving, really yawed
        assert list(od.q) == [aq.q1, aq.q2, aq.q3, aq.q4]
        # q is body->NED: the body x axis rotated by q points where ATTITUDE's yaw says
        w, x, y, z = od.q
        nose_ned = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z))
        att = next(m for m in reversed(msgs) if m.get_type() == "ATTITUDE")
        assert math.atan2(nose_ned[1], nose_ned[0]) == pytest.approx(att.yaw, abs=0.05)
        diag_pose, diag_vel = (0, 6, 11, 15, 18, 20), (0, 6, 11)
        assert [od.pose_covariance[i] for i in diag_pose] == pytest.approx([1e-4] * 3 + [1e-6] * 3, rel=1e-5)
        assert [od.velocity_covariance[i] for i in diag_vel] == pytest.approx([4e-4] * 3, rel=1e-5)
        assert all(math.isnan(v) for i, v in enumerate(od.pose_covariance) if i not in diag_pose)
        assert all(math.isnan(v) for i, v in enumerate(od.velocity_covariance) if i not in diag_vel)
        assert od.reset_counter == 0 and od.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT
        es = [m for m in c.last.values() if m.get_type() == "ESTIMATOR_STATUS"]
        assert es, "no ESTIMATOR_STATUS in 2.2 s of sim time"
        good = (mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
                | mavlink.ESTIMATOR_POS_HORIZ_REL | mavlink.ESTIMATOR_POS_HORIZ_ABS | mavlink.ESTIMATOR_POS_VERT_ABS)
        assert es[0].flags & good == good and not es[0].flags & mavlink.ESTIMATOR_GPS_GLITCH
    assert b.proc.returncode == 0, b.log_text()


def test_ekf_origin_reset_and_invalid_window(tmp_path):
    """EKF origin away from the start (local position of the start, HOME_POSITION, GPS_GLOBAL_ORIGIN);
    a reset at t = 1 s jumps the reported position by (2, 0, 0) m and the heading by 0.3 rad and
    increments reset_counter; from t = 2 s for 1 s the estimate is reported bad."""
    est = {"start_local_ned_m": [5.0, -3.0, 0.0], "reset_at_s": 1.0, "reset_position_ned_m": [2.0, 0.0, 0.0],
           "reset_yaw_rad": 0.3, "invalid_at_s": 2.0, "invalid_s": 1.0}
    cfg = sim_yaml(tmp_path, estimator=est)
    home = SimConfig.load().home
    with BridgeProcess("--config", cfg, *LOCKSTEP, tmp_path=tmp_path) as b, b.client() as c:
        od = c.recv("ODOMETRY", 5)
        assert (od.x, od.y, od.z) == (5.0, -3.0, 0.0) and od.reset_counter == 0
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == 0
        hp = c.recv("HOME_POSITION", 2)
        assert (hp.x, hp.y, hp.z) == (5.0, -3.0, 0.0)
        assert hp.latitude == pytest.approx(home.lat_deg * 1e7, abs=1.0)
        assert hp.longitude == pytest.approx(home.lon_deg * 1e7, abs=1.0)
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == 0
        go = c.recv("GPS_GLOBAL_ORIGIN", 2)
        # the origin is 5 m south and 3 m east of the start (1e-7 deg ~ 1.1 cm)
        assert (home.lat_deg * 1e7 - go.latitude) * 1.11e-2 == pytest.approx(5.0, abs=0.05)
        assert (go.longitude - home.lon_deg * 1e7) * 1.11e-2 * math.cos(math.radians(home.lat_deg)) == \
            pytest.approx(3.0, abs=0.05)
        seen = []
        for _ in range(40):  # 4 s of sim time in 0.1 s steps; the truth sits on the ground
            msgs = c.step(0.1)
            seen += msgs
        odo = [m for m in seen if m.get_type() == "ODOMETRY"]
        before = [m for m in odo if m.time_usec < 1_000_000]
        after = [m for m in odo if m.time_usec >= 1_000_000]
        assert all((m.x, m.y, m.reset_counter) == (5.0, -3.0, 0) for m in before)
        assert all((m.x, m.y, m.reset_counter) == (7.0, -3.0, 1) for m in after)
        yaw = [2 * math.atan2(m.q[3], m.q[0]) for m in after]
        assert yaw == pytest.approx([0.3] * len(yaw), abs=1e-6)
        es = {round(m.time_usec * 1e-6): m for m in seen if m.get_type() == "ESTIMATOR_STATUS"}
        assert es[2].flags & mavlink.ESTIMATOR_GPS_GLITCH and not es[2].flags & mavlink.ESTIMATOR_POS_HORIZ_ABS
        assert es[3].flags & mavlink.ESTIMATOR_POS_HORIZ_ABS and not es[3].flags & mavlink.ESTIMATOR_GPS_GLITCH
        bad = [m for m in odo if 2_000_000 <= m.time_usec < 3_000_000]
        assert bad and all(m.pose_covariance[0] >= 100.0 for m in bad)
        assert all(m.pose_covariance[0] == 0.0 for m in odo if m.time_usec >= 3_000_000)
        hp = [m for m in seen if m.get_type() == "HOME_POSITION"][-1]
        assert (hp.x, hp.y) == (7.0, -3.0)  # home moves with the local frame on a reset, as PX4's
    assert b.proc.returncode == 0, b.log_text()


# ---------------------------------------------------------------- streams and HEARTBEAT
ONBOARD_RATES_HZ = {"ODOMETRY": 30, "LOCAL_POSITION_NED": 30, "ATTITUDE": 100, "ATTITUDE_QUATERNION": 50,
                    "HIGHRES_IMU": 50, "GLOBAL_POSITION_INT": 50, "EXTENDED_SYS_STATE": 5, "ESTIMATOR_STATUS": 1,
                    "SYS_STATUS": 5, "GPS_GLOBAL_ORIGIN": 1}


def _stamp_s(m):
    if hasattr(m, "time_usec"):
        return m.time_usec * 1e-6
    return m.time_boot_ms * 1e-3 if hasattr(m, "time_boot_ms") else None


def test_stream_defaults_and_heartbeat_strictly_1hz(tmp_path):
    """Real time: PX4's onboard-link default rates (counted on the vehicle's own time stamps);
    HEARTBEAT every 1.0 s of vehicle time, none extra on mode or arming changes;
    SET_MESSAGE_INTERVAL for HEARTBEAT (and for a message without a stream) answered FAILED."""
    with BridgeProcess(tmp_path=tmp_path) as b, b.client() as c:
        c.wait_heartbeat()
        assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 100_000) == mavlink.MAV_RESULT_FAILED
        assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 100_000) == mavlink.MAV_RESULT_FAILED
        counts, first, last, acks = {}, {}, {}, []
        beats = []  # vehicle time of the newest stamped message before each HEARTBEAT
        t_now = None
        changes = [HOLD, "arm", POSCTL, "disarm", HOLD, LAND, POSCTL]  # on the ground: all accepted
        t_end = time.monotonic() + 4.5
        next_change = time.monotonic() + 0.35
        while time.monotonic() < t_end:
            if changes and time.monotonic() >= next_change:
                change = changes.pop(0)
                if isinstance(change, str):
                    c.send(c.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                     1.0 if change == "arm" else 0.0, 0, 0, 0, 0, 0, 0))
                else:
                    c.send(c.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1,
                                                     *px4.decode_custom_mode(change), 0, 0, 0, 0))
                next_change += 0.6
            m = c.recv(None, 0.5)
            if m is None:
                continue
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcComponent() == 1 and t_now is not None:
                beats.append(t_now)
            acks += [m.result] if t == "COMMAND_ACK" else []
            s = _stamp_s(m)
            if s is None:
                if t_now is None:
                    continue
                s = t_now  # EXTENDED_SYS_STATE has no time stamp: the newest one seen
            t_now = max(t_now or 0.0, s)
            if t in ONBOARD_RATES_HZ:
                counts[t] = counts.get(t, 0) + 1
                first.setdefault(t, s)
                last[t] = s
        assert not changes
        assert acks == [mavlink.MAV_RESULT_ACCEPTED] * 7
        for name, hz in ONBOARD_RATES_HZ.items():
            span = last[name] - first[name]
            assert span > 2.9, (name, span)
            assert (counts[name] - 1) / span == pytest.approx(hz, rel=0.06), (name, counts[name], span)
        gaps = np.diff(beats)
        assert len(gaps) >= 3 and np.all(np.abs(gaps - 1.0) < 0.025), gaps  # stamps resolve 10 ms (ATTITUDE)
    assert b.proc.returncode == 0, b.log_text()


def test_lockstep_heartbeat_is_1hz_of_sim_time_and_a_mode_change_shows_late(tmp_path):
    """Lockstep: HEARTBEAT at 1 Hz of simulated time; after DO_SET_MODE (answered at once) the new
    mode shows only with the next regular HEARTBEAT, up to 1 s of sim time later."""
    with BridgeProcess(*LOCKSTEP, tmp_path=tmp_path) as b, b.client() as c:
        c.recv("ODOMETRY", 5)
        times = []
        for _ in range(30):  # 3 s of sim time
            msgs = c.step(0.1)
            if any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 for m in msgs):
                times.append(msgs[-1].time_usec)
        assert times == [1_000_000, 2_000_000, 3_000_000]
        for _ in range(3):  # to t = 3.3 s
            c.step(0.1)
        msgs = []
        c.set_mode(HOLD)
        assert not any(m.get_type() == "HEARTBEAT" for m in c._since_ack)
        assert c.recv("HEARTBEAT", 0.3) is None  # nothing extra on the change
        hb, t_hb = _heartbeat_after_steps(c, lambda: c.command(31010, 0.1), 12, 0.1)
        assert hb.custom_mode == HOLD and t_hb == pytest.approx(4.0)
    assert b.proc.returncode == 0, b.log_text()


# ---------------------------------------------------------------- offboard handshake
def test_offboard_accepted_disarmed_arming_needs_the_signal_no_prestream_gate(tmp_path):
    """Disarmed: OFFBOARD accepted without any setpoint (HEARTBEAT shows it, no failsafe while
    disarmed); ARM then TEMPORARILY_REJECTED "no offboard signal". One setpoint (no 1 s pre-stream)
    is enough to arm. Armed and with the signal older than COM_OF_LOSS_T: OFFBOARD rejected."""
    with BridgeProcess(*LOCKSTEP, tmp_path=tmp_path) as b, b.client() as c:
        c.recv("ODOMETRY", 5)
        assert c.set_mode(OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
        hb, _ = _heartbeat_after_steps(c, lambda: c.command(31010, 0.1), 12, 0.1)
        assert hb.custom_mode == OFFBOARD and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        hb, _ = _heartbeat_after_steps(c, lambda: c.command(31010, 0.1), 12, 0.1)  # 2 s without a signal
        assert hb.custom_mode == OFFBOARD
        assert c.arm() == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        c.recv("STATUSTEXT", 0.3)
        assert any("no offboard signal" in t.lower() for t in c.texts), c.texts
        c.after_step(lambda: c.rates(0.0))  # one setpoint, 0.02 s old: the signal is there
        assert c.arm() == mavlink.MAV_RESULT_ACCEPTED
        assert c.set_mode(HOLD) == mavlink.MAV_RESULT_ACCEPTED
        for _ in range(12):  # 1.2 s > COM_OF_LOSS_T (1 s) without setpoints
            c.step(0.1)
        assert c.set_mode(OFFBOARD) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # armed: needs the signal
        c.after_step(lambda: c.rates(0.0))
        assert c.set_mode(OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    assert b.proc.returncode == 0, b.log_text()


@pytest.mark.parametrize("action", [0, 1, 2])
def test_offboard_loss_without_rc_ends_in_return(tmp_path, action):
    """COM_OBL_RC_ACT 0/1/2 (Position/Altitude/Stabilized need RC; the vehicle has none): offboard
    loss -> AUTO.RTL (custom_mode 84148224): climb to RTL_RETURN_ALT above home, fly home, land
    there, disarm after COM_DISARM_LAND."""
    with BridgeProcess(*LOCKSTEP, "--param", f"COM_OBL_RC_ACT={action}", "--param", "RTL_RETURN_ALT=4.0",
                       tmp_path=tmp_path) as b, b.client() as c:
        c.recv("ODOMETRY", 5)
        c.after_step(lambda: c.rates(0.3))
        assert c.set_mode(OFFBOARD) == 0 and c.arm() == 0
        for k in range(120):  # climb ~2.2 m and stop, while drifting north ~1.8 m (nose down, then level)
            thrust = 0.58 if k < 60 else 0.42
            pitch_rate = -0.5 if k < 10 else (0.5 if 60 <= k < 70 else 0.0)
            c.after_step(lambda: c.rates(thrust, (0.0, pitch_rate, 0.0)))
        lp = c.last["LOCAL_POSITION_NED"]
        assert lp.z < -1.5 and lp.x > 1.0 and abs(lp.vz) < 0.3, lp
        t_last = c.last["ODOMETRY"].time_usec * 1e-6
        track, mode_at = [], None
        for _ in range(150):  # 30 s of sim time without setpoints
            for m in c.step(0.2):
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    if mode_at is None and m.custom_mode != OFFBOARD:
                        mode_at = (m.custom_mode, c.last["ODOMETRY"].time_usec * 1e-6)
                    armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                elif m.get_type() == "LOCAL_POSITION_NED":
                    track.append((m.x, m.y, m.z))
            if mode_at is not None and not armed:
                break
        assert mode_at is not None and mode_at[0] == RTL == px4.RTL == 84148224
        assert mode_at[1] - t_last <= 1.0 + 1.0 + 0.2  # COM_OF_LOSS_T, then the next 1 Hz HEARTBEAT
        assert not armed
        tr = np.array(track)
        assert tr[:, 2].min() == pytest.approx(-4.0, abs=0.3)      # climbed to RTL_RETURN_ALT
        assert np.hypot(tr[-1, 0], tr[-1, 1]) < 0.3 and tr[-1, 2] == 0.0  # landed at home
        top = int(np.argmax(tr[:, 2] < -3.8))
        assert tr[top, 0] > 1.0  # climbed before flying home
        assert any("offboard lost, activating return" in t.lower() for t in c.texts), c.texts
    assert b.proc.returncode == 0, b.log_text()


# ---------------------------------------------------------------- MAV_FWDEXTSP, MAV_TYPE, MPC_THR_HOVER
def test_mav_fwdextsp_mav_type_and_mpc_thr_hover(tmp_path):
    """MPC_THR_HOVER = the truth's real hover thrust; MAV_FWDEXTSP 0: SET_ATTITUDE_TARGET dropped (no
    step, no signal); MAV_TYPE 0 (generic) in HEARTBEAT: rate setpoints count as the signal but
    their thrust is not applied (the vehicle stays on the ground at thrust 0.9)."""
    with BridgeProcess(*LOCKSTEP, tmp_path=tmp_path) as b, b.client() as c:
        c.recv("ODOMETRY", 5)
        hover = _param(c, "SIM_MASS") * _param(c, "SIM_GRAVITY") / (4 * _param(c, "SIM_ALPHA") * _param(c, "SIM_U_MAX"))
        assert _param(c, "MPC_THR_HOVER") == pytest.approx(hover, rel=1e-6)
        assert _param(c, "MAV_FWDEXTSP") == 1 and _param(c, "MAV_TYPE") == mavlink.MAV_TYPE_QUADROTOR
        _set_param(c, "MAV_FWDEXTSP", 0)
        _no_step(c, lambda: c.rates(0.6))
        assert c.set_mode(OFFBOARD) == 0
        assert c.arm() == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        _set_param(c, "MAV_FWDEXTSP", 1)
        _set_param(c, "MAV_TYPE", mavlink.MAV_TYPE_GENERIC)
        c.after_step(lambda: c.rates(0.9))
        assert c.arm() == mavlink.MAV_RESULT_ACCEPTED
        hb = None
        for _ in range(60):
            msgs = c.after_step(lambda: c.rates(0.9))
            hb = next((m for m in msgs if m.get_type() == "HEARTBEAT"), hb)
        assert hb is not None and hb.type == mavlink.MAV_TYPE_GENERIC
        assert hb.custom_mode == OFFBOARD and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        od = c.last["ODOMETRY"]
        assert od.z == 0.0 and od.vz == 0.0  # 1.2 s at "0.9" and still on the ground: thrust 0
        _set_param(c, "MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR)
        for _ in range(25):
            c.after_step(lambda: c.rates(0.9))
        assert c.last["ODOMETRY"].z < -0.1  # a multicopter type again: it climbs
    assert b.proc.returncode == 0, b.log_text()


def test_mav_fwdextsp_0_drops_actuator_controls_on_px4_1_13(tmp_path):
    """PX4 <= 1.13 guards SET_ACTUATOR_CONTROL_TARGET with MAV_FWDEXTSP as well: at 0 it is dropped
    (no step, not proof of life); at 1 it steps and counts as the offboard signal."""
    with BridgeProcess(*LOCKSTEP, "--px4-version", "1.13.3", tmp_path=tmp_path) as b, b.client() as c:
        c.recv("ODOMETRY", 5)
        _set_param(c, "MAV_FWDEXTSP", 0)
        _no_step(c, lambda: c.actuator([0.0, 0.0, 0.0, 0.5]))
        assert c.set_mode(OFFBOARD) == 0
        assert c.arm() == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        _set_param(c, "MAV_FWDEXTSP", 1)
        c.after_step(lambda: c.actuator([0.0, 0.0, 0.0, 0.5]))
        assert c.arm() == mavlink.MAV_RESULT_ACCEPTED
    assert b.proc.returncode == 0, b.log_text()
