"""Issue 6, controller faults: solver NaN/failure injection (``testing.*``) and a stalled loop.

Every setpoint the daemon sent is decoded back from its own tlog (pymavlink's reader) and checked:
finite and inside the wire ranges; and no setpoint carries a state older than ``stale_state_s``
(the state's vehicle time, mapped to our wall clock by the least-delayed ODOMETRY).
"""
from __future__ import annotations

import math

import pytest

from faultproxy import MISSIONS, SAFE, ProxiedSim, events, fly_mission, hover_mission, read_tlog_frames
from inputcheck import check_inputs
from offboard.model.params import VehicleParams
from offboard.daemon import TestingConfig as InjectionConfig
from offboard.link import px4
from offboard.simproc import SimProcess

OURS = (1, 191)


def sent_setpoints(tlog):
    """[(t_wall, msg)] of the setpoints we sent, and [(t_wall, msg)] of every ODOMETRY received."""
    frames = read_tlog_frames(tlog)
    assert not [m for _, m in frames if m.get_type() == "BAD_DATA"], "tlog does not parse cleanly"
    sp = [(t, m) for t, m in frames if (m.get_srcSystem(), m.get_srcComponent()) == OURS
          and m.get_type() in ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET")]
    odo = [(t, m) for t, m in frames if m.get_type() == "ODOMETRY" and m.get_srcSystem() == 1]
    return sp, odo


def wire_problems(sp):
    bad = []
    for t, m in sp:
        if m.get_type() == "SET_ATTITUDE_TARGET":
            vals = list(m.q) + [m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust]
            ok = all(math.isfinite(v) for v in vals) and 0.0 <= m.thrust <= 1.0 and \
                all(abs(v) <= 50.0 for v in vals[4:7]) and m.type_mask == 128
        else:
            c = list(m.controls)
            ok = all(math.isfinite(v) for v in c) and all(abs(v) <= 1.0 for v in c[:3]) and 0.0 <= c[3] <= 1.0
        if not ok:
            bad.append((t, m))
    return bad


def state_ages(sp, odo):
    """Age (s) of the newest state received before each setpoint, on the vehicle's clock mapped to ours."""
    offset = min(t - m.time_usec * 1e-6 for t, m in odo)
    ages = []
    i, newest = 0, None
    for t, m in sp:
        while i < len(odo) and odo[i][0] <= t:
            tu = odo[i][1].time_usec
            newest = tu if newest is None else max(newest, tu)
            i += 1
        if newest is not None:
            ages.append(t - (newest * 1e-6 + offset))
    return ages


def solver_flight(tmp_path, kind, fraction, interface="attitude_rate", rate=50.0):
    inj = InjectionConfig(seed=7, **{f"solver_{kind}_fraction": fraction})
    with SimProcess(lockstep=True, step_s=1.0 / rate, params=SAFE,
                    px4_version="1.13.3" if interface == "actuator" else None) as sim:  # actuator: PX4 <= 1.13
        return fly_mission(sim, MISSIONS / "takeoff_hover_land.yaml", tmp_path, interface=interface,
                           rate_hz=rate, lockstep=True, testing=inj)


SLOW = pytest.mark.slow  # suite budget: by default each kind, both interfaces and the 100 % case once


@pytest.mark.parametrize("kind,fraction,interface", [
    pytest.param("nan", 0.01, "attitude_rate", marks=SLOW), ("nan", 0.10, "attitude_rate"),
    ("nan", 1.0, "attitude_rate"), ("fail", 0.01, "attitude_rate"), pytest.param("fail", 0.10, "actuator", marks=SLOW),
    ("fail", 1.0, "actuator"), pytest.param("nan", 0.10, "actuator", marks=SLOW),
])
def test_solver_trouble_never_reaches_the_wire(tmp_path, kind, fraction, interface):
    rate = 50.0
    s = solver_flight(tmp_path, kind, fraction, interface, rate)
    key = {"nan": "non_finite", "fail": "solver_failure"}[kind]
    fault = {"nan": "non_finite_command", "fail": "solver_failure"}[kind]
    n_inj = s["injected"][key]
    assert n_inj > 0
    # every injected fault was caught by the guard (plus any genuine solver failure)
    extra = s["solver_failures"] if kind == "fail" else 0
    assert s["guard_faults"].get(fault, 0) == n_inj + extra
    print("inputs:", check_inputs(s, VehicleParams.load(), max_step_change=0.2, passes=fraction < 1.0))
    sp, odo = sent_setpoints(s["tlog"])
    assert len(sp) == s["setpoints_sent"] > 0
    assert wire_problems(sp) == []
    if fraction < 1.0:
        assert s["result"] == "completed", s["result"]
        assert s["guard"]["hover"] == n_inj + extra  # one hover tick per faulty tick, never a fallback
        assert s["guard"]["fallback"] == 0
        assert s["rmse_pos_m"] < 0.1
    else:
        # 100 %: hover for hover_timeout_s (2 s at 50 Hz = 100 ticks, +1 for the boundary), then Land
        assert s["result"] == "aborted: guard fallback: controller faults for more than 2.0 s", s["result"]
        assert 2.0 * rate <= s["guard"]["hover"] <= 2.0 * rate + 2
        assert s["guard"]["pass"] == 0 and s["guard"]["fallback"] == 1
        assert events(s, "DO_SET_MODE AUTO.LAND: ACCEPTED") and events(s, "landed and disarmed")
    print(kind, fraction, interface, {k: s[k] for k in ("injected", "guard", "guard_faults", "result", "rmse_pos_m")})


def test_controller_stall_2s_vehicle_fails_over_no_stale_setpoint(tmp_path):
    """The loop blocks for 2 s in the air (``testing.stall_at_s``): the vehicle's COM_OF_LOSS_T
    failsafe lands it; nothing built on the stale state goes out afterwards; the daemon says why."""
    rate = 20.0
    mission = hover_mission(tmp_path, hover_s=6.0)
    with ProxiedSim(lockstep=False, params=SAFE) as sim:
        s = fly_mission(sim, mission, tmp_path, interface="attitude_rate", rate_hz=rate,
                        testing=InjectionConfig(stall_at_s=4.0, stall_s=2.0))
        px = sim.proxy
    stall = events(s, "testing: control loop stalled for 2.00 s")
    assert stall
    t_stall = stall[0]["t_s"]
    sp_times = px.setpoint_times()
    before = [t for t in sp_times if t <= t_stall + 0.01]
    after = [t for t in sp_times if t > t_stall + 0.01]
    t_last = max(before)
    # the failsafe acts COM_OF_LOSS_T (1 s) after the last setpoint (its STATUSTEXT goes out at once);
    # the new mode shows with the vehicle's next 1 Hz HEARTBEAT (PX4 sends none extra): <= 1 s later
    lost = [t for t, m in px.down("STATUSTEXT") if t > t_last and "offboard lost" in m.text]
    assert lost and lost[0] - t_last <= 1.0 + 0.2
    changes = [(t, m) for t, m in px.modes() if t > t_last and m != px4.OFFBOARD]
    assert changes and changes[0][1] == px4.LAND
    assert changes[0][0] - t_last <= 1.0 + 1.0 + 0.2
    assert after == [], f"{len(after)} setpoints after the stall"
    assert s["result"] == "aborted: vehicle left OFFBOARD (now AUTO.LAND); not fighting it", s["result"]
    assert events(s, "vehicle already in AUTO.LAND; leaving it there")
    sp, odo = sent_setpoints(s["tlog"])
    ages = state_ages(sp, odo)
    assert len(ages) == len(sp) > 50
    assert max(ages) <= 0.3 + 0.02, max(ages)
    print("stall: failover", changes[0][0] - t_last, "s after the last setpoint; max state age", max(ages))
