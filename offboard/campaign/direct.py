"""Direct mode: one flight with sim_bridge's truth and autopilot stepped in this process, no sockets.

A campaign flight is the daemon's lockstep flight on an in-process vehicle: the daemon's own pieces
(``offboard/flight/``) fly it, in the daemon's order. ``VehiclePreflight`` (its gates and texts,
the thrust-scale prior from MPC_THR_HOVER), ``TickLogic`` (``EstimateWatch``, ``CommandStage``
with the MPC step and the interface's ground rule, ``DecisionCore`` with the guard, what the MPC
learns was applied, ``MPC.rate_target`` for attitude_rate), ``EstimatorFeed`` (every ODOMETRY
fused at arrival with its time stamp and the landed state, from the mission's first tick on) and
the senders (``send_command``, ``send_hover``, ``send_idle``, ``ground_input``) read and fill the
link's own ``Telemetry`` record. ``_DirectLink`` fills it as the link's message handlers do, after
each lockstep step: HEARTBEAT, EXTENDED_SYS_STATE and ESTIMATOR_STATUS at the sim's stream rates,
then ODOMETRY (built from the sim's fields rounded to float32, decoded by the daemon's
``state_from_odometry``; covariance diagonals and reset_counter as sim-bridge sends them). The
senders' messages cross an emulated wire: encoded by the daemon's encoders' rules, rounded to
float32 and decoded as the sim's handlers decode them. Its clock is sim time. So direct and wire
mode differ only by float32 rounding and what lockstep timing leaves to the wall clock
(docs/campaigns.md, "Parity").

The baseline (``px4_position``) is what a PX4 user flies without this project: the autopilot's own
cascaded position controller fed with position, velocity and acceleration setpoints of the same
reference, one per control tick.

Actuation delay is the sim's own (``physics.actuation_delay_s``: the autopilot's setpoint FIFO, in
both modes). Packet loss: each tick the state sample is lost with probability p (the controller
skips the tick; at most 3 in a row, as the wire's relay) and, independently, the setpoint (the
vehicle keeps the previous one), from the flight's own generator.
A setpoint the daemon's encoder refuses is not sent and the vehicle keeps the previous one (real-
time behaviour; the daemon in lockstep would wait for a step that never comes and abort).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from offboard.campaign.metrics import Trace
from offboard.control.ground import touchdown_time_s
from offboard.flight.checks import VehiclePreflight
from offboard.flight.command import CommandStage, FaultInjector
from offboard.flight.core import SENDING, DecisionCore
from offboard.flight.errors import FlightAborted, PreflightRefused
from offboard.flight.estimation import EstimateWatch, EstimatorFeed
from offboard.flight.records import FlightStats
from offboard.flight.senders import ActuatorSender, RateThrustSender
from offboard.flight.start import MissionOrigin
from offboard.flight.tick import TickLogic
from offboard.guard import Action, Guard
from offboard.link import px4
from offboard.link.connection import LinkError, Telemetry, _max_variance
from offboard.link.setpoints import (RateThrustSetpoint, SetpointError, actuator_from_u,
                                     rate_thrust_from_plan)
from offboard.link.telemetry import SINGULAR_COS_PITCH, TelemetryError, state_from_odometry
from offboard.model import frames, mixer

MAV_FRAME_LOCAL_NED = 1
MAV_LANDED_STATE_ON_GROUND = 1


class _Odometry:
    """The fields of one ODOMETRY message as the daemon reads them (float32 on the wire)."""
    __slots__ = ("frame_id", "child_frame_id", "x", "y", "z", "q", "vx", "vy", "vz",
                 "rollspeed", "pitchspeed", "yawspeed", "time_usec")


def _f32(values) -> list:
    return np.asarray(values, dtype=np.float32).astype(np.float64).tolist()


def odometry_state(o: dict, t_s: float):
    """sim measurement (``SimBridge.obs`` = ``DirectSim.measure``) -> ODOMETRY as the sim sends it
    (PX4 v1.14+: frame and child frame LOCAL_NED, velocity in NED) -> (paper state as the daemon
    decodes it, time_usec)."""
    f = _f32(np.concatenate([o["position_ned_m"], o["quat_ned"], o["velocity_ned_m_s"], o["body_rate_frd_rad_s"]]))
    m = _Odometry()
    m.frame_id, m.child_frame_id = MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_NED
    m.x, m.y, m.z = f[0:3]
    m.q = f[3:7]
    m.vx, m.vy, m.vz = f[7:10]
    m.rollspeed, m.pitchspeed, m.yawspeed = f[10:13]
    m.time_usec = int(round(t_s * 1e6))
    return state_from_odometry(m), m.time_usec


@dataclass
class DirectOutcome:
    result: str
    failsafe: bool
    trace: Trace
    events: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    flown_s: float = 0.0
    estimates: dict = field(default_factory=dict)   # EstimatorFeed.summary(): the final estimates


def max_consecutive_lost(period_s: float) -> int:
    """State samples lost in a row at most: the daemon refuses ODOMETRY whose time jumps more than
    0.5 s ahead (connection.VehicleLink.max_time_jump_s), so a run of losses stays below 0.45 s."""
    return max(0, int(0.45 / period_s + 1e-9) - 1)


def _wire_param(P, name: str) -> float:
    """A parameter of the sim's store (``sim_bridge.autopilot.Params``) as the daemon reads it
    (PARAM_VALUE: float32, INT32 bytewise); LinkError, the daemon's text, when the vehicle does not
    serve it (the read times out)."""
    if name not in P.values:
        raise LinkError(f"parameter {name} not answered after 2 requests")
    v = P.values[name]
    return float(int(v)) if P.types.get(name) == "i" else float(np.float32(v))


class _OdometryMessage:
    """What ``EstimatorFeed.on_message`` reads of an ODOMETRY: type, stamp, covariances (float32)."""
    __slots__ = ("time_usec", "pose_covariance", "velocity_covariance")

    def get_type(self) -> str:
        return "ODOMETRY"


class _ParamLink:
    """The vehicle's answers to the daemon's preflight reads (``VehiclePreflight``): AUTOPILOT_VERSION,
    parameters as PARAM_VALUE delivers them; its ``tel`` is the link's ``Telemetry`` record."""
    vehicle_sysid = vehicle_compid = 1
    url = "direct"
    tlog = None
    closed = False

    def __init__(self, params, px4_version_tuple):
        self.params = params
        self.sw = px4.encode_flight_sw_version(px4_version_tuple)
        self.tel = Telemetry()
        self.tel.mav_type = int(params.values["MAV_TYPE"])
        self.tel.x = np.zeros(12)
        self.on_message = None

    def wait_vehicle(self, timeout_s: float) -> None:
        pass

    def read_autopilot_version(self, timeout_s=1.0, retries=3, keep_alive=None) -> int:
        return self.sw

    def read_param(self, name: str, timeout_s=1.0, retries=3, keep_alive=None) -> float:
        return _wire_param(self.params, name)

    def raise_if_closed(self) -> None:
        pass

    def request_interval(self, msg_id: int, rate_hz: float) -> None:
        pass


