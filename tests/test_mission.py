"""Missions: shipped files load, references are continuous and consistent, limits hold, and bad
files fail at load with ``file:line: key: message``."""
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from offboard.config import ConfigError, default_config_dir
from offboard.control.reference import Helix, tabulate
from offboard.mission import Geofence, MissionError, load_mission, mission_from_text

MISSION_DIR = default_config_dir() / "missions"
SHIPPED = sorted(MISSION_DIR.glob("*.yaml"))
EXPECTED = {"helix", "takeoff_hover_land", "circle", "lemniscate", "waypoints"}


@pytest.fixture(scope="module")
def missions(params):
    return {p.stem: load_mission(p, params) for p in SHIPPED}


def sample(traj, t):
    return traj.derivs(np.asarray(t, dtype=float))


def test_expected_examples_are_shipped():
    assert EXPECTED <= {p.stem for p in SHIPPED}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_mission_loads_with_contiguous_segments(path, missions):
    m = missions[path.stem]
    assert m.duration_s > 0.0 and m.segments[0].t_start_s == 0.0
    for a, b in zip(m.segments, m.segments[1:]):
        assert a.t_end_s == pytest.approx(b.t_start_s, abs=1e-12)
        np.testing.assert_allclose(a.end_ned_m, b.start_ned_m, atol=1e-9)
    assert m.segments[-1].t_end_s == pytest.approx(m.duration_s)
    for k, s in enumerate(m.segments):  # segment_at finds each segment at its middle
        assert m.segment_at(0.5 * (s.t_start_s + s.t_end_s)) == (k, s.name)
    assert m.segment_at(m.duration_s + 5.0)[0] == len(m.segments) - 1


def assert_continuous(traj, t0, t1, dt=1e-3, orders=4):
    """Consecutive samples of p, v, a, j differ by at most dt * max|next derivative| (+ rounding):
    a jump anywhere in (t0, t1) exceeds that bound."""
    t = np.arange(t0, t1, dt)
    D = sample(traj, t)
    for n in range(orders):
        step = np.linalg.norm(np.diff(D[n], axis=0), axis=1)
        bound = dt * np.max(np.linalg.norm(D[n + 1], axis=1)) * 1.02 + 1e-9
        k = int(np.argmax(step))
        assert step[k] <= bound, f"derivative {n} jumps by {step[k]:.3g} near t = {t[k]:.3f} s (bound {bound:.3g})"


