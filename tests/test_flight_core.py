"""The flight's pure parts on simulated time (no sockets, no sleeps): the per-tick decision core,
the tick schedule, the hand-over's plan and keep-alive, fault injection, the mission start check."""
import logging

import numpy as np
import pytest

from offboard.daemon import TestingConfig as InjectionConfig
from offboard.flight.command import FaultInjector
from offboard.flight.core import DecisionCore, TickInputs
from offboard.flight.errors import FlightAborted
from offboard.flight.handover import handover_action, hover_due, plan_handover
from offboard.flight.records import FlightStats
from offboard.flight.scheduler import TickSchedule
from offboard.flight.start import MissionOrigin, check_mission_start
from offboard.guard import Action, Guard, GuardConfig
from offboard.link import px4
from offboard.model.params import NX

P = 0.1  # control period (10 Hz)


@pytest.fixture
def hover(params):
    x = np.zeros(NX)
    x[2] = 2.0
    return x, np.full(4, params.u_hover)


def make_core(params, **guard_kw):
    stats = FlightStats()
    cfg = GuardConfig(**guard_kw)
    return DecisionCore(Guard(cfg, params), cfg.stale_state_s, stats, loss_t_s=1.0), stats


def tick(core, k, x, u, age=0.01, failed=False, compute_s=0.001, heartbeat_s=-np.inf, **kw):
    """Tick k at t = k * P (flight clock = link clock here); a sending decision is recorded as sent."""
    t = k * P
    d = core.decide(TickInputs(t, age, x, u, failed, tick_start_s=t, clock_s=t + compute_s,
                               heartbeat_s=heartbeat_s, mode="OFFBOARD", **kw))
    if d.action in (Action.PASS, Action.HOVER) and d.abort is None:
        core.sent(t + compute_s)
    return d


def texts(d):
    return [t for t, _ in d.events]


def test_stale_state_is_silent_with_one_event_each_way(params, hover):
    core, _ = make_core(params)
    x, u = hover
    assert tick(core, 0, x, u).action is Action.PASS
    d = tick(core, 1, x, u, age=0.35)  # older than stale_state_s (0.3 s)
    assert d.action is Action.SILENT
    assert texts(d) == ["telemetry stale (age 0.35 s): no setpoints until it is fresh"]
    assert d.events[0][1] == logging.WARNING
    for k in (2, 3):
        d = tick(core, k, x, u, age=0.4)
        assert d.action is Action.SILENT and d.events == []  # one event, not one per tick
    d = tick(core, 4, x, u)
    assert d.action is Action.PASS and texts(d) == ["telemetry fresh again after 0.30 s"]
    assert core.guard.faults["stale_state"] == 3


def test_persistent_solver_failure_hovers_for_hover_timeout_then_falls_back(params, hover):
    core, _ = make_core(params, hover_timeout_s=2.0)
    x, u = hover
    actions = [tick(core, k, x, u, failed=k >= 10).action for k in range(40)]
    # faults from t = 1.0 s: HOVER while t - 1.0 <= 2.0 (k = 10..30), FALLBACK from t = 3.1 s on, latched
    assert actions[:10] == [Action.PASS] * 10
    assert actions[10:31] == [Action.HOVER] * 21
    assert actions[31:] == [Action.FALLBACK] * 9
    assert core.guard.fallback_reason == "controller faults for more than 2.0 s"


def test_hover_timer_restarts_after_a_good_tick(params, hover):
    core, _ = make_core(params, hover_timeout_s=0.5)
    x, u = hover
    pattern = [k % 5 != 0 for k in range(60)]  # 4 failed ticks (0.4 s) then one good one, repeated
    actions = [tick(core, k, x, u, failed=f).action for k, f in enumerate(pattern)]
    assert Action.FALLBACK not in actions
    assert actions.count(Action.HOVER) == 48 and actions.count(Action.PASS) == 12


def test_state_gone_stale_while_computing_is_dropped(params, hover):
    core, stats = make_core(params)
    x, u = hover
    d = tick(core, 0, x, u, age=0.1, compute_s=0.25)  # 0.1 s old + 0.25 s of compute > 0.3 s
    assert d.action is Action.SILENT and stats.late_dropped == 1
    assert core.last_sent_s is None
    d = tick(core, 1, x, u, age=0.1, compute_s=0.15)  # 0.25 s: still in time
    assert d.action is Action.PASS and stats.late_dropped == 1