class _DirectLink(_ParamLink):
    """The link the daemon's pieces read, served by the in-process vehicle (module docstring), and
    the emulated wire's losses: while armed in OFFBOARD each state sample (at most
    ``max_consecutive_states`` in a row) and each setpoint is lost with probability ``loss``."""

    STREAMS = ("HEARTBEAT", "EXTENDED_SYS_STATE", "ESTIMATOR_STATUS")   # in sim-bridge's order

    def __init__(self, sim, loss: float, rng, max_consecutive_states: int, observe):
        from sim_bridge.config import DEFAULT_STREAMS_HZ
        from sim_bridge.streams import STEP_STREAMS, Stream, next_due_s, steps_before_due
        from sim_bridge.telemetry import STREAMED
        super().__init__(sim.autopilot.params, sim.cfg.px4_version_tuple)
        self.sim = sim
        self.observe = observe          # () -> (paper state, time_usec): the daemon's decoding
        self.loss = float(loss)
        self.rng = rng
        self.max_consecutive_states = int(max_consecutive_states)
        self._consecutive = 0
        self.step_end_usec = -1         # time stamp of the newest step-end state delivered
        self.lost_up = 0
        self.lost_down = 0
        self.lossy = False              # losses apply while tracking (armed in OFFBOARD) ...
        self.lossy_from_heartbeat = True  # ... from the HEARTBEAT that shows it, as the relay decides
        rates = {**DEFAULT_STREAMS_HZ, **sim.cfg.streams_hz}
        self._streams = [Stream(n, 0, float(rates[n]), None) for n in STREAMED if n in self.STREAMS]
        # sim-bridge's step streams, which it also sends inside a step longer than their interval
        self._step_streams = [Stream(n, 0, float(rates[n]), None) for n in STEP_STREAMS]
        self._next_due_s, self._steps_before_due = next_due_s, steps_before_due   # the bridge's schedule
        self._msg = _OdometryMessage()
        self._var_key = None            # the estimator's validity the covariances were built for
        self._var_static = sim.estimator.cfg.invalid_at_s is None   # variances depend on it only
        self._inside = []               # ODOMETRY measured inside the current step (``step``)
        self._cov = None
        self.tel.x = None
        self.receive()                  # the first streams, at start
        self._step_ended()

    def _step_ended(self) -> None:
        """sim-bridge's step end: every step stream sent, each next due one interval later."""
        for st in self._step_streams:
            st.sent_at_step_end(self.sim.t_s)

    def step(self, n_steps: int) -> None:
        """One lockstep step of n physics steps, as sim-bridge runs it (``SimBridge._drive_lockstep``):
        where a step stream falls due inside the step, the sim's state of that physics step is
        measured (its noise drawn) and an ODOMETRY kept for ``receive``, which delivers it with the
        step's end (the bridge sends a step's messages in one datagram; a lost step loses them all)."""
        sim = self.sim
        dt = sim.dt_s
        left = n_steps
        while left > 0:
            k = self._steps_before_due(self._next_due_s(self._step_streams), sim.t_s, dt, left)
            if k == 0:
                break
            sim.advance(k)
            left -= k
            due = [st.name for st in self._step_streams if st.update(sim.t_s)]
            if "ODOMETRY" in due:
                self._inside.append(self._measure())
            elif due:
                sim.noise()   # the bridge's builders measured this step's state
        sim.advance(left)
        self._step_ended()

    def clock(self) -> float:
        return self.sim.t_s

    def send(self, make) -> None:
        """make(t_s) -> sim Setpoint (decoded at arrival, stamped with the arrival time); None: the
        sim's handler drops the message."""
        if self.lossy and self.loss > 0.0 and self.rng.random() < self.loss:
            self.lost_up += 1
            return
        if make is not None:
            self.sim.setpoint(make(self.sim.t_s))

    def state_lost(self) -> bool:
        """This step's state sample lost?"""
        if self.lossy and self.loss > 0.0 and self._consecutive < self.max_consecutive_states \
                and self.rng.random() < self.loss:
            self._consecutive += 1
            self.lost_down += 1
            return True
        self._consecutive = 0
        return False

    def receive(self) -> bool:
        """This step's messages, as the link handles them (the bridge's datagram order): the states
        sent inside the step, the streams due, then the step's ODOMETRY (False: lost on the wire, the
        states inside it too). Raises TelemetryError when the daemon would refuse the state."""
        sim, tel = self.sim, self.tel
        now = sim.t_s
        due = [s.name for s in self._streams if s.update(now)]
        A = sim.autopilot
        if "HEARTBEAT" in due and self.lossy_from_heartbeat:   # the relay reads it before the state
            self.lossy = int(A.mode) == px4.OFFBOARD and A.armed
        lost = self.state_lost()
        inside, self._inside = self._inside, []
        if not lost:
            for sample in inside:
                self._deliver(*sample)
        for name in due:
            if name == "HEARTBEAT":
                tel.heartbeat_s = now
                tel.custom_mode = int(A.mode)
                tel.base_mode = px4.MAV_MODE_FLAG_SAFETY_ARMED if A.armed else 0
            elif name == "EXTENDED_SYS_STATE":
                tel.landed_state = sim.autopilot.landed_state()
            else:
                tel.estimator_flags = sim.estimator.flags(now)
                tel.estimator_status_s = now
        if lost:
            sim.noise()   # the sim drew this step's noise all the same
            return False
        self._deliver(*self._measure())
        self.step_end_usec = self.tel.x_time_usec
        return True

    def _measure(self) -> tuple:
        """ODOMETRY of the sim's current step as sim-bridge builds it: (state, time_usec,
        reset_counter, covariances) (the state copied: the fast path fills one buffer)."""
        sim = self.sim
        now = sim.t_s
        x, usec = self.observe()
        valid = self._var_static or sim.estimator.valid(now)
        if valid is not self._var_key:   # sim-bridge's ODOMETRY covariances (float32 on the wire)
            self._var_key = valid
            var = sim.estimator.variances(now)
            pc = [math.nan] * 21
            vc = [math.nan] * 21
            for i, v in zip((0, 6, 11, 15, 18, 20), var["position"] + var["orientation"]):
                pc[i] = float(np.float32(v))
            for i, v in zip((0, 6, 11), var["velocity"]):
                vc[i] = float(np.float32(v))
            self._cov = (pc, vc, _max_variance(pc, (0, 6, 11)), _max_variance(vc, (0, 6, 11)))
        return np.array(x, dtype=float), usec, sim.estimator.reset_counter, self._cov

    def _deliver(self, x, usec, reset_counter, cov) -> None:
        """One ODOMETRY into the link's record and its message hook, at its arrival (now)."""
        tel = self.tel
        tel.x = x
        tel.x_time_usec = usec
        tel.x_received_s = self.sim.t_s
        tel.x_reset_counter = reset_counter
        m = self._msg
        m.pose_covariance, m.velocity_covariance = cov[0], cov[1]
        tel.x_position_var_m2 = cov[2]
        tel.x_velocity_var_m2_s2 = cov[3]
        if self.on_message is not None:
            m.time_usec = usec
            self.on_message(m)


