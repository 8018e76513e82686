"""The windowed reference a flight holds: the whole table's numbers bit for bit, in bounded memory."""
import numpy as np
import pytest

from offboard.config import default_config_dir
from offboard.control.mpc import ControllerConfig, reference_rows, tabulate_for
from offboard.control.reference import WindowedReference, tabulate
from offboard.mission import load_mission, place_mission
from offboard.mission import mission as mission_module
from offboard.model.params import P_DRAG, P_FORCE, P_TORQUE, P_TSCALE

MISSION_DIR = default_config_dir() / "missions"
N, T = 40, 0.1


def flight_times(rng, span_s: float) -> np.ndarray:
    """Tick times as a flight asks them (100 Hz, jitter, a state time lagging now and then), with a
    few jumps back and forth (the window moves) and the ends held beyond the table."""
    t = np.arange(-0.3, span_s + 0.5, 0.01)
    t = t + rng.uniform(-0.004, 0.004, len(t))
    lag = rng.random(len(t)) < 0.1
    t[lag] -= rng.uniform(0.0, 0.15, int(np.sum(lag)))
    jumps = rng.uniform(-1.0, span_s + 1.0, 6)
    return np.concatenate([t[: len(t) // 2], jumps, t[len(t) // 3:]])


def assert_same_fills(whole, windowed, times, estimated: bool, prm) -> None:
    xa, ua = np.zeros((N + 1, 12)), np.zeros((N, 4))
    xb, ub = xa.copy(), ua.copy()
    for t in times:
        if estimated:
            whole.fill_estimated(t, T, xa, ua, prm)
            windowed.fill_estimated(t, T, xb, ub, prm)
        else:
            whole.fill(t, T, xa, ua)
            windowed.fill(t, T, xb, ub)
        assert np.array_equal(xa, xb) and np.array_equal(ua, ub), f"t = {t!r}"
        assert whole.yaw_at(t) == windowed.yaw_at(t)
        assert np.array_equal(whole.state_at(t), windowed.state_at(t))


@pytest.mark.parametrize("kind", ["flatness", "zero_angle"])
@pytest.mark.parametrize("name", ["yaw_tour", "waypoints"])
def test_windowed_fills_are_the_whole_tables_bit_for_bit(params, rng, name, kind):
    """x_d/u_d (estimation off) and the derivative path with estimates (force, torque, thrust scale),
    at times crossing many top-ups, dropped rows and window moves."""
    m = load_mission(MISSION_DIR / f"{name}.yaml", params)
    traj = place_mission(m, np.array([3.0, -2.0, -1.5]), 0.7).trajectory
    span = m.duration_s + (N + 2) * T
    prm = params.as_array().copy()  # disturbance estimates in the model slots
    prm[P_TSCALE] = 0.93
    prm[P_FORCE:P_FORCE + 3] = [0.4, -0.3, 0.8]
    prm[P_TORQUE:P_TORQUE + 3] = [0.01, -0.02, 0.005]
    prm[P_DRAG] = 0.2
    times = flight_times(rng, span)
    for tables, estimated in (("states", False), ("derivatives", True), ("derivatives", False)):
        whole = tabulate(traj, params, kind, span, dt_s=T / 20, tables=tables)
        win = WindowedReference(traj, params, kind, span, dt_s=T / 20, tables=tables, horizon_s=N * T)
        assert_same_fills(whole, win, times, estimated, prm)
        assert win.refills > 20 and win.moves >= 5 and win._base > 0  # topped up, dropped rows, moved
        assert win.t_end_s == whole.t_end_s and win.has_derivatives == whole.has_derivatives


def test_shifted_campaign_reference_is_the_shifted_table_bit_for_bit(params, rng):
    """A campaign flight's start offset: positions shifted inside the window, as the whole table
    shifted afterwards gave them (campaign.flight._reference)."""
    m = load_mission(MISSION_DIR / "circle_60s.yaml", params)
    ctrl = ControllerConfig.load()
    shift = np.array([0.37, -1.25, 0.0])
    span = m.duration_s + (ctrl.horizon + 2) * ctrl.sample_time_s
    whole = {}
    for tables in ("states", "derivatives"):  # the shift as the campaign applied it to whole tables
        whole[tables] = tabulate(m.trajectory(), params, ctrl.reference, span, dt_s=ctrl.sample_time_s / 20.0,
                                 tables=tables)
        (whole[tables].xd if tables == "states" else whole[tables].derivs)[:, 0:3] += shift
    win = tabulate_for(params, ctrl, m.trajectory(), m.duration_s, extra_knots=2, shift_paper_m=shift)
    assert win.has_derivatives  # the campaign's default controller estimates
    times = flight_times(rng, span)
    assert_same_fills(whole["derivatives"], win, times, True, params.as_array())
    states = WindowedReference(m.trajectory(), params, ctrl.reference, span, dt_s=ctrl.sample_time_s / 20.0,
                               tables="states", horizon_s=ctrl.horizon * ctrl.sample_time_s, shift_paper_m=shift)
    assert_same_fills(whole["states"], states, times, False, params.as_array())


def test_a_window_from_rows_computed_once_is_the_whole_table_bit_for_bit(params, rng):
    """A campaign's flights of one mission share its derivative rows (computed once,
    campaign.flight._reference): each window, shifted by its own start offset, fills as the whole
    table shifted."""
    m = load_mission(MISSION_DIR / "waypoints.yaml", params)
    ctrl = ControllerConfig.load()
    span = m.duration_s + (ctrl.horizon + 2) * ctrl.sample_time_s
    rows = reference_rows(ctrl, m.trajectory(), m.duration_s, extra_knots=2)
    before = rows.copy()
    times = flight_times(rng, span)
    for shift in (np.zeros(3), np.array([0.37, -1.25, 0.0])):
        whole = tabulate(m.trajectory(), params, ctrl.reference, span, dt_s=ctrl.sample_time_s / 20.0,
                         tables="derivatives")
        whole.derivs[:, 0:3] += shift
        win = tabulate_for(params, ctrl, m.trajectory(), m.duration_s, extra_knots=2, shift_paper_m=shift,
                           rows_source=rows)
        assert_same_fills(whole, win, times, True, params.as_array())
        assert win.refills > 20 and win.moves >= 5
    assert np.array_equal(rows, before)  # the shared rows are only read
    with pytest.raises(ValueError, match="rows_source"):
        tabulate_for(params, ctrl, m.trajectory(), m.duration_s + 1.0, extra_knots=2, rows_source=rows)


def test_reference_memory_does_not_grow_with_the_mission(params):
    """soak_1h (1 h) holds the same few hundred kB as a 60 s mission (the whole table: > 100 MB)."""
    ctrl = ControllerConfig.load()
    refs = {name: tabulate_for(params, ctrl, m.trajectory(), m.duration_s, extra_knots=2)
            for name in ("circle_60s", "soak_1h")
            for m in [load_mission(MISSION_DIR / f"{name}.yaml", params)]}
    assert refs["soak_1h"].nbytes == refs["circle_60s"].nbytes < 1_000_000
    soak = refs["soak_1h"]
    arrays = [v for v in vars(soak).values() if isinstance(v, np.ndarray)]
    assert sum(a.nbytes for a in arrays) < 1_000_000
    assert soak.t_end_s > 3500.0
    xr, ur = np.zeros((ctrl.horizon + 1, 12)), np.zeros((ctrl.horizon, 4))
    for t in np.arange(0.0, 120.0, 0.01):  # two minutes of ticks: the window moves, memory stays
        soak.fill_estimated(t, ctrl.sample_time_s, xr, ur, soak._prm0)
    assert soak.nbytes == refs["circle_60s"].nbytes and soak.refills > 50


def test_a_whole_table_attribute_of_a_window_says_so(params):
    m = load_mission(MISSION_DIR / "circle_60s.yaml", params)
    win = WindowedReference(m.trajectory(), params, "flatness", m.duration_s, tables="both")
    for name in ("xd", "ud", "derivs"):
        with pytest.raises(AttributeError, match="windowed"):
            getattr(win, name)
    with pytest.raises(ValueError, match="non-finite"):
        win.fill(float("nan"), T, np.zeros((N + 1, 12)), np.zeros((N, 4)))


def test_validation_chunks_are_the_whole_linspace():
    for stop, n in ((3572.04, 357205), (1.0, 65), (0.3, 2)):
        for chunk in (1, 7, 20000):
            got = np.concatenate([tau for _, tau in mission_module._linspace_chunks(stop, n, chunk)])
            np.testing.assert_array_equal(got, np.linspace(0.0, stop, n))
        for k in (0, 1, n // 2, n - 1):
            assert mission_module._sample(stop, n, k) == np.linspace(0.0, stop, n)[k]


def test_validation_does_not_depend_on_the_chunk_size(params, monkeypatch):
    """Shipped missions load, and a failing one fails with the same message, however the
    samples are chunked (limits, tilt and rotor inputs are maxima over all chunks)."""
    text = (MISSION_DIR / "circle_60s.yaml").read_text().replace("speed_m_s: 1.5", "speed_m_s: 1.99")
    text = text.replace("max_accel_m_s2: 2.0", "max_accel_m_s2: 1.5")
    messages = []
    for chunk in (20000, 997, 64):
        monkeypatch.setattr(mission_module, "CHECK_CHUNK", chunk)
        for name in ("yaw_tour", "waypoints", "lemniscate"):
            load_mission(MISSION_DIR / f"{name}.yaml", params)
        with pytest.raises(mission_module.MissionError) as e:
            mission_module.mission_from_text(text, "fast.yaml", params)
        messages.append(str(e.value))
    assert len(set(messages)) == 1 and "infeasible" in messages[0], messages