def test_after_com_of_loss_t_of_silence_nothing_is_sent_until_a_new_heartbeat(params, hover):
    core, stats = make_core(params)
    x, u = hover
    assert tick(core, 0, x, u).action is Action.PASS  # sent at 0.001 s
    for k in range(1, 12):  # 1.1 s of stale telemetry: nothing sent
        assert tick(core, k, x, u, age=0.5).action is Action.SILENT
    # fresh again at 1.2 s, 1.2 s after the last setpoint (>= COM_OF_LOSS_T 1 s - 0.05): hold
    d = tick(core, 12, x, u, heartbeat_s=0.9)
    assert d.action is Action.SILENT and stats.held_after_silence == 1
    assert texts(d) == ["telemetry fresh again after 1.10 s",
                        "no setpoint sent for 1.20 s (COM_OF_LOSS_T 1.00 s): waiting for a new HEARTBEAT before sending"]
    # a HEARTBEAT from before last_sent + loss_t + 0.2 s does not show the vehicle's new mode yet
    assert tick(core, 13, x, u, heartbeat_s=1.15).action is Action.SILENT
    d = tick(core, 14, x, u, heartbeat_s=1.25)
    assert d.action is Action.PASS and texts(d) == ["HEARTBEAT shows OFFBOARD after the silence: resuming"]
    assert stats.held_after_silence == 2
    assert tick(core, 15, x, u).action is Action.PASS  # last_sent is recent again: no hold


def test_no_heartbeat_within_3_s_after_the_silence_aborts(params, hover):
    core, _ = make_core(params)
    x, u = hover
    tick(core, 0, x, u)
    for k in range(1, 12):
        tick(core, k, x, u, age=0.5)
    d = tick(core, 12, x, u, heartbeat_s=0.5, compute_s=0.031)  # the hold starts at 1.231 s
    assert d.action is Action.SILENT and d.abort is None
    aborts = [(k, tick(core, k, x, u, heartbeat_s=0.5)) for k in range(13, 60)]
    first = next(k for k, d in aborts if d.abort is not None)
    assert first == 43  # the first tick more than 3 s after 1.231 s: 4.301 s
    d = aborts[first - 13][1]
    assert d.abort == "no HEARTBEAT within 3 s after 4.30 s without setpoints" and d.action is Action.SILENT


def test_ekf_reset_and_invalid_estimate_events(params, hover):
    core, _ = make_core(params)
    x, u = hover
    d = tick(core, 0, x, None, reset="ODOMETRY reset_counter 0 -> 1: ...")
    assert d.action is Action.HOVER
    assert texts(d) == ["EKF reset: ODOMETRY reset_counter 0 -> 1: ...: no setpoint from the jump; guard: hover; "
                        "MPC reset, re-planning from the new state; the mission goes on shifted by the jump"]
    bad = ("estimate", "ESTIMATOR_STATUS flags 0x1: missing ...")
    d = tick(core, 1, x, None, estimate=bad)
    assert d.action is Action.HOVER and texts(d) == ["estimate invalid: guard: hover"]
    assert tick(core, 2, x, None, estimate=bad).events == []  # same action: no new event
    assert tick(core, 3, x, u).action is Action.PASS  # valid again
    assert texts(tick(core, 4, x, None, estimate=bad)) == ["estimate invalid: guard: hover"]


def test_schedule_keeps_its_grid_under_jittered_state_arrivals():
    """States arrive every 20 ms +- 8 ms (seeded); the 10 Hz ticks start at most half a period
    early (on a fresh state), never late, and the grid does not drift."""
    rng = np.random.default_rng(3)
    sched = TickSchedule(P)
    arrivals = np.cumsum(0.02 + rng.uniform(-0.008, 0.008, 2000))
    starts, i, last_used, now = [], 0, -1.0, 0.0
    while now < 20.0:
        while i < len(arrivals) and arrivals[i] <= now:
            i += 1
        newest = arrivals[i - 1] if i else -1.0
        if sched.due(now, fresh=newest > last_used):
            assert not sched.start(now)
            starts.append(now)
            last_used = newest
        else:
            now += max(min(sched.poll_s(now), arrivals[i] - now if i < len(arrivals) else 1.0), 1e-4)
    starts = np.array(starts)
    k = np.arange(len(starts))
    assert len(starts) == 201  # t = 0, 0.1, ..., 20.0 s, less the early start
    early = k * P - starts
    assert np.all(early >= -1e-9) and np.all(early <= 0.5 * P + 1e-9)
    # the early window opens half a period ahead; a state comes within 28 ms
    assert np.all(early[1:] >= 0.5 * P - 0.028 - 1e-9)
    assert sched.next_tick_s == pytest.approx(201 * P)