# The daemon's GF_ACTION read (offboard/flight/checks.py: 2 requests, 0.5 s each) waits
# this long against a vehicle that does not serve the parameter (a sim file without it).
DAEMON_UNANSWERED_READ_S = 2 * 0.5


def preflight_periods(params, period_s: float) -> int:
    """Lockstep periods the daemon's preflight advances the vehicle (its keep-alive: one idle
    setpoint at the first wait, then one per period of wall time while a read waits). Nominal: a
    loaded machine can make the wire's count differ by one."""
    waits = DAEMON_UNANSWERED_READ_S if "GF_ACTION" not in params.values else 0.0
    return 1 + int(math.floor(waits / period_s - 1e-9))


def preflight_gates(params, sim_cfg, daemon_cfg, model, interface: str) -> None:
    """The daemon's preflight gates that do not depend on the vehicle's state (``VehiclePreflight``:
    AUTOPILOT_VERSION against the interface, HEARTBEAT.type, MAV_FWDEXTSP, COM_OF_LOSS_T /
    COM_OBL_RC_ACT, GF_ACTION, the rotor geometry, MPC_THR_HOVER) against the sim's parameter store
    ``params`` and config. Raises PreflightRefused (``line``: the daemon's text)."""
    link = _ParamLink(params, sim_cfg.px4_version_tuple)
    cfg = daemon_cfg.with_(interface=interface, lockstep=True)
    checks = VehiclePreflight(link, cfg, model, None, None, None, lambda: None, lambda text, level=0: None)
    checks.vehicle_gates()
    checks.parameter_gates()