def check_spans(m, whole_up_to_s: float = 700.0, width_s: float = 40.0, interior: int = 4):
    """[t0, t1] spans a test samples densely: the whole mission up to ``whole_up_to_s``, else (the
    1 h soak: suite budget) the start, the end and every segment boundary +- width/2, and
    ``interior`` spans spread inside each segment longer than that."""
    if m.duration_s <= whole_up_to_s:
        return [(0.0, m.duration_s)]
    spans = [(0.0, width_s), (m.duration_s - width_s, m.duration_s)]
    for s in m.segments:
        spans.append((s.t_start_s - width_s / 2, s.t_start_s + width_s / 2))
        if s.duration_s > 3 * width_s:
            for c in np.linspace(s.t_start_s, s.t_end_s, interior + 2)[1:-1]:
                spans.append((c - width_s / 2, c + width_s / 2))
    return [(max(a, 0.0), min(b, m.duration_s)) for a, b in spans]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_reference_is_continuous_in_p_v_a_j(path, missions):
    m = missions[path.stem]
    traj = m.trajectory()
    smooth_from = 0.0 if m.segments[0].smooth_entry else 1e-3
    for a, b in check_spans(m):
        lo = smooth_from - (0.5 if m.segments[0].smooth_entry else 0.0) if a == 0.0 else a
        assert_continuous(traj, lo, b + 0.5 if b == m.duration_s else b)
    # the boundaries themselves, sampled tightly on both sides
    for s in m.segments[1:]:
        if not s.smooth_entry:
            continue
        assert_continuous(traj, s.t_start_s - 0.01, s.t_start_s + 0.01, dt=1e-5)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_derivatives_are_consistent(path, missions, rng):
    """Central differences of p, v, a, j match v, a, j, s at random times away from boundaries."""
    m = missions[path.stem]
    traj = m.trajectory()
    bounds = np.array([s.t_start_s for s in m.segments] + [m.duration_s])
    t = rng.uniform(0.0, m.duration_s, 400)
    t = t[np.min(np.abs(t[:, None] - bounds[None, :]), axis=1) > 1e-3][:200]
    h = 1e-4
    Dp, Dm = sample(traj, t + h), sample(traj, t - h)
    D = sample(traj, t)
    scale = [np.max(np.abs(d)) for d in sample(traj, np.linspace(0, m.duration_s, 20001))]
    for n in range(4):
        fd = (Dp[n] - Dm[n]) / (2 * h)
        # truncation h^2/6 |f'''| (bounded via the sampled magnitudes) and rounding eps |f| / h
        tol = 1e-5 * (1.0 + scale[n + 1]) + 1e-12 * (1.0 + scale[n]) / h
        np.testing.assert_allclose(fd, D[n + 1], atol=tol, rtol=0, err_msg=f"d/dt of derivative {n}")


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_limits_geofence_and_flatness_inputs(path, missions, params):
    m = missions[path.stem]
    traj = m.trajectory()
    t = np.linspace(0.0, m.duration_s, 40001)
    p, v, a, _, _ = sample(traj, t)
    lim = m.limits
    assert np.max(np.linalg.norm(v, axis=1)) <= lim.max_speed_m_s * (1 + 1e-6)
    assert np.max(np.linalg.norm(a, axis=1)) <= lim.max_accel_m_s2 * (1 + 1e-6)
    assert np.max(v[:, 2]) <= lim.max_climb_m_s * (1 + 1e-6)
    assert -np.min(v[:, 2]) <= lim.max_descent_m_s * (1 + 1e-6)
    position_ned = p * np.array([1.0, -1.0, -1.0])
    assert m.geofence.first_outside(position_ned) is None
    for t0, t1 in check_spans(m):  # the whole mission (the 1 h soak: spans of it)
        ref = tabulate(traj, params, "flatness", t1 - t0 + 4.1, dt_s=0.005, t0_s=t0)
        assert np.all(np.isfinite(ref.xd)) and np.all(np.isfinite(ref.ud))
        assert ref.ud.min() >= params.u_min and ref.ud.max() <= params.u_max
    if m.ends_at_rest:  # lands / hovers at rest: held after the end
        p_end, v_end = sample(traj, [m.duration_s, m.duration_s + 3.0])[:2]
        np.testing.assert_array_equal(p_end[0], p_end[1])
        assert np.all(v_end == 0.0)


def test_helix_demo_is_the_papers_scenario(missions):
    """helix.yaml reproduces Eq. (26) bit for bit, including the lookahead past 20 s."""
    m = missions["helix"]
    assert m.duration_s == 20.0 and not m.ends_at_rest
    assert [s.type for s in m.segments] == ["helix"] and not m.segments[0].smooth_entry
    np.testing.assert_array_equal(m.start_ned_m, np.zeros(3))
    t = np.linspace(0.0, 24.1, 4821)
    for mine, paper in zip(sample(m.trajectory(), t), Helix().derivs(t)):
        np.testing.assert_array_equal(mine, paper)
    p0 = sample(m.trajectory(), [0.0])[0][0]
    np.testing.assert_allclose(p0, [1.0, 1.0, 0.0])  # x = 1 + sin 0, y = cos 0 (west), z = 0


def test_waypoints_are_passed_in_order(missions):
    m = missions["waypoints"]
    import yaml
    seg = yaml.safe_load((MISSION_DIR / "waypoints.yaml").read_text())["segments"][1]
    assert seg["type"] == "waypoints"
    pts_paper = np.array([[q["north_m"], -q["east_m"], q["up_m"]] for q in seg["points"]])
    s = next(s for s in m.segments if s.type == "waypoints")
    dt = 1e-3
    t = np.arange(s.t_start_s, s.t_end_s + dt, dt)
    p, v = sample(m.trajectory(), t)[:2]
    tol = dt * np.max(np.linalg.norm(v, axis=1)) + 1e-9
    last = -1
    for q in pts_paper:
        d = np.linalg.norm(p - q, axis=1)
        k = int(np.argmin(np.where(np.arange(len(t)) > last, d, np.inf)))
        assert d[k] <= tol, f"waypoint {q} missed by {d[k]:.4f} m"
        last = k
    assert np.max(np.linalg.norm(v, axis=1)) <= seg["max_speed_m_s"] * (1 + 1e-6)


