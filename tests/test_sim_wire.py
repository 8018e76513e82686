"""Wire conformance of the real `sim-bridge` process over UDP on 127.0.0.1 (pymavlink client)."""
from __future__ import annotations

import math
import struct
import time

import pytest

from test_sim_support import HOLD, HOVER_THRUST_01, LAND, OFFBOARD, POSCTL, RTL, BridgeProcess, mavlink


def test_identity_streams_commands_params(tmp_path):
    with BridgeProcess(tmp_path=tmp_path) as b, b.client() as c:
        hb = c.wait_heartbeat()
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == POSCTL and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        # every stream arrives; times are boot time and monotonic
        want = {"SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                "ODOMETRY", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "HOME_POSITION", "BATTERY_STATUS", "ALTITUDE",
                "HIGHRES_IMU", "ESTIMATOR_STATUS"}
        seen, deadline = {}, time.monotonic() + 5
        while want - set(seen) and time.monotonic() < deadline:
            m = c.recv(timeout_s=1)
            if m is not None:
                seen.setdefault(m.get_type(), m)
        assert not want - set(seen), f"missing streams {want - set(seen)}"
        ss = seen["SYS_STATUS"]
        assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
        assert seen["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        od = seen["ODOMETRY"]
        # PX4 v1.14+: velocity in LOCAL_NED too (tests/test_sim_px4.py checks the rest)
        assert (od.frame_id, od.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED)
        assert od.q[0] == pytest.approx(1.0) and od.z == 0.0
        hp = seen["HOME_POSITION"]
        gp = seen["GLOBAL_POSITION_INT"]
        assert (gp.lat, gp.lon, gp.relative_alt) == (hp.latitude, hp.longitude, 0)
        assert 0 <= seen["LOCAL_POSITION_NED"].time_boot_ms < 10_000

        # rates: ATTITUDE stream at 100 Hz by default; SET_MESSAGE_INTERVAL to 5 Hz is honoured
        assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 200_000) == mavlink.MAV_RESULT_ACCEPTED
        c.recv("ATTITUDE", 1)
        t0 = time.monotonic()
        n = sum(c.recv("ATTITUDE", 0.5) is not None for _ in range(10) if time.monotonic() - t0 < 2.0)
        rate = n / (time.monotonic() - t0)
        assert 3.5 < rate < 6.5, rate

        # REQUEST_MESSAGE -> ACK then the message
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == mavlink.MAV_RESULT_ACCEPTED
        av = c.recv("AUTOPILOT_VERSION", 2)
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        assert c.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert c.recv("AUTOPILOT_VERSION", 2) is not None
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242) == mavlink.MAV_RESULT_ACCEPTED
        assert c.recv("HOME_POSITION", 2) is not None
        # unknown commands -> UNSUPPORTED; wrong target -> no answer at all
        assert c.command(4242, *[math.nan] * 7) == mavlink.MAV_RESULT_UNSUPPORTED
        assert c.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == mavlink.MAV_RESULT_UNSUPPORTED
        with pytest.raises(AssertionError, match="no COMMAND_ACK"):
            c.command(4242, timeout_s=0.5, target=(7, 1))

        # PARAM protocol: by name, by index, list, set (float and PX4 bytewise int32)
        c.send(c.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
        pv = c.recv("PARAM_VALUE", 2, cond=lambda p: p.param_id == "COM_OF_LOSS_T")
        assert pv.param_value == pytest.approx(1.0) and pv.param_type == mavlink.MAV_PARAM_TYPE_REAL32
        c.send(c.mav.param_request_read_encode(1, 1, b"", pv.param_index))
        assert c.recv("PARAM_VALUE", 2).param_id == "COM_OF_LOSS_T"
        c.send(c.mav.param_request_list_encode(1, 1))
        names = set()
        while (p := c.recv("PARAM_VALUE", 1)) is not None:
            names.add(p.param_id)
            if len(names) == p.param_count:
                break
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MIS_TAKEOFF_ALT", "SIM_MASS", "SIM_U_MAX"} <= names
        c.send(c.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 4.0, mavlink.MAV_PARAM_TYPE_REAL32))
        assert c.recv("PARAM_VALUE", 2, cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT").param_value == 4.0
        as_float = struct.unpack("<f", struct.pack("<i", 4))[0]
        c.send(c.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", as_float, mavlink.MAV_PARAM_TYPE_INT32))
        p = c.recv("PARAM_VALUE", 2, cond=lambda p: p.param_id == "COM_OBL_RC_ACT")
        assert p.param_type == mavlink.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", p.param_value))[0] == 4
        # SET_MESSAGE_INTERVAL for HEARTBEAT: FAILED, as PX4
        assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 100_000) == mavlink.MAV_RESULT_FAILED
        # invalid values are refused and the old value is echoed
        c.send(c.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", math.nan, mavlink.MAV_PARAM_TYPE_REAL32))
        assert c.recv("PARAM_VALUE", 2, cond=lambda p: p.param_id == "COM_OF_LOSS_T").param_value == 1.0
    assert b.proc.returncode == 0, b.log_text()


def test_takeoff_hold_land_disarm(tmp_path):
    with BridgeProcess("--param", "MIS_TAKEOFF_ALT=2.0", tmp_path=tmp_path) as b, b.client() as c:
        c.wait_heartbeat()
        assert c.arm() == mavlink.MAV_RESULT_ACCEPTED
        c.wait_heartbeat(cond=lambda h: h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == mavlink.MAV_RESULT_ACCEPTED
        assert c.wait_heartbeat(timeout_s=10, cond=lambda h: h.custom_mode == HOLD) is not None
        lp = c.recv("LOCAL_POSITION_NED", 2)
        assert lp.z == pytest.approx(-2.0, abs=0.2)
        # refused: disarm in the air
        assert c.arm(False) == mavlink.MAV_RESULT_DENIED
        assert c.recv("EXTENDED_SYS_STATE", 2).landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
        # hold keeps position for 2 s
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            lp = c.recv("LOCAL_POSITION_NED", 1)
            assert abs(lp.z + 2.0) < 0.2 and math.hypot(lp.x, lp.y) < 0.05
        assert c.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
        # 2 m at 0.7 m/s + COM_DISARM_LAND 2 s
        hb = c.wait_heartbeat(timeout_s=10, cond=lambda h: not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.custom_mode == LAND
        lp = c.recv("LOCAL_POSITION_NED", 2)
        assert lp.z == 0.0 and (lp.vx, lp.vy, lp.vz) == (0.0, 0.0, 0.0)
        assert c.recv("EXTENDED_SYS_STATE", 2).landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        c.recv("STATUSTEXT", 0.2)
        assert any("Disarmed after landing" in t for t in c.texts), c.texts
    assert b.proc.returncode == 0


def _fly_offboard(c, thrust=0.6, seconds=1.0):
    """Stream rate setpoints, switch to OFFBOARD, arm, climb for `seconds` (real time)."""
    for _ in range(10):
        c.rates(thrust)
        time.sleep(0.02)
    assert c.set_mode(OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    assert c.arm() == mavlink.MAV_RESULT_ACCEPTED
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        c.rates(thrust)
        time.sleep(0.02)


def test_offboard_gate_rejects_without_setpoints(tmp_path):
    """PX4 v1.14+: OFFBOARD is accepted while disarmed whatever the stream (tests/test_sim_px4.py);
    the offboard signal gates arming in OFFBOARD, and OFFBOARD itself once armed."""
    with BridgeProcess(tmp_path=tmp_path) as b, b.client() as c:
        c.wait_heartbeat()
        assert c.set_mode(OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
        assert c.arm() == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        c.recv("STATUSTEXT", 0.5)
        assert any("no offboard signal" in t.lower() for t in c.texts), c.texts
        # setpoints to another system do not open the gate, nor do non-finite ones
        for _ in range(5):
            c.rates(0.6, target=(9, 1))
            c.rates(math.nan)
            c.rates(0.6, rates_frd=(math.inf, 0.0, 0.0))
            time.sleep(0.02)
        assert c.arm() == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        hb = c.wait_heartbeat()
        assert hb.custom_mode == OFFBOARD and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # with the stream flowing arming is accepted
        c.rates(0.3)
        assert c.arm() == mavlink.MAV_RESULT_ACCEPTED
        assert c.wait_heartbeat(cond=lambda h: h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is not None


@pytest.mark.exclusive  # real time, asserts the failsafe's timing to 0.05-0.2 s: alone on the machine
@pytest.mark.parametrize("action,expect", [(3, "return"), (4, "land"), (5, "hold"), (7, "disarm"),
                                           (6, "terminate")])
def test_offboard_loss_action(tmp_path, action, expect):
    """Real time. (0/1/2 without RC end in Return: tests/test_sim_px4.py, in lockstep.)"""
    loss_t = 0.5
    with BridgeProcess("--param", f"COM_OBL_RC_ACT={action}", "--param", f"COM_OF_LOSS_T={loss_t}",
                       tmp_path=tmp_path) as b, b.client() as c:
        c.wait_heartbeat()
        _fly_offboard(c, thrust=0.56, seconds=1.0)
        t_last = time.monotonic()
        c.rates(HOVER_THRUST_01)  # last setpoint: about hover
        # the failsafe acts after COM_OF_LOSS_T (its STATUSTEXT goes out at once) ...
        assert c.recv("STATUSTEXT", loss_t + 1.0, cond=lambda m: "offboard lost" in m.text.lower()) is not None
        dt = time.monotonic() - t_last
        assert loss_t - 0.05 < dt < loss_t + 0.2, dt
        # ... and the new mode shows with the next 1 Hz HEARTBEAT (PX4 sends none extra on a change)
        hb = c.wait_heartbeat(timeout_s=1.5, cond=lambda h: h.custom_mode != OFFBOARD
                              or not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert time.monotonic() - t_last < loss_t + 1.0 + 0.2
        armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if expect == "return":
            assert hb.custom_mode == RTL and armed
        elif expect == "land":
            assert hb.custom_mode == LAND and armed
        elif expect == "hold":
            assert hb.custom_mode == HOLD and armed
            z0 = c.recv("LOCAL_POSITION_NED", 1).z
            time.sleep(1.0)
            assert c.recv("LOCAL_POSITION_NED", 1).z == pytest.approx(z0, abs=0.5)
        else:
            assert not armed
            if expect == "terminate":
                assert hb.system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION
                assert c.arm() == mavlink.MAV_RESULT_DENIED
        c.recv("STATUSTEXT", 0.3)
        assert any("offboard lost" in t.lower() for t in c.texts), c.texts


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_exits_cleanly_on_signal(tmp_path, sig):
    import signal
    with BridgeProcess(tmp_path=tmp_path) as b, b.client() as c:
        c.wait_heartbeat()
        b.proc.send_signal(getattr(signal, sig))
        assert b.proc.wait(10) == 0
        assert "stopping" in b.log_text()


def test_config_error_exits_2_naming_the_key(tmp_path):
    import subprocess
    import sys
    f = tmp_path / "sim.yaml"
    f.write_text("physics:\n  rate_hz: 100\n")
    r = subprocess.run([sys.executable, "-m", "sim_bridge", "--config", str(f)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and str(f) in r.stderr and "physics.rate_hz" in r.stderr, r.stderr