# ---------------------------------------------------------------------------------------- senders
class _ActuatorWire(ActuatorSender):
    """The daemon's actuator sender; its message crosses the emulated wire."""

    def __init__(self, link, model, truth, stats, event, Setpoint):
        super().__init__(link, model, stats, event, link.clock)
        self.truth, self.Setpoint = truth, Setpoint

    def _send_u(self, u) -> bool:
        try:
            make = _actuator_sp(u, self.params, self.truth, self.Setpoint)
        except SetpointError as exc:
            self.event(f"setpoint refused by encoder: {exc}", logging.WARNING)
            return False
        self._send(make, u)
        return True


class _RatesWire(RateThrustSender):
    """The daemon's attitude-rate sender; its message crosses the emulated wire (``fast``: the
    compiled encoding, ``offboard/campaign/fastpath.py``)."""

    def __init__(self, link, model, stats, event, Setpoint, fast: bool):
        super().__init__(link, model, stats, event, link.clock)
        self.Setpoint = Setpoint
        self.fast = fast
        self._buf = np.zeros(4)
        if fast:
            from offboard.campaign.fastpath import rates_setpoint_fast
            self._rates_fast = rates_setpoint_fast

    def send_command(self, u, plan_target) -> bool:
        x_target = plan_target()   # the plan ahead by the rate lag (MPC.rate_target)
        Setpoint = self.Setpoint
        if self.fast and self._rates_fast(x_target, u, self.params.u_max, self._buf):
            b = self._buf
            rates, th01 = (float(b[0]), float(b[1]), float(b[2])), float(b[3])
            make = lambda t: Setpoint("rates", t, thrust_01=th01, rates_paper_rad_s=rates)  # noqa: E731
        else:
            try:
                make = _rates_sp(rate_thrust_from_plan(x_target, u, self.params), Setpoint)
            except SetpointError as exc:
                self.event(f"setpoint refused by encoder: {exc}", logging.WARNING)
                return False
        self._send(make, u)
        return True

    def _send_rates(self, rates_frd, thrust_01) -> bool:
        try:
            make = _rates_sp(RateThrustSetpoint(tuple(float(v) for v in rates_frd), thrust_01), self.Setpoint)
        except SetpointError as exc:
            self.event(f"hover setpoint refused: {exc}", logging.WARNING)
            return False
        self._send(make)
        return True