# ---------------------------------------------------------------------------------------------
# bad files: file, line and field in every error

HEADER = """\
name: bad
limits: {max_speed_m_s: 2.0, max_accel_m_s2: 3.0}
geofence: {forward_min_m: -5.0, forward_max_m: 5.0, right_min_m: -5.0, right_max_m: 5.0, up_max_m: 10.0}
segments:
  - type: takeoff
    up_m: 2.0
"""  # segments[1] starts on line 7


BAD = {
    "unknown segment type": ("  - type: spiral\n    duration_s: 3.0\n", 7, "segments[1].type", "must be one of"),
    "missing parameter": ("  - type: hover\n", 7, "segments[1].duration_s", "missing"),
    "misspelt key": ("  - type: hover\n    duration_s: 1.0\n    duraton_s: 2.0\n", 9, "segments[1].duraton_s",
                     "unknown key"),
    "unknown key": ("  - type: circle\n    radius_m: 1.0\n    rate_rad_s: 0.5\n    turns: 1\n    colour: red\n",
                    11, "segments[1].colour", "unknown key"),
    "wrong type": ("  - type: circle\n    radius_m: two\n    rate_rad_s: 0.5\n    turns: 1\n", 8,
                   "segments[1].radius_m", "must be a number"),
    "waypoint outside geofence": ("  - type: waypoints\n    points:\n      - {forward_m: 1.0, right_m: 0.0, up_m: 2.0}\n"
                                  "      - {forward_m: 9.0, right_m: 0.0, up_m: 2.0}\n", 10,
                                  "segments[1].points[1].forward_m", "outside the geofence"),
    "infeasible speed": ("  - type: circle\n    radius_m: 2.0\n    speed_m_s: 3.0\n    turns: 2\n", 9,
                         "segments[1].speed_m_s", "infeasible speed"),
    "infeasible acceleration": ("  - type: circle\n    radius_m: 0.5\n    rate_rad_s: 3.0\n    turns: 3\n", 9,
                                "segments[1].rate_rad_s", "infeasible acceleration"),
    "circle leaves geofence": ("  - type: circle\n    radius_m: 3.0\n    rate_rad_s: 0.3\n    turns: 1\n"
                               "    center_bearing_deg: 0.0\n    direction: ccw\n    ramp_s: 2.0\n  - type: hover\n"
                               "    duration_s: 1.0\n", 8, "segments[1].radius_m", "leaves the geofence"),
    "takeoff below": ("  - type: takeoff\n    up_m: 1.0\n", 8, "segments[1].up_m", "must be above"),
    "both rate and speed": ("  - type: circle\n    radius_m: 1.0\n    rate_rad_s: 0.5\n    speed_m_s: 0.5\n"
                            "    turns: 1\n", 9, "segments[1].rate_rad_s", "exactly one"),
    "duplicate key": ("  - type: hover\n    duration_s: 1.0\n    duration_s: 2.0\n", 9, "(file)", "duplicate key"),
    "ramp with paper start": ("  - type: helix\n    start: paper\n    radius_m: 1.0\n    rate_rad_s: 1.0\n"
                              "    climb_m_s: 0.5\n    duration_s: 5.0\n    ramp_s: 1.0\n", 13, "segments[1].ramp_s",
                              "not used with start: paper"),
}


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad_mission.yaml"
    p.write_text(text)
    return p