def _tick_ages(phase_s: float, arrival_times: bool, period_s: float = 0.01, stream_s: float = 0.005):
    """Ticks of a 100 Hz schedule fed by a 200 Hz stream (phase_s after the grid): the age of the
    state each tick answers (the daemon's loop latency less compute)."""
    sched = TickSchedule(period_s)
    arrivals = phase_s + stream_s * np.arange(4000)
    ages, i, last_used, now = [], 0, -1.0, 0.0
    while now < 10.0:
        while i < len(arrivals) and arrivals[i] <= now + 1e-12:
            i += 1
        newest = arrivals[i - 1] if i else -1.0
        if sched.due(now, newest > last_used, newest if (arrival_times and i) else None):
            assert not sched.start(now)
            if i:
                ages.append(now - newest)
            last_used = newest
        else:
            now += max(min(sched.poll_s(now), arrivals[i] - now if i < len(arrivals) else 1.0), 1e-5)
    return np.array(ages[10:]), sched


@pytest.mark.parametrize("phase_s", [0.0004, 0.0021, 0.0037, 0.0049])
def test_schedule_answers_a_fast_stream_at_once_whatever_the_phase(phase_s):
    """Telemetry at twice the tick rate: without arrival times the early start fires at the
    window's opening on the state that came before it, so the age is the phase between the clocks
    (up to 5 ms at 100 Hz); with them the tick waits for the state due inside the window."""
    old, _ = _tick_ages(phase_s, arrival_times=False)
    new, sched = _tick_ages(phase_s, arrival_times=True)
    assert sched.stream_interval_s == pytest.approx(0.005, rel=1e-6)
    assert np.max(new) < 1e-4                       # every tick on a state that just arrived
    assert np.median(old) == pytest.approx(0.005 - phase_s, abs=2e-4)   # the phase (the old rule)
    assert len(new) == pytest.approx(len(old), abs=2)  # the same rate: 100 ticks per second


def test_schedule_does_not_wait_for_a_state_due_after_the_grid_instant():
    """A stream as slow as the ticks (100 Hz) arriving 2 ms after the grid: the state came before
    the early window and the next is due after the grid instant, so the tick starts at the window
    (age 3 ms), as before, not at the grid (age 8 ms)."""
    ages, _ = _tick_ages(0.002, arrival_times=True, stream_s=0.01)
    assert np.max(ages) == pytest.approx(0.003, abs=2e-4)


def test_schedule_overrun_skips_the_missed_ticks():
    sched = TickSchedule(P)
    assert sched.due(0.0, False) and not sched.start(0.0)
    assert not sched.due(0.05, False)            # not due without a fresh state ...
    assert sched.due(0.06, True)                 # ... due in the early window with one
    assert not sched.start(0.06) and sched.next_tick_s == pytest.approx(0.2)
    assert sched.start(0.35)                     # 0.15 s late > one period: an overrun
    assert sched.next_tick_s == pytest.approx(0.45)
    assert not sched.start(0.5) and sched.next_tick_s == pytest.approx(0.55)  # 0.05 s late: on the grid
    assert sched.worst_late_s == pytest.approx(0.15)  # the summary's tick_late_ms_max
    sched.restart()
    assert sched.worst_late_s == 0.0  # the mission's own schedule: its lateness only


def test_handover_keep_alive_streams_hover_at_the_control_rate_through_command_retries():
    """DO_SET_MODE Land unanswered twice (0.5 s per try, 3 tries): the link's wait polls at uneven
    intervals; the hover command goes out once per period, never with a gap near COM_OF_LOSS_T, a
    stale state skips its period (no burst after it), nothing once the vehicle left OFFBOARD."""
    rng = np.random.default_rng(7)
    sched = TickSchedule(P)
    x = np.zeros(NX)
    sent, now = [], 0.0
    while now < 1.5:
        in_offboard = now < 1.22                  # the third try's ACK: the vehicle is in AUTO.LAND
        age = 0.5 if 0.6 <= now < 0.8 else 0.01   # stale for 0.2 s
        if hover_due(sched, now, in_offboard, x, age, 0.3):
            sent.append(now)
        now += rng.uniform(0.005, 0.02)
    gaps = np.diff(sent)
    long = np.flatnonzero(gaps > 0.15)
    assert long.size == 1  # only across the stale 0.2 s ...
    i = long[0]
    assert sent[i] < 0.6 and 0.8 <= sent[i + 1] <= 0.8 + P + 0.02  # ... and one send right after it
    assert np.all(gaps >= P - 1e-9) and np.all(np.delete(gaps, i) <= P + 0.02)  # the poll granularity
    assert sent[-1] < 1.22 and sent[-1] > 1.22 - P - 0.02  # until the vehicle shows AUTO.LAND
    assert len(sent) == 10