# ---------------------------------------------------------------------------------------- setpoint decoding
# (what sim_bridge.endpoint's handlers build from the message fields)
def _actuator_sp(u, model, truth, Setpoint):
    sp = actuator_from_u(u, model)
    sp.check()
    c = _f32(sp.controls_frd_norm)
    if max(abs(v) for v in c[0:3]) > 1.0 + 1e-6 or not -1e-6 <= c[3] <= 1.0 + 1e-6:
        return None
    rpy = frames.body_frd_to_paper(c[0:3])
    ut = mixer.u_from_normalized((rpy[0], rpy[1], rpy[2], c[3]), truth)
    return lambda t: Setpoint("actuator", t, u=tuple(ut))


def _rates_sp(sp: RateThrustSetpoint, Setpoint):
    sp.check()
    f = _f32(list(sp.body_rate_frd_rad_s) + [sp.thrust_norm])
    if not 0.0 <= f[3] <= 1.0:
        return None
    rates = tuple(frames.body_frd_to_paper(f[0:3]))
    return lambda t: Setpoint("rates", t, thrust_01=float(f[3]), rates_paper_rad_s=rates)


def _position_sp(p_paper, v_paper, a_paper, Setpoint):
    f = _f32(np.concatenate([frames.world_paper_to_ned(p_paper), frames.world_paper_to_ned(v_paper),
                             frames.world_paper_to_ned(a_paper), [0.0]]))
    pos = tuple(frames.world_ned_to_paper(f[0:3]))
    vel = tuple(frames.world_ned_to_paper(f[3:6]))
    acc = tuple(frames.world_ned_to_paper(f[6:9]))
    yaw = float(frames.euler_ned_to_paper((0.0, 0.0, f[9]))[2])
    return lambda t: Setpoint("position", t, position_paper_m=pos, velocity_paper_m_s=vel,
                              accel_paper_m_s2=acc, yaw_paper_rad=yaw, yaw_rate_paper_rad_s=None)



