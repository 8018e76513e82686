"""Lockstep protocol of the real bridge process: one step per setpoint, commands answered without
advancing time, exact repeat from a seed (with noise and gusts on), idle behaviour, speed."""
from __future__ import annotations

import time

import pytest
import yaml

from sim_bridge.bench import LockstepPilot, fly
from sim_bridge.config import SimConfig
from test_sim_support import HOLD, OFFBOARD, BridgeProcess, mavlink


def _noisy_config(tmp_path, seed: int):
    d = yaml.safe_load(open(SimConfig.load().source))
    d["physics"]["seed"] = seed
    d["physics"]["motor_time_constant_s"] = 0.03
    d["physics"]["wind"].update(steady_ned_m_s=[1.0, 0.5, 0.0], gust_std_m_s=0.8, drag_coeff_n_s_m=0.2)
    d["physics"]["noise"].update(position_std_m=0.02, velocity_std_m_s=0.05, attitude_std_rad=0.005,
                                 rate_std_rad_s=0.01)
    f = tmp_path / f"sim_{seed}.yaml"
    f.write_text(yaml.safe_dump(d))
    return f


def _flight(tmp_path, seed: int, seconds: float = 8.0):
    cfg = _noisy_config(tmp_path, seed)
    b = BridgeProcess("--config", str(cfg), "--lockstep", tmp_path=tmp_path)
    pilot = LockstepPilot(b.target_port, b.listen_port, timeout_s=10.0)  # bound before the bridge starts
    with b:
        try:
            odo = pilot.wait_odometry()
            w0 = time.perf_counter()
            out = fly(pilot, seconds, "rates", odo=odo)
            wall = time.perf_counter() - w0
        finally:
            pilot.close()
    assert b.proc.returncode == 0, b.log_text()
    rows = [(m.time_usec, m.x, m.y, m.z, tuple(m.q), m.vx, m.vy, m.vz, m.rollspeed, m.pitchspeed, m.yawspeed)
            for m in out]
    return rows, wall


def test_lockstep_repeats_exactly_from_a_seed(tmp_path):
    a, wall = _flight(tmp_path, seed=5)
    b, _ = _flight(tmp_path, seed=5)
    c, _ = _flight(tmp_path, seed=6)
    assert len(a) == len(b) >= 399
    assert a == b
    assert a != c
    # one period per setpoint, boot time as clock
    assert all(r1[0] - r0[0] == 20_000 for r0, r1 in zip(a, a[1:]))
    # it flew to the 3 m setpoint despite wind, lag and noise
    assert a[-1][3] == pytest.approx(-3.0, abs=0.3)
    sim_s = (a[-1][0] - a[0][0]) / 1e6
    assert sim_s / wall > 10.0, f"lockstep only {sim_s / wall:.1f}x real time"


def test_lockstep_commands_do_not_advance_time_and_idle_policy(tmp_path):
    b = BridgeProcess("--lockstep", "--idle-after", "0.5", "--param", "COM_OBL_RC_ACT=5", tmp_path=tmp_path)
    p = LockstepPilot(b.target_port, b.listen_port, timeout_s=5.0)
    with b:
        try:
            odo = p.wait_odometry()
            assert odo.time_usec == 0
            # frozen before any setpoint: heartbeats (and step telemetry) re-sent at the same time
            time.sleep(1.3)
            assert p._pump("HEARTBEAT") is not None
            for _ in range(5):
                p.setpoint(odo, -3.0, "rates")
                odo = p.wait_odometry()
                assert p.inside == []   # a 0.02 s step is shorter than ODOMETRY's 30 Hz interval
            assert odo.time_usec == 100_000
            assert p.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == 0
            assert p.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert odo.time_usec == 100_000  # both answered without advancing time
            # as PX4, no HEARTBEAT on the change: the next one (1 Hz of sim time, t = 1 s) shows it
            p.heartbeat = None
            while p.heartbeat is None:
                p.setpoint(odo, -3.0, "rates")
                odo = p.wait_odometry()
            assert odo.time_usec == 1_000_000
            assert p.heartbeat.custom_mode == OFFBOARD
            assert p.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            # lockstep advance without a setpoint (not proof of life)
            # five lockstep periods of 0.02 s: ODOMETRY (30 Hz) falls due inside them and is built at the
            # first 4 ms physics step at or after its time, then the step's end (ODOMETRY last)
            # first 4 ms physics step at or after its time, in the step's datagram before its end
            assert p.command(31010, 0.1) == 0
            odo = p.wait_odometry()
            assert odo.time_usec == 1_100_000
            inside = [m.time_usec for m in p.inside]
            assert inside == [1_036_000, 1_068_000], inside   # 30 Hz: due at 1.0333, 1.0667 s
            assert p.command(31010, 0.013) == mavlink.MAV_RESULT_DENIED  # not whole physics steps
            # idle: after 0.5 s wall without input, time runs in real time -> offboard loss (the last
            # setpoint was at t = 0.98 s) -> Hold, shown by the HEARTBEAT at t = 2 s
            hb = None
            t_end = time.monotonic() + 5.0
            while time.monotonic() < t_end:
                hb = p._pump("HEARTBEAT")
                if hb.custom_mode != OFFBOARD:
                    break
            assert hb.custom_mode == HOLD
            odo = p.wait_odometry()
            assert odo.time_usec >= 2_000_000  # the ODOMETRY of the HEARTBEAT's step or later
        finally:
            p.close()
    assert b.proc.returncode == 0