def test_handover_keep_alive_needs_a_finite_state():
    sched = TickSchedule(P)
    bad = np.zeros(NX)
    bad[3] = np.nan
    assert not hover_due(sched, 0.0, True, None, 0.0, 0.3)
    assert not hover_due(sched, 0.1, True, bad, 0.0, 0.3)
    assert hover_due(sched, 0.2, True, np.zeros(NX), 0.0, 0.3)


@pytest.mark.parametrize("aborted,stopped,confirmed,closed,mode,action,kind,wait", [
    (False, False, True, None, px4.OFFBOARD, "land", "set_mode", "landed"),
    (False, False, True, None, px4.OFFBOARD, "hold", "set_mode", ""),
    (True, True, True, None, px4.OFFBOARD, "land", "set_mode", "mode"),     # signal: do not wait for touchdown
    (True, False, True, None, px4.HOLD, "land", "leave", ""),               # a pilot took it: not fought
    (False, False, True, None, px4.HOLD, "land", "set_mode", "landed"),     # completed: land it anyway
    (True, False, True, "peer closed", px4.OFFBOARD, "land", "unreachable", ""),
    (True, False, False, None, None, "land", "none", ""),                   # never in OFFBOARD: untouched
])
def test_handover_plan(aborted, stopped, confirmed, closed, mode, action, kind, wait):
    p = plan_handover(action, aborted, stopped, confirmed, closed, mode)
    assert (p.kind, p.wait) == (kind, wait)
    assert p.mode == (px4.LAND if action == "land" else px4.HOLD)


def test_handover_action():
    assert handover_action("hold", False, "land", "land") == "hold"   # completed: end_action
    assert handover_action("hold", True, None, "land") == "land"      # aborted: guard.fallback
    assert handover_action("land", True, "hold", "land") == "hold"    # the guard's own choice wins


def test_fault_injection_fractions_and_one_stall():
    stats = FlightStats()
    slept = []
    inj = FaultInjector(InjectionConfig(solver_nan_fraction=0.2, solver_fail_fraction=0.1, stall_at_s=3.0,
                                      stall_s=0.7, seed=5), stats, slept.append)
    u = np.ones(4)
    out = [inj.corrupt(u, False) for _ in range(20000)]
    nan = sum(not np.all(np.isfinite(v)) for v, _ in out)
    failed = sum(f for _, f in out)
    assert nan == stats.injected["non_finite"] and failed == stats.injected["solver_failure"]
    assert abs(nan / 20000 - 0.2) < 0.015 and abs(failed / 20000 - 0.1) < 0.012
    assert [inj.stall_due(t) for t in (None, 2.9, 3.0, 3.1, 10.0)] == [False, False, True, False, False]
    inj.stall()
    assert slept == [0.7]
    off = FaultInjector(InjectionConfig(), FlightStats(), slept.append)
    assert all(off.corrupt(u, False)[1] is False for _ in range(100))


def test_mission_start_check(params):
    x = np.zeros(NX)
    x[0:3] = (1.0, -2.0, 3.0)  # paper north-west-up: NED (1, 2, -3)
    check_mission_start(x, None, 0.1)
    check_mission_start(x, [1.0, 2.5, -3.0], 0.6)
    with pytest.raises(FlightAborted, match=r"vehicle at NED \[1.0, 2.0, -3.0\] is 0.50 m from the mission's start "
                                            r"\[1.0, 2.5, -3.0\] \(limit 0.4 m, control.max_start_offset_m\)"):
        check_mission_start(x, [1.0, 2.5, -3.0], 0.4)
    o = MissionOrigin.at_first_tick(12.5, x)
    assert o.z0_m == 3.0 and o.mission_time_s(13.0) == pytest.approx(0.5)
    assert MissionOrigin.at_first_tick(1.0, None).z0_m is None