def fly_direct(sim_cfg, ctrl_spec, model, daemon_cfg, reference, duration_s: float, fence,
               baseline_refs=None, loss: float = 0.0, loss_rng=None,
               fast: bool = True, mpc_factory=None, start_ned_m=None) -> DirectOutcome:
    """Fly one flight. ``reference``: the controller's TabulatedReference (already translated by
    the start offset); ``baseline_refs``: (t_s, p, v, a) arrays for px4_position; ``fence``: the
    mission's geofence (translated). ``fast``: the compiled paths where they apply (the sim's
    kernel, telemetry decoding, setpoint encoding, guard); False runs the Python objects only."""
    from sim_bridge.autopilot import Mode, Setpoint
    from sim_bridge.direct import DirectSim

    sim = DirectSim(sim_cfg, fast=fast)
    truth = sim.vehicle.params
    n_period = int(round(sim_cfg.physics.rate_hz / ctrl_spec.rate_hz))
    period_s = 1.0 / ctrl_spec.rate_hz
    est = sim.estimator   # the telemetry's frame is its local frame (origin offset, resets)
    baseline = ctrl_spec.type == "px4_position"
    interface = ctrl_spec.interface
    trace = Trace(int(duration_s * ctrl_spec.rate_hz) + 2)
    events = []
    counts = {"hover": 0, "solver_failures": 0, "refused": 0}
    state = {"mission_start_s": math.nan}

    if fast:
        from offboard.campaign.fastpath import ODO_OK, odometry_state_fast
        x_buf = np.zeros(12)
    fast_odometry = fast and sim.telemetry_is_truth

    def observe():
        if fast_odometry and odometry_state_fast(sim.vehicle.x, sim.noise(), x_buf, SINGULAR_COS_PITCH) == ODO_OK:
            return x_buf.copy(), int(round(sim.t_s * 1e6))
        return odometry_state(sim.measure(), sim.t_s)   # the daemon's own code (and its errors)

    def event(text: str, level=logging.INFO) -> None:
        events.append((round(sim.t_s, 4), text))

    try:
        link = _DirectLink(sim, loss, loss_rng, max_consecutive_lost(period_s), observe)
    except TelemetryError as exc:
        return DirectOutcome(f"aborted: no valid state: {exc}", False, trace, events + sim.messages, counts, sim.t_s)
    tel = link.tel

    def outcome(result: str, failsafe: bool = False, estimates=None) -> DirectOutcome:
        counts.update(setpoints_lost=link.lost_up, states_lost=link.lost_down, kernel_steps=sim.kernel_steps,
                      python_steps=sim.python_steps, vehicle_failsafes=sim.autopilot.failsafe_count,
                      mission_start_s=state["mission_start_s"])
        return DirectOutcome(result, failsafe, trace, events + sim.messages, counts, sim.t_s, estimates or {})

    truth_frame = sim.telemetry_is_truth   # no origin offset, no reset: the truth's frame

    def truth_local():
        """The truth in the telemetry's frame (what rmse_true_pos_m compares with the reference)."""
        x = sim.vehicle.x
        if truth_frame or not np.any(est.offset_ned_m):
            return x
        xt = np.array(x, dtype=float)
        xt[0:3] += frames.world_ned_to_paper(est.offset_ned_m)
        return xt

    def period() -> bool:
        """One lockstep step: the physics (with the states sent inside it), then the step's
        messages; False: the state was lost."""
        link.step(n_period)
        return link.receive()

    if baseline:
        return _fly_baseline(sim, link, baseline_refs, duration_s, ctrl_spec.rate_hz, daemon_cfg, n_period, observe,
                             truth_local, trace, outcome, state, Mode, Setpoint)

    # ---- the daemon's Flight, piece by piece (offboard/daemon.py: __init__, preflight, take_offboard, track)
    cfg = daemon_cfg.with_(interface=interface, lockstep=True, rate_hz=ctrl_spec.rate_hz)
    # no MPC.warm_up (the daemon's compiles and resets): the worker's warm-up compiled the kernels,
    # and a fresh MPC flies as a warmed-up one (tests/test_campaign_direct.py)
    mpc = mpc_factory(reference)
    if fast and mpc.rate_lag is not None:
        from offboard.campaign.fastpath import FastRateLag
        mpc.rate_lag = FastRateLag(mpc.rate_lag.config)
    stats = FlightStats()
    if fast:
        from offboard.campaign.fastpath import FastGuard
        guard = FastGuard(cfg.guard, model, fence)
    else:
        guard = Guard(cfg.guard, model, fence)
    if interface == "actuator":
        sender = _ActuatorWire(link, model, truth, stats, event, Setpoint)
    else:
        sender = _RatesWire(link, model, stats, event, Setpoint, fast)
    checks = VehiclePreflight(link, cfg, model, guard, mpc.estimator, start_ned_m, lambda: None, event)
    core = DecisionCore(guard, cfg.guard.stale_state_s, stats)
    watch = EstimateWatch(link, mpc, cfg.guard, event)
    feed = EstimatorFeed(link, mpc, watch, True, mpc.config.estimation.use_odometry_covariance, guard, event)
    command = CommandStage(mpc, sender, feed, stats, event)
    faults = FaultInjector(cfg.testing, stats, time.sleep)
    logic = TickLogic(watch, command, faults, core, sender, guard, feed, mpc, cfg.guard.stale_state_s,
                      period_s, event)

    def finish(result: str, failsafe: bool = False) -> DirectOutcome:
        link.on_message = None
        counts.update(hover=guard.counts["hover"], solver_failures=stats.solver_failures)
        return outcome(result, failsafe, feed.summary())

    try:
        checks.run()
    except FlightAborted as exc:   # PreflightRefused: "preflight refused: ..."; the start or the fence
        return finish(f"aborted: {exc}")
    finally:
        core.loss_t_s = checks.loss_t_s

    used = {"usec": -1}   # the newest state a setpoint answered (StateFeed.mark_used)

    def idle_period() -> None:
        used["usec"] = tel.x_time_usec
        sender.send_idle(tel.x)
        period()

    # the daemon's keep-alive during its preflight reads: one idle setpoint at the first, then one
    # per period of wall time while a read waits (GF_ACTION, when the sim file does not serve it)
    for _ in range(preflight_periods(sim.autopilot.params, period_s)):
        idle_period()
    for _ in range(int(math.ceil(cfg.prestream_s * cfg.rate_hz))):   # take_offboard's prestream
        idle_period()

    def confirm(what, shown) -> str | None:
        """The daemon's wait (offboard/flight/engage.py) for the 1 Hz HEARTBEAT that shows a change
        (PX4 sends no extra one): one idle setpoint per state, at most 2 s of vehicle time."""
        t_wait = sim.t_s
        while not shown():
            if sim.t_s - t_wait >= 2.0:   # the daemon's keep-alive stops; its 3 s wait times out
                return f"aborted: timed out after 3.0 s waiting for HEARTBEAT showing {what}"
            idle_period()
        return None

    res = sim.set_mode(Mode.OFFBOARD)
    if res != 0:
        return finish(f"aborted: OFFBOARD refused: {px4.result_name(res)}")
    why = confirm("OFFBOARD", lambda: tel.custom_mode == px4.OFFBOARD)
    if why:
        return finish(why)
    if cfg.arm and not sim.autopilot.armed:
        res = sim.arm(True)
        if res != 0:
            return finish(f"aborted: arming refused: {px4.result_name(res)}")
        why = confirm("armed", lambda: tel.armed)
        if why:
            return finish(why)
    touchdown_s = touchdown_time_s(reference, duration_s)   # a landing's end: rotors idle
    origin = None
    xw = np.zeros((2, 12))
    uw = np.zeros((1, 4))
    try:
        while True:
            if link.step_end_usec <= used["usec"]:   # the step's state was lost: the vehicle flies on (the relay advances it)
                period()
                continue
            if tel.custom_mode != px4.OFFBOARD:
                return finish(f"aborted: vehicle left OFFBOARD (now {tel.mode}); not fighting it", True)
            x = tel.x
            now = tel.x_time_usec * 1e-6
            if origin is None:
                origin = MissionOrigin.at_first_tick(now, x)
                feed.origin = origin
                command.arm_touchdown(touchdown_s if tel.on_ground else None)
                state["mission_start_s"] = now
                if mpc.estimator is not None:   # every ODOMETRY sample feeds the estimator
                    link.on_message = feed.on_message
            t_m = origin.mission_time_s(now)
            if t_m > duration_s + 1e-9:
                break
            stats.ticks += 1
            clock = sim.t_s
            d, x, u, r = logic.decide(x, 0.0, True, now, t_m, clock, origin.z0_m, link.clock, tel)
            try:
                logic.act(d.action, x, u, r, t_m)
            except FlightAborted as exc:
                return finish(f"aborted: {exc}", d.action is Action.FALLBACK)
            if d.action in SENDING:
                core.sent(clock)
            used["usec"] = tel.x_time_usec
            reference.fill(t_m, 0.0, xw, uw)   # = reference.at(t_m)
            trace.add(t_m, x, xw[0], u, truth_local())
            period()
    except FlightAborted as exc:   # the decision core's abort
        return finish(f"aborted: {exc}")
    except TelemetryError as exc:
        trace.bad_state = True
        return finish(f"aborted: telemetry refused: {exc}")
    return finish("completed")


