"""offboard/preflight.py gates and the guard's estimate verdicts as pure functions (issue 13 items 2-3):
each refusal names the parameter or message, the value seen and the fix."""
from __future__ import annotations

import math

import numpy as np
import pytest

from offboard import preflight as pf
from offboard.guard import Action, Guard, GuardConfig, estimate_problem
from offboard.link import px4
from offboard.link.connection import mavlink
from offboard.model.params import NX


def reader(values: dict):
    def read(name):
        if name not in values:
            raise RuntimeError(f"parameter {name} not answered")
        return values[name]
    return read


@pytest.mark.parametrize("version,interface,severity", [
    ((1, 15, 0), "actuator", "refuse"), ((1, 14, 0), "actuator", "refuse"), ((1, 13, 3), "actuator", "info"),
    ((1, 15, 0), "attitude_rate", "info"), ((1, 13, 3), "attitude_rate", "info")])
def test_interface_against_the_px4_version(version, interface, severity):
    sw = px4.encode_flight_sw_version(version)
    assert sw == (version[0] << 24) | (version[1] << 16) | (version[2] << 8) | 255
    (f,) = pf.check_interface_version(sw, interface)
    assert f.severity == severity
    assert "AUTOPILOT_VERSION" in f.text and px4.version_text(version) in f.text
    if severity == "refuse":
        assert "attitude_rate" in f.text and "PX4 <= 1.13" in f.text


def test_unknown_version_is_a_warning_for_the_actuator_interface_only():
    assert pf.check_interface_version(None, "actuator")[0].severity == "warn"
    assert pf.check_interface_version(None, "attitude_rate")[0].severity == "info"


@pytest.mark.parametrize("interface, message", [("attitude_rate", "SET_ATTITUDE_TARGET"),
                                                ("actuator", "SET_ACTUATOR_CONTROL_TARGET")])
def test_mav_fwdextsp(interface, message):
    """PX4 guards both setpoint handlers with MAV_FWDEXTSP (the actuator one up to v1.13)."""
    (f,) = pf.check_setpoint_forwarding(reader({"MAV_FWDEXTSP": 0}), interface)
    assert f.severity == "refuse" and "MAV_FWDEXTSP = 0" in f.text and "set MAV_FWDEXTSP = 1" in f.text
    assert f"drops every {message}" in f.text
    assert pf.check_setpoint_forwarding(reader({"MAV_FWDEXTSP": 1}), interface)[0].severity == "info"
    (w,) = pf.check_setpoint_forwarding(reader({}), interface)
    assert w.severity == "warn" and message in w.text


@pytest.mark.parametrize("mav_type,ok", [(mavlink.MAV_TYPE_QUADROTOR, True), (mavlink.MAV_TYPE_HEXAROTOR, True),
                                         (mavlink.MAV_TYPE_GENERIC, False), (mavlink.MAV_TYPE_FIXED_WING, False),
                                         (mavlink.MAV_TYPE_VTOL_TILTROTOR, False)])
def test_vehicle_type(mav_type, ok):
    (f,) = pf.check_vehicle_type(mav_type)
    assert f.severity == ("info" if ok else "refuse")
    assert f"HEARTBEAT.type = {mav_type}" in f.text and px4.mav_type_name(mav_type) in f.text
    if not ok:
        assert "set MAV_TYPE" in f.text


@pytest.mark.parametrize("act,unsafe,words", [(0, True, "AUTO.RTL"), (1, True, "AUTO.RTL"), (2, True, "AUTO.RTL"),
                                              (3, True, "Return"), (4, False, ""), (5, False, ""),
                                              (6, True, "motors"), (7, True, "motors")])
