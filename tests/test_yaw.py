"""Headings and relative missions (issue 13 item 4): flatness with psi != 0 satisfies the model,
the loader's frame and yaw keys (defaults, file:line errors), placement at the vehicle's start."""
import math
import textwrap

import numpy as np
import pytest

from offboard.config import ConfigError
from offboard.control.reference import Helix, TabulatedReference, flatness_reference, tabulate
from offboard.geofence import Geofence
from offboard.mission import MissionError, load_mission, mission_from_text, place_mission
from offboard.model.dynamics import Model
from offboard.model.params import NU, NX, P_DRAG, P_FORCE, P_TORQUE, P_TSCALE

from test_mission import MISSION_DIR, check_spans


class YawHelix(Helix):
    """The paper helix with a heading that turns and swings: psi = 1.2 + 0.8 sin(0.9 t) + 0.3 t."""

    def yaw(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return 1.2 + 0.8 * np.sin(0.9 * t) + 0.3 * t, 0.72 * np.cos(0.9 * t) + 0.3, -0.648 * np.sin(0.9 * t)


def integrate(params, traj, prm_model, t_end_s, h=1e-3, u_of=None):
    """RK4 of Eq. (1) from x_d(0) under u_d(t) (u at t, t + h/2, t + h: the input's own 4th order)."""
    m = Model(params, 0.1)
    m.prm[:] = prm_model
    n = int(round(t_end_s / h))
    T = h * np.arange(n + 1)
    X, U = u_of(np.concatenate([T, T[:-1] + 0.5 * h]))
    Uf, Uh = U[:n + 1], U[n + 1:]
    x = X[0].copy()
    for k in range(n):
        k1 = m.deriv(x, Uf[k])
        k2 = m.deriv(x + 0.5 * h * k1, Uh[k])
        k3 = m.deriv(x + 0.5 * h * k2, Uh[k])
        k4 = m.deriv(x + h * k3, Uf[k + 1])
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x, X[n]


def test_flatness_with_yaw_flies_the_model_open_loop(params):
    """u_d of the flatness reference with psi != 0, integrated through Eq. (1) from x_d(0), stays on
    x_d: after 5 s, 1e-9 in every state (the psi = 0 formulas are off by metres here)."""
    traj = YawHelix()
    x, xd = integrate(params, traj, params.as_array(), 5.0, u_of=lambda t: flatness_reference(traj, t, params))
    assert np.max(np.abs(x - xd)) < 1e-9, x - xd
    assert abs(xd[8] - traj.yaw([5.0])[0][0]) < 1e-15       # the heading is the trajectory's
    _, ud = flatness_reference(traj, np.linspace(0.0, 10.0, 101), params)
    assert np.all(ud > params.u_min) and np.all(ud < params.u_max)


def test_flatness_with_yaw_and_estimates_flies_the_disturbed_model(params):
    """The derivative table's per-solve window (the estimation path) with psi != 0 and disturbances:
    u_d integrated through the disturbed model stays on x_d (1e-6 after 3 s: table interpolation)."""
    traj = YawHelix()
    ref = tabulate(traj, params, "flatness", 4.0, dt_s=1e-4, tables="derivatives")
    assert ref.derivs.shape[1] == 18
    prm = params.as_array()
    prm[P_FORCE:P_FORCE + 3] = [0.3, -0.2, 0.4]
    prm[P_TORQUE:P_TORQUE + 3] = [0.01, -0.02, 0.003]
    prm[P_TSCALE] = 0.8
    prm[P_DRAG] = 0.3

    def window(t):
        X = np.zeros((len(t), NX))
        U = np.zeros((len(t), NU))
        for i, ti in enumerate(t):
            xw, uw = np.zeros((2, NX)), np.zeros((1, NU))
            ref.fill_estimated(float(ti), 0.0, xw, uw, prm)
            X[i], U[i] = xw[0], uw[0]
        return X, U
    x, xd = integrate(params, traj, prm, 3.0, h=2e-3, u_of=window)
    assert np.max(np.abs(x - xd)) < 1e-6, x - xd


def test_yaw_free_reference_keeps_heading_zero(params):
    xd, _ = flatness_reference(Helix(), np.linspace(0.0, 5.0, 11), params)
    assert np.all(xd[:, 8] == 0.0) and np.all(xd[:, 11] == 0.0)


def test_mpc_unwraps_a_measured_heading_next_to_the_reference(params):
    """A reference past +180 deg and a measured -175 deg (the same heading, wrapped): the MPC plans
    from +185 deg, not a 360 deg turn back (its first input has no large yaw moment)."""
    from offboard.control.mpc import ControllerConfig, MPC, reference_tables

    class Turned(Helix):
        def yaw(self, t):
            z = np.zeros(len(np.atleast_1d(t)))
            return z + math.radians(185.0), z.copy(), z.copy()
    ctrl = ControllerConfig.load()
    traj = Turned(radius_m=0.0, climb_m_s=0.0, center_x_m=0.0, start_z_m=2.0)
    ref = tabulate(traj, params, "flatness", 6.0, dt_s=0.005, tables=reference_tables(ctrl))
    assert ref.yaw_at(1.0) == pytest.approx(math.radians(185.0))
    mpc = MPC(params, ctrl, ref)
    x = ref.at(0.0)[0][0].copy()
    x[8] = math.radians(-175.0)
    r = mpc.step(x, 0.0)
    u = r.u
    yaw_moment = (-u[0] + u[1] - u[2] + u[3]) / params.u_max   # "+" layout: u_d of a held heading is 0
    assert abs(yaw_moment) < 1e-3, u


# ---------------------------------------------------------------------------------------------
# the loader: frame and yaw keys

BASE = """\
name: y
limits: {max_speed_m_s: 2.0, max_accel_m_s2: 2.0}
segments:
  - type: takeoff
    up_m: 2.0
"""  # segments[1] starts on line 6


def load(tmp_path, text):
    p = tmp_path / "m.yaml"
    p.write_text(text)
    return p


def test_defaults_frame_relative_and_heading_held(params):
    m = mission_from_text(BASE + "  - type: hover\n    duration_s: 2.0\n", "m.yaml", params)
    assert m.frame == "relative"
    psi, r, rd = m.trajectory().yaw(np.linspace(-1.0, m.duration_s + 1.0, 50))
    assert np.all(psi == 0.0) and np.all(r == 0.0) and np.all(rd == 0.0)
    assert m.limits.max_yaw_rate_deg_s == 60.0 and m.limits.max_yaw_accel_deg_s2 == 120.0


def test_yaw_deg_turns_the_short_way_and_holds(params):
    text = BASE + "  - type: hover\n    duration_s: 6.0\n    yaw_deg: 270.0\n  - type: hover\n    duration_s: 1.0\n"
    m = mission_from_text(text, "m.yaml", params)
    t = np.linspace(0.0, m.duration_s, 2001)
    psi, r, rd = m.trajectory().yaw(t)
    heading = -np.degrees(psi)
    assert heading[-1] == pytest.approx(-90.0, abs=1e-9)        # 270 = -90: turned left, 90 deg
    assert np.all(np.diff(heading) <= 1e-12)                     # monotone, one way
    assert np.max(np.abs(np.degrees(r))) <= 60.0 and np.max(np.abs(np.degrees(rd))) <= 120.0
    s = m.segments[1]
    assert np.all(np.abs(np.degrees(r[t > s.t_end_s])) == 0.0)  # held after the turn


def test_face_velocity_heads_along_the_circle(params):
    text = BASE + ("  - type: circle\n    radius_m: 1.5\n    speed_m_s: 1.0\n    direction: ccw\n    turns: 1\n"
                   "    face: velocity\n")
    m = mission_from_text(text, "m.yaml", params)
    s = m.segments[1]
    traj = m.trajectory()
    t = np.linspace(s.t_start_s + 4.0, s.t_end_s - 1.0, 400)   # after the entry blend (3.8 s for 90 deg), moving
    _, v = traj.derivs(t)[:2]
    psi = traj.yaw(t)[0]
    along = np.arctan2(v[:, 1], v[:, 0])
    err = (psi - along + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(err)) < 1e-9
    # entered from 0 (north, the circle starts heading east: ccw around a center ahead), ends after a whole turn
    assert traj.yaw([s.t_start_s])[0][0] == pytest.approx(0.0, abs=1e-12)
    end = -np.degrees(traj.yaw([s.t_end_s])[0][0])
    assert end == pytest.approx(90.0 - 360.0, abs=1e-6)


def test_face_velocity_on_one_waypoint_turns_to_the_line(params):
    """One waypoint is a straight line: the heading turns from the entry heading to the line's
    direction (here 135 deg: back and to the right) within the yaw limits, then holds it."""
    text = BASE + ("  - type: waypoints\n    points:\n      - {forward_m: -6.0, right_m: 6.0, up_m: 2.0}\n"
                   "    face: velocity\n")
    m = mission_from_text(text, "m.yaml", params)
    s = m.segments[1]
    traj = m.trajectory()
    t = np.linspace(s.t_start_s, s.t_end_s, 2001)
    psi, r, rd = traj.yaw(t)
    assert psi[0] == pytest.approx(0.0, abs=1e-12) and r[0] == 0.0
    assert -np.degrees(psi[-1]) == pytest.approx(135.0, abs=1e-9)
    _, v = traj.derivs(t)[:2]
    moving = np.hypot(v[:, 0], v[:, 1]) > 0.5
    turned = t > s.t_start_s + 5.8   # 135 deg takes 5.71 s within 60 deg/s and 120 deg/s^2 (x 0.97)
    along = np.arctan2(v[:, 1], v[:, 0])
    err = (psi - along + np.pi) % (2 * np.pi) - np.pi
    assert np.any(moving & turned) and np.max(np.abs(err[moving & turned])) < 1e-9
    assert np.max(np.abs(np.degrees(r))) <= 60.0 and np.max(np.abs(np.degrees(rd))) <= 120.0


def test_yaw_rate_ramps_in_and_out(params):
    text = BASE + "  - type: hover\n    duration_s: 8.0\n    yaw_rate_deg_s: 30.0\n"
    m = mission_from_text(text, "m.yaml", params)
    s = m.segments[1]
    t = np.linspace(s.t_start_s, s.t_end_s, 4001)
    psi, r, _ = m.trajectory().yaw(t)
    assert -np.degrees(r[len(t) // 2]) == pytest.approx(30.0, abs=1e-9)   # clockwise: heading grows
    assert r[0] == 0.0 and abs(r[-1]) < 1e-12
    ramp = max(0.5, math.radians(30.0) * 315 / 128 / (0.97 * math.radians(120.0)))
    assert -np.degrees(psi[-1] - psi[0]) == pytest.approx(30.0 * (8.0 - ramp), abs=1e-6)


YAW_BAD = {
    "two yaw keys": ("  - type: hover\n    duration_s: 5.0\n    yaw_deg: 10.0\n    yaw_rate_deg_s: 5.0\n", 9,
                     "segments[1].yaw_rate_deg_s", "at most one of"),
    "turn longer than segment": ("  - type: hover\n    duration_s: 1.0\n    yaw_deg: 170.0\n", 8,
                                 "segments[1].yaw_deg", "longer than the segment"),
    "face on a hover": ("  - type: hover\n    duration_s: 3.0\n    face: velocity\n", 8, "segments[1].face",
                        "needs a path with a direction"),
    "face on two waypoints": ("  - type: waypoints\n    points:\n      - {forward_m: 2.0, right_m: 0.0, up_m: 2.0}\n"
                              "      - {forward_m: 2.0, right_m: 2.0, up_m: 2.0}\n    face: velocity\n", 10,
                              "segments[1].face", "one waypoint per segment"),
    "face on a vertical waypoint": ("  - type: waypoints\n    points:\n      - {forward_m: 0.0, right_m: 0.0, up_m: 3.0}\n"
                                    "    face: velocity\n", 9, "segments[1].face", "no horizontal direction"),
    "face unknown": ("  - type: circle\n    radius_m: 1.0\n    rate_rad_s: 0.5\n    turns: 1\n    face: north\n", 10,
                     "segments[1].face", "must be one of"),
    "yaw rate above limit": ("  - type: hover\n    duration_s: 9.0\n    yaw_rate_deg_s: 90.0\n", 8,
                             "segments[1].yaw_rate_deg_s", "max_yaw_rate_deg_s"),
    "face too fast for the limit": ("  - type: circle\n    radius_m: 0.5\n    rate_rad_s: 1.5\n    turns: 1\n"
                                    "    face: velocity\n", 10, "segments[1].face", "infeasible yaw rate"),
    "local key in a relative file": ("  - type: waypoints\n    points:\n      - {north_m: 1.0, east_m: 0.0, up_m: 2.0}\n",
                                     8, "segments[1].points[0].north_m", "frame: local"),
}


@pytest.mark.parametrize("case", sorted(YAW_BAD))
def test_bad_yaw_and_frame_keys_name_file_line_and_field(tmp_path, params, case):
    body, line, key, words = YAW_BAD[case]
    path = load(tmp_path, BASE + body)
    with pytest.raises(ConfigError) as e:
        load_mission(path, params)
    msg = str(e.value)
    assert isinstance(e.value, MissionError) and msg.startswith(f"{path}:{line}: {key}: "), msg
    assert words in msg, msg


@pytest.mark.parametrize("text,line,key,words", [
    ("name: x\nframe: global\nsegments: [{type: hover, duration_s: 1}]\n", 2, "frame", "must be one of"),
    ("name: x\nstart: {forward_m: 0, right_m: 0, up_m: 0}\nsegments: [{type: hover, duration_s: 1}]\n", 2,
     "start", "not used with frame: relative"),
    ("name: x\nframe: local\ngeofence: {forward_max_m: 3.0}\nsegments: [{type: hover, duration_s: 1}]\n", 3,
     "geofence.forward_max_m", "frame: relative key"),
    ("name: x\ngeofence: {north_max_m: 3.0}\nsegments: [{type: hover, duration_s: 1}]\n", 2,
     "geofence.north_max_m", "frame: local key"),
])
def test_bad_frame_names_file_line_and_field(tmp_path, params, text, line, key, words):
    path = load(tmp_path, text)
    with pytest.raises(MissionError) as e:
        load_mission(path, params)
    assert str(e.value).startswith(f"{path}:{line}: {key}: ") and words in str(e.value), str(e.value)


# ---------------------------------------------------------------------------------------------
# placement

@pytest.mark.parametrize("name", sorted(p.stem for p in MISSION_DIR.glob("*.yaml")))
def test_placed_at_the_origin_heading_zero_is_the_mission_bit_for_bit(params, name):
    m = load_mission(MISSION_DIR / f"{name}.yaml", params)
    placed = place_mission(m, np.zeros(3), 0.0)
    t = np.linspace(-1.0, m.duration_s + 3.0, 3001)
    for a, b in zip(placed.trajectory.derivs(t) + placed.trajectory.yaw(t), m.trajectory().derivs(t) + m.trajectory().yaw(t)):
        np.testing.assert_array_equal(a, b)
    for t0, t1 in check_spans(m):  # the whole mission, or (the 1 h soak) its boundaries and samples inside
        ra = tabulate(placed.trajectory, params, "flatness", t1 - t0, dt_s=0.01, t0_s=t0)
        rb = tabulate(m.trajectory(), params, "flatness", t1 - t0, dt_s=0.01, t0_s=t0)
        np.testing.assert_array_equal(ra.xd, rb.xd)
        np.testing.assert_array_equal(ra.ud, rb.ud)
    np.testing.assert_array_equal(placed.start_ned_m, m.start_ned_m)
    box = placed.geofence
    for q in ([0.5, 0.2, -1.0], [40.0, 0.0, -1.0], [0.0, -30.0, -2.0], [0.0, 0.0, 0.5]):
        assert box.contains_ned(q) == m.geofence.contains_ned(q)


def test_relative_mission_placed_at_12_m_heading_60(params):
    """Forward 1 m, right 2 m, up 3 m of a vehicle at NED (7.2, 9.6, -0.5) heading 60 deg is at
    NED (7.2 + cos60 - 2 sin60, 9.6 + sin60 + 2 cos60, -3.5); headings grow by 60 deg; the fence turns."""
    text = ("name: p\ngeofence: {forward_min_m: -1.0, forward_max_m: 4.0, right_min_m: -1.0, right_max_m: 3.0}\n"
            "segments:\n  - type: takeoff\n    up_m: 3.0\n  - type: waypoints\n    points:\n"
            "      - {forward_m: 1.0, right_m: 2.0, up_m: 3.0}\n  - type: hover\n    duration_s: 4.0\n"
            "    yaw_deg: 30.0\n")
    m = mission_from_text(text, "p.yaml", params)
    h = math.radians(60.0)
    start = np.array([7.2, 9.6, -0.5])
    placed = place_mission(m, start, h)
    traj = placed.trajectory
    p_end_ned = np.array([1.0, -1.0, -1.0]) * traj.derivs([m.duration_s])[0][0]
    expect = start + np.array([math.cos(h) - 2 * math.sin(h), math.sin(h) + 2 * math.cos(h), -3.0])
    np.testing.assert_allclose(p_end_ned, expect, atol=1e-12)
    np.testing.assert_allclose(np.array([1.0, -1.0, -1.0]) * traj.derivs([0.0])[0][0], start, atol=1e-15)
    assert -math.degrees(traj.yaw([0.0])[0][0]) == pytest.approx(60.0, abs=1e-12)
    assert -math.degrees(traj.yaw([m.duration_s])[0][0]) == pytest.approx(90.0, abs=1e-9)
    # speeds are rotated, not changed; the fence is the same box in the start frame
    t = np.linspace(0.0, m.duration_s, 500)
    np.testing.assert_allclose(np.linalg.norm(traj.derivs(t)[1], axis=1),
                               np.linalg.norm(m.trajectory().derivs(t)[1], axis=1), atol=1e-12)
    f = placed.geofence
    fwd = np.array([math.cos(h), math.sin(h), 0.0])
    right = np.array([-math.sin(h), math.cos(h), 0.0])
    assert f.contains_ned(start + 3.9 * fwd + 2.9 * right + [0, 0, -1])
    assert not f.contains_ned(start + 4.1 * fwd + [0, 0, -1])
    assert not f.contains_ned(start - 1.1 * right + [0, 0, -1])
    assert not f.contains_ned(start + [0, 0, 0.1])       # below the start point: up_min_m = 0
    assert not f.contains_ned(start + [3.0, 0, -1])      # 3 m north is 1.5 m forward, 2.6 m LEFT
    both = Geofence(-50.0, 50.0, -50.0, 50.0, -1.0, 40.0).intersect(f)
    assert both.contains_ned(start + [0.5 * fwd[0], 0.5 * fwd[1], -1.0]) and not both.contains_ned([0.0, 0.0, -1.0])
    assert "heading 60.0 deg" in both.describe()


def test_local_mission_is_not_moved(params):
    m = load_mission(MISSION_DIR / "waypoints.yaml", params)
    placed = place_mission(m, np.array([12.0, 0.0, 0.0]), 1.0)
    assert placed.trajectory is m.trajectory() and placed.geofence is m.geofence
    np.testing.assert_array_equal(placed.start_ned_m, np.zeros(3))