def _fly_baseline(sim, link, refs, duration_s, rate_hz, daemon_cfg, n_period, observe, truth_local, trace,
                  outcome, state, Mode, Setpoint) -> DirectOutcome:
    """px4_position: prestream, OFFBOARD, arm, then per tick the reference's position, velocity and
    acceleration (not the daemon: no preflight, no HEARTBEAT waits)."""
    t, p, v, a = refs
    period_s = 1.0 / rate_hz
    link.lossy_from_heartbeat = False
    try:
        for _ in range(int(math.ceil(daemon_cfg.prestream_s * rate_hz))):
            observe()
            link.send(_position_sp(p[0], np.zeros(3), np.zeros(3), Setpoint))
            sim.advance(n_period)
        res = sim.set_mode(Mode.OFFBOARD)
        if res != 0:
            return outcome(f"aborted: OFFBOARD refused: {px4.result_name(res)}")
        if daemon_cfg.arm and not sim.autopilot.armed:
            res = sim.arm(True)
            if res != 0:
                return outcome(f"aborted: arming refused: {px4.result_name(res)}")
        link.lossy = True
        t0 = None
        while True:
            A = sim.autopilot
            if A.mode != Mode.OFFBOARD:
                return outcome(f"aborted: vehicle left OFFBOARD (now {px4.mode_name(int(A.mode))})", True)
            if link.state_lost():   # the controller never sees this state (the sim drew its noise all the same)
                sim.noise()
                sim.advance(n_period)
                continue
            x, usec = observe()
            now = usec * 1e-6
            if t0 is None:
                t0 = now
                state["mission_start_s"] = now
            t_m = now - t0
            if t_m > duration_s + 1e-9:
                return outcome("completed")
            k = min(int(round(t_m / period_s)), len(t) - 1)
            link.send(_position_sp(p[k], v[k], a[k], Setpoint))
            trace.add(t_m, x, np.concatenate([p[k], v[k]]), None, truth_local())
            sim.advance(n_period)
    except TelemetryError as exc:
        trace.bad_state = True
        return outcome(f"aborted: telemetry refused: {exc}")