def test_offboard_loss_action(act, unsafe, words):
    fs = pf.check_offboard_loss(reader({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": act}))
    assert (fs.loss_t_s, fs.action) == (1.0, act)
    bad = [f for f in fs.findings if f.severity == "unsafe"]
    assert bool(bad) == unsafe
    if unsafe:
        assert f"COM_OBL_RC_ACT = {act}" in bad[0].text and words in bad[0].text
        assert "set COM_OBL_RC_ACT = 4 (Land) or 5 (Hold)" in bad[0].text


def test_offboard_loss_timeout_and_unread():
    fs = pf.check_offboard_loss(reader({"COM_OF_LOSS_T": 5.0, "COM_OBL_RC_ACT": 4}))
    assert [f.text for f in fs.findings if f.severity == "unsafe"] == [
        "COM_OF_LOSS_T = 5.00 s: a lost link goes unnoticed that long: set COM_OF_LOSS_T to 0.5-1.0 s (at most 2)"]
    fs = pf.check_offboard_loss(reader({}))
    assert fs.action is None and fs.findings[0].severity == "unsafe"


def test_hover_thrust_against_mpc_thr_hover(params):
    model = pf.model_hover_thrust(params)
    assert model == pytest.approx(params.mass_kg * params.gravity_m_s2
                                  / (4 * params.thrust_coeff_n * params.u_max), rel=1e-9)
    ok = pf.check_hover_thrust(reader({"MPC_THR_HOVER": model * 1.14}), params)
    assert ok.findings[0].severity == "info" and ok.px4_hover_01 == pytest.approx(model * 1.14)
    off = pf.check_hover_thrust(reader({"MPC_THR_HOVER": model * 1.16}), params)
    assert off.findings[0].severity == "warn" and "MPC_THR_HOVER" in off.findings[0].text
    assert "16 % apart" in off.findings[0].text
    unread = pf.check_hover_thrust(reader({}), params)
    assert unread.px4_hover_01 is None and unread.findings[0].severity == "warn"


# ---------------------------------------------------------------- in flight: the estimate
GOOD = (mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
        | mavlink.ESTIMATOR_POS_HORIZ_REL | mavlink.ESTIMATOR_POS_HORIZ_ABS | mavlink.ESTIMATOR_POS_VERT_ABS)


def test_estimate_problem_flags_and_variances():
    cfg = GuardConfig()
    assert estimate_problem(GOOD, 0.01, 0.01, cfg) is None
    assert estimate_problem(None, math.nan, math.nan, cfg) is None  # unknown is not judged
    kind, why = estimate_problem(GOOD & ~mavlink.ESTIMATOR_POS_HORIZ_REL, 0.0, 0.0, cfg)
    assert kind == "estimate" and "missing POS_HORIZ_REL" in why
    kind, why = estimate_problem(GOOD | mavlink.ESTIMATOR_GPS_GLITCH, 0.0, 0.0, cfg)
    assert kind == "estimate" and "GPS_GLITCH" in why
    assert estimate_problem(GOOD & ~mavlink.ESTIMATOR_ATTITUDE, 0.0, 0.0, cfg)[0] == "attitude"
    kind, why = estimate_problem(GOOD, 100.0, 0.0, cfg)
    assert kind == "estimate" and "position variance 100" in why
    assert estimate_problem(None, 0.0, 25.0, cfg)[0] == "estimate"


def test_guard_on_a_bad_estimate_and_a_reset(params):
    x = np.zeros(NX)
    x[2] = 2.0
    u = np.full(4, params.u_hover)
    g = Guard(GuardConfig(hover_timeout_s=1.0), params)
    bad = ("estimate", "ODOMETRY position variance 100 m^2 > 1")
    assert g.decide(0.0, 0.01, x, u, False, estimate=bad) is Action.HOVER
    assert g.decide(0.1, 0.01, x, u, False, estimate=("attitude", "no ATTITUDE")) is Action.SILENT
    assert g.decide(0.2, 0.01, x, u, False) is Action.PASS
    assert g.decide(0.3, 0.01, x, None, False, reset="reset_counter 0 -> 1") is Action.HOVER
    assert g.decide(0.4, 0.01, x, u, False) is Action.PASS
    for t in np.arange(1.0, 2.15, 0.1):
        a = g.decide(t, 0.01, x, u, False, estimate=bad)
    assert a is Action.FALLBACK and g.fallback_reason.startswith("estimate invalid (ODOMETRY position variance")
    assert g.faults["estimate_invalid"] >= 10 and g.faults["estimator_reset"] == 1
    assert g.faults["attitude_invalid"] == 1
    g = Guard(GuardConfig(bad_estimate="fallback", estimator_reset="fallback"), params)
    assert g.decide(0.0, 0.01, x, u, False, reset="reset_counter 3 -> 4") is Action.FALLBACK
    assert "EKF reset: reset_counter 3 -> 4" in g.fallback_reason
    g = Guard(GuardConfig(bad_estimate="fallback"), params)
    assert g.decide(0.0, 0.01, x, u, False, estimate=bad) is Action.FALLBACK
    assert "guard.bad_estimate: fallback" in g.fallback_reason