def expect_error(path: Path, line: int, key: str, words: str, params, **kw):
    with pytest.raises(ConfigError) as e:
        load_mission(path, params, **kw)
    msg = str(e.value)
    assert isinstance(e.value, MissionError)
    assert msg.startswith(f"{path}:{line}: {key}: "), msg
    assert words in msg, msg
    assert e.value.line == line and e.value.key == key
    return e.value


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_segment_names_file_line_and_field(tmp_path, params, case):
    body, line, key, words = BAD[case]
    path = write(tmp_path, HEADER + body)
    assert path.read_text().splitlines()[6].startswith("  - type:")  # the header is 6 lines long
    expect_error(path, line, key, words, params)


@pytest.mark.parametrize("text,line,key,words", [
    ("name: x\nsegmnts: []\n", 1, "segments", "misspelt?"),
    ("name: x\nsegments: []\ncolor: 1\n", 3, "color", "unknown key"),
    ("name: x\nlimits: {max_speed_m_s: fast}\nsegments: [{type: hover, duration_s: 1}]\n", 2,
     "limits.max_speed_m_s", "must be a number"),
    ("name: x\nlimits:\n  max_accel_m_s2: 12.0\nsegments: [{type: hover, duration_s: 1}]\n", 3,
     "limits.max_accel_m_s2", "u_max"),
    ("name: x\nsegments: []\n", 2, "segments", "at least one"),
    ("name: x\nsegments:\n  - type: hover\n    duration_s: [1\n", 5, "(file)", "not valid YAML"),
    ("name: x\nframe: local\nstart: {north_m: 0, east_m: 0}\nsegments: [{type: hover, duration_s: 1}]\n", 3,
     "start.up_m", "missing"),
    ("name: x\ngeofence: {forward_min_m: 1.0, forward_max_m: 0.0}\nsegments: [{type: hover, duration_s: 1}]\n", 2,
     "geofence.forward_max_m", "must be above"),
])
def test_bad_top_level_names_file_line_and_field(tmp_path, params, text, line, key, words):
    expect_error(write(tmp_path, text), line, key, words, params)


def test_tilt_beyond_limit_is_refused(tmp_path, params):
    text = HEADER.replace("max_speed_m_s: 2.0, max_accel_m_s2: 3.0", "max_accel_m_s2: 9.0, max_speed_m_s: 5.0") + \
        "  - type: circle\n    radius_m: 1.0\n    speed_m_s: 2.9\n    turns: 3\n    ramp_s: 2.0\n"
    expect_error(write(tmp_path, text), 9, "segments[1].speed_m_s", "max_tilt_deg", params)


def test_geofence_override_replaces_the_files(tmp_path, params):
    path = MISSION_DIR / "circle.yaml"
    load_mission(path, params)
    with pytest.raises(MissionError, match="leaves the geofence"):
        load_mission(path, params, geofence_override=Geofence(north_max_m=3.0))


def test_missing_file_is_a_config_error(tmp_path, params):
    with pytest.raises(ConfigError, match="cannot read"):
        load_mission(tmp_path / "nope.yaml", params)


# ---------------------------------------------------------------------------------------------
# the paper helix followed by more segments: a brake piece restores rest, continuously

def test_paper_helix_then_land_brakes_continuously(params):
    text = textwrap.dedent("""\
        name: helix then land
        segments:
          - type: helix
            start: paper
            radius_m: 1.0
            rate_rad_s: 1.0
            climb_m_s: 1.0
            duration_s: 6.0
          - type: land
        """)
    m = mission_from_text(text, "mem.yaml", params)
    assert [s.type for s in m.segments] == ["helix", "brake", "land"]
    assert [s.smooth_entry for s in m.segments] == [False, True, True]
    assert m.ends_at_rest
    assert_continuous(m.trajectory(), 0.0, m.duration_s + 1.0)
    assert_continuous(m.trajectory(), 6.0 - 0.01, 6.0 + 0.01, dt=1e-5)
    p_end = sample(m.trajectory(), [m.duration_s])[0][0]
    assert p_end[2] == pytest.approx(0.0, abs=1e-9)
    ref = tabulate(m.trajectory(), params, "flatness", m.duration_s, dt_s=0.01)
    assert params.u_min <= ref.ud.min() and ref.ud.max() <= params.u_max


# ---------------------------------------------------------------------------------------------
# property: random waypoint sets are passed through, within limits, continuously