def warm_up() -> float:
    """Compile (or load from the numba cache) every kernel a direct flight reaches; returns seconds."""
    t0 = time.perf_counter()
    from offboard.campaign import fastpath
    from sim_bridge.direct import self_check
    fastpath.warm_up()
    ok, why = self_check()
    if not ok:
        logging.getLogger("offboard.campaign").warning(
            "direct mode: the compiled stepping is off (%s); flights run through sim_bridge's Python objects", why)
    from sim_bridge.config import SimConfig
    from sim_bridge.direct import DirectSim
    from sim_bridge.autopilot import Mode, Setpoint
    cfg = SimConfig.load()
    for kind in ("actuator", "rates", "position"):
        s = DirectSim(cfg)
        s.setpoint(Setpoint("rates", 0.0, thrust_01=0.0, rates_paper_rad_s=(0.0, 0.0, 0.0)))
        s.set_mode(Mode.OFFBOARD)
        s.arm(True)
        if kind == "actuator":
            s.setpoint(Setpoint("actuator", s.t_s, u=(4.0, 4.0, 4.0, 4.0)))
        elif kind == "rates":
            s.setpoint(Setpoint("rates", s.t_s, thrust_01=0.6, rates_paper_rad_s=(0.0, 0.0, 0.0)))
        else:
            s.setpoint(Setpoint("position", s.t_s, position_paper_m=(0.0, 0.0, 1.0), velocity_paper_m_s=(0.0, 0.0, 0.0),
                                accel_paper_m_s2=(0.0, 0.0, 0.0), yaw_paper_rad=0.0))
        s.advance(10)
    return time.perf_counter() - t0


__all__ = ["fly_direct", "odometry_state", "preflight_gates", "DirectOutcome", "PreflightRefused", "warm_up"]
