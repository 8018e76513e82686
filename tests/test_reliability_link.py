"""Issue 6, link faults through the fault proxy (tests/faultproxy.py), real-time vehicle.

Cut: 2 s of total silence mid-flight. The vehicle must fail over to its COM_OBL_RC_ACT (4 = Land)
within COM_OF_LOSS_T + 0.2 s of the cut (its HEARTBEAT shows it up to 1 s later, as PX4's); the daemon must notice stale telemetry within 0.5 s, send
nothing built on stale state, not re-take OFFBOARD when the link returns, and say what happened.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from faultproxy import SAFE, ProxiedSim, events, hover_mission, fly_mission
from inputcheck import check_inputs
from offboard.model.params import VehicleParams
from offboard.link import px4

RATE_HZ = 20.0
COM_OF_LOSS_T = 1.0
CUT_AT_S = 4.0     # mission time: in the air (climb to 2 m at <= 1 m/s, then hover)
CUT_S = 2.0


def cut_trial(tmp_path, seed: int, interface="attitude_rate"):
    mission = hover_mission(tmp_path, hover_s=8.0)
    with ProxiedSim(lockstep=False, params=dict(SAFE, COM_OF_LOSS_T=COM_OF_LOSS_T), seed=seed,
                    px4_version="1.13.3" if interface == "actuator" else None) as sim:  # actuator: PX4 <= 1.13
        px = sim.proxy
        state = {}

        def progress(flight, t_m, x):
            if "t_cut" not in state and t_m >= CUT_AT_S:
                state["t_cut"] = px.cut(CUT_S)
                state["z_at_cut"] = float(x[2])

        s = fly_mission(sim, mission, tmp_path, progress=progress, interface=interface, rate_hz=RATE_HZ)
        return s, px, state


def check_cut(s, px, state):
    t_cut = state["t_cut"]
    t_back = t_cut + CUT_S
    assert state["z_at_cut"] > 1.0, "the cut must happen in the air"
    # the vehicle: failed over within COM_OF_LOSS_T + 0.2 s (its STATUSTEXT goes out at once) ...
    texts = [(t, m.text) for t, m in px.down("STATUSTEXT") if t > t_cut]
    lost = [t for t, txt in texts if "offboard lost" in txt]
    assert lost and lost[0] - t_cut <= COM_OF_LOSS_T + 0.2, (lost, t_cut)
    # ... to AUTO.LAND, shown by its next 1 Hz HEARTBEAT (PX4 sends none extra on a change: <= 1 s later)
    changes = [(t, m) for t, m in px.modes() if t > t_cut and m != px4.OFFBOARD]
    assert changes, "vehicle never left OFFBOARD"
    t_mode, mode = changes[0]
    assert mode == px4.LAND
    assert t_mode - t_cut <= COM_OF_LOSS_T + 1.0 + 0.2, t_mode - t_cut
    # the daemon: stale within 0.5 s of the cut
    stale = [e for e in events(s, "telemetry stale") if e["t_s"] > t_cut]
    assert stale and stale[0]["t_s"] - t_cut <= 0.5, (stale, t_cut)
    # no setpoint built on stale state: at most stale_state_s (0.3) + one tick + scheduling slack after the cut
    sp = px.setpoint_times()
    during = [t - t_cut for t in sp if t_cut < t < t_back]
    assert not during or max(during) <= 0.3 + 1.0 / RATE_HZ + 0.05, during
    # after the link returns: no DO_SET_MODE OFFBOARD (or any mode change) from the daemon
    cmds = [m for t, m in px.up("COMMAND_LONG") if t > t_cut and m.command == 176 and int(m.param2) == 6]
    assert not cmds
    assert s["result"].startswith("aborted: vehicle left OFFBOARD (now AUTO.LAND); not fighting it"), s["result"]
    assert events(s, "vehicle already in AUTO.LAND; leaving it there")
    print("inputs:", check_inputs(s, VehicleParams.load(), max_step_change=0.2))
    # ... and nothing sent into a vehicle whose mode is unknown: the daemon waits for a HEARTBEAT
    after = [t for t in sp if t >= t_back]
    assert not after, len(after)
    # (if fresh ODOMETRY came back before the vehicle's next HEARTBEAT, the daemon held: say so)
    if events(s, "telemetry fresh again"):
        assert events(s, "waiting for a new HEARTBEAT before sending") and s["held_after_silence"] >= 1
    return {"mode_after_s": t_mode - t_cut, "stale_after_s": stale[0]["t_s"] - t_cut,
            "last_setpoint_after_cut_s": max(during) if during else 0.0, "setpoints_after_return": len(after), "held_ticks": s["held_after_silence"]}


@pytest.mark.parametrize("seed", [1, pytest.param(2, marks=pytest.mark.slow)])  # suite budget: one seed by default
def test_link_cut_2s_vehicle_lands_daemon_goes_silent_and_does_not_retake(tmp_path, seed):
    s, px, state = cut_trial(tmp_path, seed)
    r = check_cut(s, px, state)
    print("cut trial", seed, r)


@pytest.mark.slow
def test_link_cut_2s_twenty_trials(tmp_path):
    results = []
    for i in range(20):
        d = tmp_path / f"t{i}"
        d.mkdir()
        s, px, state = cut_trial(d, 100 + i, interface="attitude_rate" if i % 2 else "actuator")
        results.append(check_cut(s, px, state))
    print("20 cut trials:", results)
    print("max mode_after_s", max(r["mode_after_s"] for r in results),
          "max stale_after_s", max(r["stale_after_s"] for r in results),
          "max last_setpoint_after_cut_s", max(r["last_setpoint_after_cut_s"] for r in results))


# ---------------------------------------------------------------- bad telemetry (item 5)
class BadOdometry:
    """Rewrites a seeded fraction of the vehicle's ODOMETRY (valid CRC, the vehicle's ids, from its
    address): NaN/Inf, out of range, non-unit quaternion, time going backwards; and adds a copy from
    a second vehicle (sysid 2) 20 m away. Counts what it did."""
    KINDS = ("nan", "inf", "range", "quat", "backwards", "sysid2")

    def __init__(self, seed, fraction=0.1):
        import numpy as np
        from faultproxy import mavlink
        self.np, self.mavlink = np, mavlink
        self.rng = np.random.default_rng(seed)
        self.fraction = fraction
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.enc1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.enc2 = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        self.done = {k: 0 for k in self.KINDS}
        self.active = False  # from the mission's first tick: every rewritten frame reaches a counting link

    def __call__(self, data):
        if not self.active:
            return [data]
        try:
            ms = self.parser.parse_buffer(data) or []
        except Exception:
            return [data]
        # a lockstep step comes in one datagram, its end's ODOMETRY last: that one is rewritten
        odo = [i for i, m in enumerate(ms) if m.get_type() == "ODOMETRY"]
        if not odo or self.rng.random() >= self.fraction:
            return [data]
        m = ms[odo[-1]]
        rest = b"".join(x.get_msgbuf() for j, x in enumerate(ms) if j != odo[-1])
        kind = self.KINDS[int(self.rng.integers(len(self.KINDS)))]
        f = dict(time_usec=m.time_usec, frame_id=m.frame_id, child_frame_id=m.child_frame_id, x=m.x, y=m.y, z=m.z,
                 q=list(m.q), vx=m.vx, vy=m.vy, vz=m.vz, rollspeed=m.rollspeed, pitchspeed=m.pitchspeed,
                 yawspeed=m.yawspeed, pose_covariance=list(m.pose_covariance),
                 velocity_covariance=list(m.velocity_covariance), reset_counter=m.reset_counter,
                 estimator_type=m.estimator_type, quality=m.quality)
        self.done[kind] += 1
        if kind == "sysid2":
            g = dict(f, x=f["x"] + 20.0, y=f["y"] + 20.0, time_usec=f["time_usec"] + 10**9)
            return [data, self.enc2.odometry_encode(**g).pack(self.enc2)]
        if kind == "nan":
            f[("x", "vx", "rollspeed")[int(self.rng.integers(3))]] = float("nan")
        elif kind == "inf":
            f[("y", "vy", "yawspeed")[int(self.rng.integers(3))]] = float("inf")
        elif kind == "range":
            f["z"] = -2e5
        elif kind == "quat":
            f["q"] = [0.7, 0.1, 0.0, 0.0]
        elif kind == "backwards":
            f["time_usec"] = max(0, f["time_usec"] - 1_000_000)
        return [rest + self.enc1.odometry_encode(**f).pack(self.enc1)]


def test_bad_telemetry_is_never_used_for_control(tmp_path):
    import csv

    import numpy as np
    mission = hover_mission(tmp_path, hover_s=4.0, land=False)
    bad = BadOdometry(seed=5, fraction=0.2)

    from offboard.mission import load_mission
    from offboard.model.params import VehicleParams
    duration_s = load_mission(mission, VehicleParams.load()).duration_s

    def progress(flight, t_m, x):
        # frames before the link counted (a sim sends from its start) are not the test's, nor those of the
        # last 0.3 s: the daemon stops reading at the end, and a frame still in the socket is never parsed
        bad.active = t_m < duration_s - 0.3

    with ProxiedSim(lockstep=False, params=SAFE, seed=5) as sim:
        sim.proxy.mutate_down = bad
        s = fly_mission(sim, mission, tmp_path, progress=progress, interface="attitude_rate", rate_hz=RATE_HZ,
                        end_action="hold")
    assert s["result"] == "completed", s["result"]
    lk = s["link"]
    invalid = bad.done["nan"] + bad.done["inf"] + bad.done["range"] + bad.done["quat"]
    assert invalid > 20 and bad.done["backwards"] > 5 and bad.done["sysid2"] > 5, bad.done
    # each rewritten frame replaced a good one: the counters account for every one of them
    assert lk["bad_telemetry"] == invalid, ({k: v for k, v in lk.items() if k not in ("rx_frames", "tx_frames")}, bad.done)
    assert lk["odometry_not_newer"] >= bad.done["backwards"]
    assert lk["foreign_system"] >= bad.done["sysid2"]
    with open(s["files"]["csv"]) as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == "mission"]
    xs = np.array([[float(r[f"x{i}"]) for i in range(12)] for r in rows])
    assert np.all(np.isfinite(xs)) and np.abs(xs[:, :2]).max() < 1.0 and xs[:, 2].max() < 3.0
    assert not events(s, "telemetry stale")
    assert s["rmse_pos_m"] < 0.1
    print("bad telemetry:", bad.done, {k: lk.get(k) for k in ("bad_telemetry", "odometry_not_newer", "foreign_system")})


def test_lockstep_steps_with_refused_telemetry_are_answered(tmp_path):
    import numpy as np
    """Lockstep: the vehicle's time moves only when a setpoint answers its step. 10 % of the ODOMETRY
    frames rewritten with bad numbers (NaN, Inf, out of range, a non-unit quaternion: time stamps
    intact) are refused, and each such step is answered from the last good state (aged by one step,
    far from stale_state_s): the flight completes without silence, one setpoint per step. Before, the
    daemon waited for a good sample that the waiting vehicle never sent; after the sim's 1 s idle the
    silence guard held and, in a diverged flight, aborted ("no HEARTBEAT within 3 s")."""
    mission = hover_mission(tmp_path, hover_s=3.0, land=False)
    bad = BadOdometry(seed=7, fraction=0.1)
    bad.KINDS = ("nan", "inf", "range", "quat")
    rate = 25.0   # a lockstep step of 40 ms: a whole number of the sim's 4 ms physics steps
    window = []

    def progress(flight, t_m, x):
        bad.active = 0.1 < t_m < 4.0
        if bad.active:
            window.append(t_m)

    with ProxiedSim(lockstep=True, step_s=1.0 / rate, params=SAFE, seed=7) as sim:
        sim.proxy.mutate_down = bad
        s = fly_mission(sim, mission, tmp_path, progress=progress, interface="attitude_rate", rate_hz=rate,
                        lockstep=True, end_action="hold")
    assert s["result"] == "completed", s["result"]
    refused = sum(bad.done.values())
    assert refused >= 4 and s["link"]["bad_telemetry"] == refused, (bad.done, s["link"])
    assert not events(s, "no setpoint sent for") and not events(s, "telemetry stale"), s["events"]
    assert s["held_after_silence"] == 0 and s["guard"]["silent"] == 0, s["guard"]
    # the refused steps were answered in step: mission ticks 1 / RATE_HZ apart, none skipped
    gaps = np.diff(window)
    assert len(window) > 0.9 * 3.9 * rate and np.max(gaps) < 1.5 / rate, (len(window), np.max(gaps))
    assert s["rmse_pos_m"] < 0.05


# ---------------------------------------------------------------- degraded link (item 2)
def degraded_flight(tmp_path, loss, jitter_s=0.0, reorder=0.0, dup=0.0, seed=3, mission=None, rate=RATE_HZ,
                    land=False):
    mission = mission or hover_mission(tmp_path, hover_s=2.5, land=False)
    with ProxiedSim(lockstep=False, params=SAFE, seed=seed) as sim:
        sim.proxy.set_degraded(loss=loss, jitter_s=jitter_s, reorder=reorder, dup=dup)
        # unsafe_params: warn: at 20 % loss a parameter read fails all 3 tries with p ~ 5 %; the default
        # (refuse) then rightly refuses to start (tests/test_daemon_px4.py); these tests are about the flight
        s = fly_mission(sim, mission, tmp_path, interface="attitude_rate", rate_hz=rate,
                        end_action="land" if land else "hold", unsafe_params="warn")
        failsafes = sum(1 for _, m in sim.proxy.down("STATUSTEXT") if "offboard lost" in m.text)
        s["_statustext"] = [(round(t, 3), m.text) for t, m in sim.proxy.down("STATUSTEXT")]
        return s, failsafes, dict(sim.proxy.counts)


def test_20_percent_loss_no_failsafe_at_20hz(tmp_path):
    s, failsafes, counts = degraded_flight(tmp_path, 0.20)
    assert s["result"] == "completed", s["result"]
    assert failsafes == 0, (s["_statustext"], [(e["t_s"], e["text"]) for e in s["events"]])
    n = counts["up"]["rx"]   # the proxy's draws are binomial: within 4 sigma of 20 % (n ~ 270: 0.10-0.30)
    assert abs(counts["up"]["lost"] / n - 0.20) <= 4.0 * math.sqrt(0.2 * 0.8 / n), counts["up"]
    assert s["rmse_pos_m"] < 0.1
    print("20 % loss:", s["rmse_pos_m"], counts)


def test_lost_hand_over_command_does_not_trip_the_offboard_failsafe(tmp_path):
    """The first hand-over DO_SET_MODE (Hold) at the end of the mission is dropped (the degraded-link
    runs hit this at 20 % loss): the daemon keeps the offboard signal alive with the guard's hover
    command until its retry is accepted, so the vehicle never declares offboard lost (fix 3)."""
    from faultproxy import mavlink
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    dropped = []

    def drop_first_land(data):
        if dropped:
            return False
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_LONG" and m.command == 176 and int(m.param2) == 4 and int(m.param3) == 3:
                dropped.append(m)
                return True
        return False

    mission = hover_mission(tmp_path, hover_s=1.0, land=False)
    with ProxiedSim(lockstep=False, params=SAFE) as sim:
        sim.proxy.drop_up_if = drop_first_land
        s = fly_mission(sim, mission, tmp_path, interface="attitude_rate", rate_hz=RATE_HZ, end_action="hold")
        texts = [m.text for _, m in sim.proxy.down("STATUSTEXT")]
    assert dropped
    assert s["result"] == "completed", s["result"]
    assert not [t for t in texts if "offboard lost" in t], texts
    assert events(s, "DO_SET_MODE AUTO.LOITER: ACCEPTED")


@pytest.mark.exclusive  # real time, asserts overruns
def test_vehicle_keeps_odometry_at_30_hz_when_the_rate_request_is_lost(tmp_path):
    """The daemon asks for ODOMETRY at max(50, 2 x rate) Hz; here the proxy drops every such
    SET_MESSAGE_INTERVAL, so the vehicle keeps PX4's onboard 30 Hz (as a PX4 whose MAV_x_RATE budget
    is spent would). At 50 Hz control the flight is still on time and tracks: no stale episode."""
    from faultproxy import mavlink
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    dropped = []

    def drop_odometry_rate(data):
        for m in parser.parse_buffer(data) or []:
            if (m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
                    and int(m.param1) == mavlink.MAVLINK_MSG_ID_ODOMETRY):
                dropped.append(m.param2)
                return True
        return False

    mission = hover_mission(tmp_path, hover_s=3.0, land=False)
    with ProxiedSim(lockstep=False, params=SAFE) as sim:
        sim.proxy.drop_up_if = drop_odometry_rate
        s = fly_mission(sim, mission, tmp_path, interface="attitude_rate", rate_hz=50.0, end_action="hold")
    assert dropped and dropped[0] == pytest.approx(1e6 / 100.0)  # asked for 100 Hz (2 x 50)
    assert s["result"] == "completed", s["result"]
    from faultproxy import odometry_hz
    hz = odometry_hz(s["tlog"])  # the whole run
    assert hz == pytest.approx(30.0, rel=0.03), hz
    assert not events(s, "telemetry stale")
    assert s["overruns"] <= 2 and abs(s["ticks"] - 50.0 * s["duration_s"]) <= 3
    assert s["rmse_pos_m"] < 0.05
    print("odometry", round(hz, 2), "Hz; rmse", s["rmse_pos_m"], "latency p99", s["latency_ms_p99"])