coord = st.floats(-8, 8).map(lambda x: round(x, 3))  # written as plain decimals (YAML 1.1 floats)
point = st.tuples(coord, coord, st.floats(3, 8).map(lambda x: round(x, 3)))


def test_random_waypoints_property(params):
    """Every random set the loader accepts is flown through its points within the limits; the
    loader may refuse only for the ground, u bounds or tilt, and most random sets must be accepted
    (a loader that refused everything would otherwise pass)."""
    outcomes = []

    @settings(max_examples=20, deadline=None, database=None)
    @given(pts=st.lists(point, min_size=1, max_size=5), vmax=st.floats(0.5, 3.0).map(lambda x: round(x, 3)),
           amax=st.floats(0.5, 3.0).map(lambda x: round(x, 3)))
    def flown_within_limits(pts, vmax, amax):
        lines = [f"      - {{forward_m: {n:.3f}, right_m: {e:.3f}, up_m: {u:.3f}}}" for n, e, u in pts]
        text = (f"name: random\nlimits: {{max_speed_m_s: {vmax:.3f}, max_accel_m_s2: {amax:.3f}, max_tilt_deg: 60.0}}\n"
                "segments:\n  - type: takeoff\n    up_m: 2.0\n  - type: waypoints\n    points:\n"
                + "\n".join(lines) + "\n")
        prev = np.array([0.0, 0.0, 2.0])
        for q in pts:  # the loader refuses points closer than 5 cm: keep the property on valid input
            assume(np.linalg.norm(np.array(q) - prev) >= 0.05)
            prev = np.array(q)
        try:
            m = mission_from_text(text, "random.yaml", params)
        except MissionError as exc:  # only the ground / u bounds may refuse a random set
            assert "geofence" in str(exc) or "rotor input" in str(exc) or "tilt" in str(exc), str(exc)
            event("refused: " + str(exc).split(": ", 2)[2][:20])
            outcomes.append("refused")
            return
        event("flown")
        outcomes.append("flown")
        s = m.segments[1]
        dt = 2e-3
        t = np.arange(s.t_start_s, s.t_end_s + dt, dt)
        p, v, a = sample(m.trajectory(), t)[:3]
        tol = dt * np.max(np.linalg.norm(v, axis=1)) + 1e-9
        for n, e, u in pts:
            assert np.min(np.linalg.norm(p - np.array([n, -e, u]), axis=1)) <= tol
        assert np.max(np.linalg.norm(v, axis=1)) <= vmax * (1 + 1e-6)
        assert np.max(np.linalg.norm(a, axis=1)) <= amax * (1 + 1e-6)
        assert_continuous(m.trajectory(), 0.0, m.duration_s + 0.2, dt=2e-3, orders=3)

    flown_within_limits()
    print("random waypoint sets:", {k: outcomes.count(k) for k in ("flown", "refused")})
    assert outcomes.count("flown") >= 0.5 * len(outcomes), outcomes


def test_touchdown_time_is_the_landing_reference_s_last_5_cm_and_none_without_a_landing():
    from offboard.control.ground import TOUCHDOWN_MARGIN_M, touchdown_time_s
    from offboard.control.mpc import ControllerConfig, tabulate_for
    from offboard.model.params import VehicleParams
    params, ctrl = VehicleParams.load(), ControllerConfig.load()
    root = Path(__file__).resolve().parents[1] / "config" / "missions"
    m = load_mission(root / "takeoff_hover_land.yaml")
    ref = tabulate_for(params, ctrl, m.trajectory(), m.duration_s, extra_knots=2)
    t = touchdown_time_s(ref, m.duration_s)
    land = m.segments[-1]
    assert land.type == "land" and land.t_start_s < t < m.duration_s
    z_end = float(ref.state_at(m.duration_s)[2])
    assert float(ref.state_at(t)[2]) - z_end < TOUCHDOWN_MARGIN_M <= float(ref.state_at(t - 0.04)[2]) - z_end
    # the paper helix ends climbing at 1 m/s: no touchdown
    h = load_mission(root / "helix.yaml")
    assert touchdown_time_s(tabulate_for(params, ctrl, h.trajectory(), h.duration_s, extra_knots=2), h.duration_s) is None
