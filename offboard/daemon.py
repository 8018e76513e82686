"""The offboard flight: connect -> preflight -> stream -> OFFBOARD -> arm -> track -> land/hold.

One loop at a fixed rate with a monotonic deadline (real time), or driven by the vehicle's time in
the sim bridge's lockstep mode (one setpoint per telemetry step). Per tick: the newest state from
the link, the MPC (``offboard.control``), the independent guard (``offboard.guard``), one setpoint
built for that state (never a re-sent old one), a log row. Solve time, loop latency (state received
-> setpoint sent) and overruns are measured. The pieces are in ``offboard/flight/``; here: the
daemon's configuration, ``Flight`` (wiring them together), ``fly`` and ``fly_on``.
"""
from __future__ import annotations

import gc
import logging
import signal
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from offboard.config import ConfigError, Section, default_config_dir, load_yaml
from offboard.control.mpc import MPC, ControllerConfig, tabulate_for
from offboard.control.ground import touchdown_time_s
from offboard.flight.checks import VehiclePreflight
from offboard.flight.command import CommandStage, FaultInjector
from offboard.flight.core import SENDING, DecisionCore
from offboard.flight.engage import IdleStream, arm, take_offboard
from offboard.flight.errors import FlightAborted, FlightStopped, PreflightRefused  # noqa: F401 (public here)
from offboard.flight.estimation import EstimateWatch, EstimatorFeed
from offboard.flight.handover import Handover, handover_action, plan_handover
from offboard.flight.records import FlightRecorder, FlightStats, delta, flight_summary, not_started_summary
from offboard.flight.scheduler import TickSchedule, TickWaiter
from offboard.flight.senders import INTERFACES, sender_for
from offboard.flight.start import MissionOrigin
from offboard.flight.state import StateFeed
from offboard.flight.tick import TickLogic
from offboard.guard import Guard, GuardConfig
from offboard.link import px4
from offboard.link.connection import COMMAND_TIMEOUT_S, COMMAND_TRIES, LinkError, VehicleLink
from offboard.link.tlog import TlogWriter
from offboard import preflight as pf
from offboard.model import frames
from offboard.model.params import VehicleParams
from offboard.runlog import RunLog

log = logging.getLogger("offboard")

SAFE_OBL_ACTIONS = pf.SAFE_OBL_ACTIONS  # COM_OBL_RC_ACT values that work without RC


@dataclass(frozen=True)
class TestingConfig:
    """Fault injection for the reliability tests. All off by default; never enable in flight."""
    solver_nan_fraction: float = 0.0    # ticks whose MPC command is replaced by NaN
    solver_fail_fraction: float = 0.0   # ticks whose solve is reported failed
    stall_at_s: float | None = None     # mission time at which the loop blocks once ...
    stall_s: float = 0.0                # ... for this long
    seed: int = 0

    @property
    def enabled(self) -> bool:
        return self.solver_nan_fraction > 0 or self.solver_fail_fraction > 0

    @classmethod
    def from_section(cls, s: Section) -> "TestingConfig":
        """The defaults are the fields' own (one home); the loader adds the bounds."""
        c = cls(solver_nan_fraction=s.float("solver_nan_fraction", cls.solver_nan_fraction, lo=0.0, hi=1.0),
                solver_fail_fraction=s.float("solver_fail_fraction", cls.solver_fail_fraction, lo=0.0, hi=1.0),
                stall_at_s=s.float("stall_at_s", lo=0.0) if s.has("stall_at_s") else cls.stall_at_s,
                stall_s=s.float("stall_s", cls.stall_s, lo=0.0, hi=60.0),
                seed=s.int("seed", cls.seed, lo=0))
        s.finish()
        if c.solver_nan_fraction + c.solver_fail_fraction > 1.0:
            raise s.error("solver_fail_fraction", "solver_nan_fraction + solver_fail_fraction must be <= 1")
        return c


@dataclass(frozen=True)
class DaemonConfig:
    connect: str = "udpin:127.0.0.1:14540"
    vehicle_sysid: int = 1
    vehicle_compid: int = 1
    source_system: int = 1
    source_component: int = 191
    baud: int = 921600
    signing_key_file: str = ""          # MAVLink 2 signing key file ("" = off); docs/daemon.md
    require_signed: bool = True         # with a key: drop unsigned frames but HEARTBEAT/RADIO_STATUS
    command_timeout_s: float = COMMAND_TIMEOUT_S  # COMMAND_ACK wait before a resend (offboard/link/connection.py)
    command_tries: int = COMMAND_TRIES
    interface: str = INTERFACES[0]      # attitude_rate (offboard/flight/senders.py)
    rate_hz: float = 10.0
    lockstep: bool = False
    arm: bool = True
    prestream_s: float = 1.0
    end_action: str = "land"
    end_timeout_s: float = 60.0
    max_start_offset_m: float = 1.0
    unsafe_params: str = "refuse"       # failsafe parameters unsafe without RC: refuse | warn
    geometry: str = "refuse"            # CA_ROTOR* vs vehicle.yaml's rotor table: refuse | warn
    geometry_tolerance_m: float = 0.02
    connect_timeout_s: float = 15.0
    log_dir: str = "runs"
    plots: bool = True
    guard: GuardConfig = field(default_factory=GuardConfig)
    testing: TestingConfig = field(default_factory=TestingConfig)
    source: str = "(defaults)"

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def with_(self, **kw) -> "DaemonConfig":
        return replace(self, **kw)

    @classmethod
    def from_section(cls, s: Section) -> "DaemonConfig":
        """The defaults are the fields' own (one home); the loader adds keys and bounds."""
        lk = s.section("link")
        ct = s.section("control")
        pf = s.section("preflight")
        lg = s.section("logging")
        c = cls(
            connect=lk.str("connect", cls.connect),
            vehicle_sysid=lk.int("vehicle_sysid", cls.vehicle_sysid, lo=1, hi=255),
            vehicle_compid=lk.int("vehicle_compid", cls.vehicle_compid, lo=0, hi=255),
            source_system=lk.int("source_system", cls.source_system, lo=1, hi=255),
            source_component=lk.int("source_component", cls.source_component, lo=1, hi=255),
            baud=lk.int("baud", cls.baud, lo=1200),
            signing_key_file=_key_path(lk.str("signing_key_file", cls.signing_key_file), s.source),
            require_signed=lk.bool("require_signed", cls.require_signed),
            command_timeout_s=lk.float("command_timeout_s", cls.command_timeout_s, lo=0.05, hi=10.0),
            command_tries=lk.int("command_tries", cls.command_tries, lo=1, hi=50),
            interface=ct.str("interface", cls.interface, choices=INTERFACES),
            rate_hz=ct.float("rate_hz", cls.rate_hz, lo=2.0, hi=500.0),
            lockstep=ct.bool("lockstep", cls.lockstep),
            arm=ct.bool("arm", cls.arm),
            prestream_s=ct.float("prestream_s", cls.prestream_s, lo=0.5, hi=10.0),
            end_action=ct.str("end_action", cls.end_action, choices=("land", "hold")),
            end_timeout_s=ct.float("end_timeout_s", cls.end_timeout_s, lo=1.0),
            max_start_offset_m=ct.float("max_start_offset_m", cls.max_start_offset_m, lo=0.0),
            unsafe_params=pf.str("unsafe_params", cls.unsafe_params, choices=("warn", "refuse")),
            geometry=pf.str("geometry", cls.geometry, choices=("warn", "refuse")),
            geometry_tolerance_m=pf.float("geometry_tolerance_m", cls.geometry_tolerance_m, lo=0.0, lo_open=True),
            connect_timeout_s=pf.float("connect_timeout_s", cls.connect_timeout_s, lo=0.5),
            log_dir=lg.str("dir", cls.log_dir),
            plots=lg.bool("plots", cls.plots),
            guard=GuardConfig.from_section(s.section("guard")),
            testing=TestingConfig.from_section(s.section("testing")),
            source=s.source,
        )
        for sec in (lk, ct, pf, lg):
            sec.finish()
        s.finish()
        return c

    @classmethod
    def load(cls, path: str | Path | None = None) -> "DaemonConfig":
        path = Path(path) if path is not None else default_config_dir() / "daemon.yaml"
        return cls.from_section(Section(load_yaml(path), str(path)))


def _key_path(value: str, source: str) -> str:
    """A relative signing key path is relative to the config file's folder."""
    if not value or Path(value).is_absolute():
        return value
    return str(Path(source).parent / value)


class Flight:
    """One mission flown over one link: connect -> preflight -> stream -> OFFBOARD -> arm -> track ->
    land/hold. ``run()`` returns the summary dict. ``clock()``: wall time (deadlines, wall_s; default
    the link's clock); ``sleep(s)``: the testing stall."""

    def __init__(self, link: VehicleLink, params: VehicleParams, ctrl: ControllerConfig, cfg: DaemonConfig,
                 trajectory, duration_s: float, name: str, runlog: RunLog,
                 progress=None, stop_flag=None, geofence=None, start_ned_m=None, clock=None, sleep=time.sleep,
                 counts_base=None):
        self.link, self.params, self.ctrl, self.cfg = link, params, ctrl, cfg
        self.name = name
        self.duration_s = float(duration_s)
        self.runlog = runlog
        self.progress = progress
        self.stop_flag = stop_flag or (lambda: None)
        self.clock = clock or link.clock
        self.reference = tabulate_for(params, ctrl, trajectory, self.duration_s, extra_knots=2)
        self.mpc = MPC(params, ctrl, self.reference, interface=cfg.interface)
        self.touchdown_s = touchdown_time_s(self.reference, self.duration_s)  # a landing's end: rotors idle
        self.mpc.warm_up()
        # Everything allocated so far (numba, numpy, the reference) lives for the whole flight: move it
        # out of the cyclic collector's reach, so a full collection never scans it during a tick.
        gc.collect()
        gc.freeze()
        self.stats = FlightStats()
        self.guard = Guard(cfg.guard, params, geofence)
        self.start_ned_m = None if start_ned_m is None else np.asarray(start_ned_m, dtype=float)
        self.feed = StateFeed(link, cfg.lockstep)
        self.schedule = TickSchedule(cfg.period_s)
        self.waiter = TickWaiter(link, self.feed, self.schedule, cfg.lockstep, self.clock, self.stats)
        self.sender = sender_for(cfg.interface, link, params, self.stats, self.event, self.now_s)
        self.idle = IdleStream(link, self.feed, self.schedule, cfg.lockstep, self._idle_setpoint)
        self.checks = VehiclePreflight(link, cfg, params, self.guard, self.mpc.estimator, self.start_ned_m,
                                       self.idle.keep_alive, self.event)
        self.preflight_result = self.checks.result  # what preflight read and decided (summary["preflight"])
        self.core = DecisionCore(self.guard, cfg.guard.stale_state_s, self.stats)
        self.watch = EstimateWatch(link, self.mpc, cfg.guard, self.event)
        self.estimator_feed = EstimatorFeed(link, self.mpc, self.watch, cfg.lockstep,
                                            ctrl.estimation.use_odometry_covariance, self.guard, self.event)
        self.command = CommandStage(self.mpc, self.sender, self.estimator_feed, self.stats, self.event)
        self.faults = FaultInjector(cfg.testing, self.stats, sleep)
        self.logic = TickLogic(self.watch, self.command, self.faults, self.core, self.sender, self.guard,
                               self.estimator_feed, self.mpc, cfg.guard.stale_state_s, cfg.period_s, self.event)
        self.recorder = FlightRecorder(runlog, link, self.reference, self.estimator_feed, self.event, self.now_s)
        self.handover = Handover(link, cfg, self.feed, self.schedule, self.sender, self.guard, self.clock, self.event)
        self.origin: MissionOrigin | None = None  # from the mission's first tick
        self._offboard_confirmed = False
        self.result = "not started"
        self.wall_s = self.mission_wall_s = 0.0
        self.rss_mb_start = self.rss_mb_end = None
        # the link may outlive this flight (service mode): report this flight's traffic only, from
        # ``counts_base`` (the link's counts when the run began, e.g. before a placement wait) or now
        self.link_counts0, self.tx0, self.rx0 = counts_base or (dict(link.counts), dict(link.tx_by_type),
                                                                dict(link.rx_by_type))

    @property
    def frame_offset(self) -> np.ndarray:
        """EKF resets so far, as jumps of the estimate (paper frame), taken out of every state."""
        return self.watch.frame_offset

    def now_s(self) -> float:
        """Lockstep: the vehicle's time; real time: the link's monotonic clock."""
        return self.feed.now_s()

    def event(self, text: str, level=logging.INFO) -> None:
        self.stats.events.append({"t_s": round(self.now_s(), 4), "text": text})
        refused = self.preflight_result.get("refused")
        if refused is not None and text.endswith(f"preflight refused: {refused}"):
            level = min(level, logging.INFO)  # the refusal's one line is the CLI's (exit 2), not a second one
        log.log(level, text)

    def _idle_setpoint(self) -> bool:
        """A setpoint for the current state that asks for nothing (zero thrust, level): proof of life
        for the offboard gate. False (nothing sent) when the state is stale."""
        x, age = self.feed.state()
        if x is None or age > self.cfg.guard.stale_state_s:
            return False
        self.feed.mark_used()
        return self.sender.send_idle(x)

    # ---------------------------------------------------------------- phases
    def preflight(self) -> None:
        try:
            self.checks.run()
        finally:
            self.core.loss_t_s = self.checks.loss_t_s

    def take_offboard(self) -> None:
        take_offboard(self.link, self.cfg, self.idle, self.waiter, self.clock, self.event)
        self._offboard_confirmed = True
        if self.cfg.arm and not self.link.tel.armed:
            arm(self.link, self.idle, self.event)

    def track(self) -> None:
        link = self.link
        self.schedule.restart()  # the mission's own tick schedule starts now
        self.origin = None
        while True:
            if self.stop_flag():
                raise FlightStopped(f"stopped by {self.stop_flag()}")
            if self.faults.stall_due(None if self.origin is None else self.origin.mission_time_s(self.now_s())):
                self.event(f"testing: control loop stalled for {self.cfg.testing.stall_s:.2f} s")
                self.faults.stall()
            self.waiter.wait()
            tick_start = link.clock()
            if link.tel.custom_mode != px4.OFFBOARD:
                raise FlightAborted(f"vehicle left OFFBOARD (now {link.tel.mode}); not fighting it")
            x, age = self.feed.state()
            now = self.now_s()
            if self.origin is None:
                self._start_mission(now, x)
            t_m = self.origin.mission_time_s(now)
            if t_m > self.duration_s + 1e-9:
                link.on_message = None
                return
            self.stats.ticks += 1
            fresh = self.feed.fresh()
            if self.cfg.lockstep and x is None:
                continue  # lockstep: the waiter returned on a new step (a refused one too: StateFeed); no state yet
            self._tick(x, age, fresh, now, t_m, tick_start)

    def _start_mission(self, now: float, x) -> None:
        self.origin = MissionOrigin.at_first_tick(now, x)
        self.estimator_feed.origin = self.origin
        self.command.arm_touchdown(self.touchdown_s if self.link.tel.on_ground else None)
        if self.mpc.estimator is not None:  # every ODOMETRY sample feeds the estimator
            self.link.on_message = self.estimator_feed.on_message

    def _tick(self, x, age: float, fresh: bool, now: float, t_m: float, tick_start: float) -> None:
        """One tick: estimate gates -> MPC -> decision -> setpoint (``TickLogic``) -> log row."""
        link = self.link
        d, x, u, r = self.logic.decide(x, age, fresh, now, t_m, tick_start, self.origin.z0_m, link.clock, link.tel)
        sent_action = self.logic.act(d.action, x, u, r, t_m)
        latency_ms = compute_ms = None
        if d.action in SENDING:
            self.feed.mark_used()
            sent = link.clock()
            self.core.sent(sent)
            latency_ms = (sent - link.tel.x_received_s) * 1e3  # state received -> setpoint sent
            compute_ms = (sent - tick_start) * 1e3
            self.stats.last_latency_ms = latency_ms
        elif self.cfg.lockstep:
            # nothing went out: this step is decided; the vehicle flies on by itself (the sim's idle
            # advance), and the next step is the next one to answer (before, the loop re-decided the
            # same step without reading the link: a silent state in lockstep spun forever)
            self.feed.mark_used()
        self.recorder.row("mission", t_m, sent_action, x, u, r, latency_ms, compute_ms)
        self.recorder.check_logs()
        if self.progress is not None:
            self.progress(self, t_m, x)

    def finish(self, aborted: bool, stopped: bool = False) -> None:
        """Hand the vehicle over: Land (wait until landed and disarmed) or Hold. When stopped by a
        signal or an abort request, return once the vehicle shows the new mode: the vehicle lands
        by itself and the process must exit promptly (within 3 s)."""
        self.link.on_message = None  # the estimator's feed ends with the mission
        action = handover_action(self.cfg.end_action, aborted, self.guard.fallback_action, self.cfg.guard.fallback)
        self.handover.run(plan_handover(action, aborted, stopped, self._offboard_confirmed, self.link.closed,
                                        self.link.tel.custom_mode))

    def run(self) -> dict:
        wall0 = self.clock()
        aborted = stopped = False
        try:
            self.preflight()
            self.take_offboard()
            self.event(f"mission '{self.name}' started ({self.duration_s:.1f} s, {self.cfg.interface}, "
                       f"{self.cfg.rate_hz:g} Hz{', lockstep' if self.cfg.lockstep else ''})")
            self._track_measured()
            self.result = "completed"
            self.event("mission completed")
        except FlightStopped as exc:
            aborted = stopped = True
            self.result = str(exc)
            self.event(self.result, logging.WARNING)
        except FlightAborted as exc:
            aborted = True
            self.result = f"aborted: {exc}"
            self.event(self.result, logging.WARNING)
        except LinkError as exc:
            aborted = True
            self.result = f"aborted: link: {exc}"
            self.event(self.result, logging.ERROR)
        except Exception as exc:  # a bug or a fault nobody planned for: end like a guard abort, say what
            aborted = True
            self.result = f"aborted: internal error: {type(exc).__name__}: {exc}"
            log.error("flight '%s': unexpected exception", self.name, exc_info=True)
            self.event(self.result, logging.ERROR)
        finally:
            try:
                self._finish_safely(aborted, stopped)
            finally:
                self.wall_s = self.clock() - wall0
        return self.summary()

    def _track_measured(self) -> None:
        m0 = self.clock()
        self.rss_mb_start = _rss_mb()
        try:
            self.track()
        finally:
            self.mission_wall_s = self.clock() - m0
            self.rss_mb_end = _rss_mb()

    def _finish_safely(self, aborted: bool, stopped: bool) -> None:
        try:
            self.finish(aborted, stopped)
        except Exception as exc:  # the hand-over itself failed: the vehicle's own failsafe remains
            log.error("flight '%s': hand-over raised", self.name, exc_info=True)
            self.event(f"hand-over failed: {type(exc).__name__}: {exc} (the vehicle's offboard-loss "
                       "failsafe COM_OBL_RC_ACT takes over)", logging.ERROR)

    def estimates_summary(self) -> dict:
        """The estimator's final values with units (summary.json, offboard status)."""
        return self.estimator_feed.summary()

    def summary(self) -> dict:
        return flight_summary(self)


def _rss_mb() -> float | None:
    """Resident memory of this process in MiB (Linux /proc), None elsewhere."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return round(int(line.split()[1]) / 1024.0, 2)
    except OSError:
        return None
    return None


def _q(values, q):
    return round(float(np.percentile(values, q)), 4) if len(values) else None


def tracking_figures(data: dict, t_from_s: float = 5.0) -> dict:
    """Summary figures from a run's samples: tracking error over mission time >= t_from_s, and the
    medians / p99 of solve time, loop latency and compute time over every tick that used them."""
    mission = data["phase"] == "mission"
    m = mission & (data["t_mission_s"] >= t_from_s - 1e-9)
    x = np.stack([data[f"x{i}"] for i in range(3)], 1)
    xr = np.stack([data[f"xr{i}"] for i in range(3)], 1)
    e = np.linalg.norm(x - xr, axis=1)
    em = e[m & np.isfinite(e)]
    all_m = mission & np.isfinite(e)
    out = {"rmse_pos_m": float(np.sqrt(np.mean(em ** 2))) if em.size else None,
           "max_err_pos_m": float(em.max()) if em.size else None,
           "max_err_pos_all_m": float(e[all_m].max()) if np.any(all_m) else None,
           "rmse_from_s": t_from_s}
    pv = data["plan_violation"][mission]
    pv = pv[np.isfinite(pv)]
    out["plan_violation_max"] = float(pv.max()) if pv.size else None  # the plans' input bounds, before clipping
    for key in ("solve_ms", "latency_ms", "compute_ms"):
        v = data[key][mission]
        v = v[np.isfinite(v)]
        out[f"{key}_median"] = _q(v, 50)
        out[f"{key}_p99"] = _q(v, 99)
    return out


def warm_kernels(params: VehicleParams, ctrl: ControllerConfig, interface: str) -> None:
    """Compile (or load from numba's cache) every kernel a flight reaches before any link or log is
    open: the flight's own warm-up is then immediate, and no second of traffic goes unread and
    unlogged while the JIT works (the tlog's 'a crash loses at most the last second')."""
    from offboard.control.reference import Helix
    ref = tabulate_for(params, ctrl, Helix(), 0.0, extra_knots=2)  # any trajectory compiles the same kernels
    MPC(params, ctrl, ref, interface=interface).warm_up()


def open_link(cfg: DaemonConfig) -> VehicleLink:
    """The vehicle link as daemon.yaml's link: section describes it (one place for the daemon and the service)."""
    return VehicleLink(cfg.connect, vehicle_sysid=cfg.vehicle_sysid, vehicle_compid=cfg.vehicle_compid,
                       source_system=cfg.source_system, source_component=cfg.source_component, baud=cfg.baud,
                       signing_key_file=cfg.signing_key_file, require_signed=cfg.require_signed,
                       command_timeout_s=cfg.command_timeout_s, command_tries=cfg.command_tries)


def fly(cfg: DaemonConfig, ctrl: ControllerConfig, params: VehicleParams, trajectory, duration_s: float,
        name: str, progress=None, stop_flag=None, geofence=None, start_ned_m=None, place=None) -> dict:
    """Open the link, fly, write the run folder; returns the summary (also in summary.json).
    ``place``: see ``fly_on``.
    A bad URL, an unusable key file or an unwritable log folder is a ConfigError naming the key."""
    from offboard.link.signing import SigningError
    warm_kernels(params, ctrl, cfg.interface)
    try:
        link = open_link(cfg)
    except LinkError as exc:
        raise ConfigError(cfg.source, "link.connect", str(exc)) from exc
    except SigningError as exc:
        raise ConfigError(cfg.source, "link.signing_key_file", str(exc)) from exc
    try:
        runlog = RunLog(cfg.log_dir, name)
    except OSError as exc:
        link.close()
        raise ConfigError(cfg.source, "logging.dir", str(exc)) from exc
    tlog = TlogWriter(runlog.tlog_path)
    link.tlog = tlog
    try:
        summary = fly_on(link, runlog, params, ctrl, cfg, trajectory, duration_s, name, progress=progress,
                         stop_flag=stop_flag, geofence=geofence, start_ned_m=start_ned_m, place=place)
    except BaseException:
        runlog.close()  # KeyboardInterrupt and the like: at least the CSV is complete on disk
        raise
    finally:
        link.close()
        tlog.close()
    stopped_by = stop_flag() if stop_flag is not None else None
    # a signal asks for a prompt exit (systemd, Ctrl-C): plots are the slow part of finishing a run
    plots = f"stopped by {stopped_by}: `offboard plots {runlog.dir}` draws them" if cfg.plots and stopped_by \
        else cfg.plots
    return runlog.finish(summary, params, plots=plots, figures=tracking_figures)


def fly_on(link: VehicleLink, runlog: RunLog, params: VehicleParams, ctrl: ControllerConfig, cfg: DaemonConfig,
           trajectory, duration_s: float, name: str, **flight_kw) -> dict:
    """One flight over an open link (``fly`` and the service): the summary, always. A flight that
    cannot be set up (``Flight()`` raising) never touched the vehicle: its summary says why.
    ``place(position_ned_m, heading_ned_rad)`` (``offboard.mission.place_mission`` bound to a mission)
    gives the trajectory, geofence and start for the vehicle's first state."""
    clock = flight_kw.get("clock") or link.clock
    t0 = clock()
    counts0 = dict(link.counts)
    # the run's traffic counts from here, as its tlog does (a placement wait reads telemetry first)
    flight_kw.setdefault("counts_base", (dict(link.counts), dict(link.tx_by_type), dict(link.rx_by_type)))
    place = flight_kw.pop("place", None)
    try:
        if place is not None:
            link.wait_vehicle(cfg.connect_timeout_s)
            p = place(frames.world_paper_to_ned(link.tel.x[0:3]), frames.yaw_paper_to_ned(link.tel.x[8]))
            trajectory, flight_kw["geofence"], flight_kw["start_ned_m"] = p.trajectory, p.geofence, p.start_ned_m
        flight = Flight(link, params, ctrl, cfg, trajectory, duration_s, name, runlog, **flight_kw)
    except Exception as exc:
        log.error("flight '%s': could not start", name, exc_info=True)
        return not_started_summary(name, f"aborted: could not start: {type(exc).__name__}: {exc}", cfg, ctrl,
                                   duration_s, clock() - t0, delta(link.counts, counts0), link.clock(),
                                   runlog.write_errors)
    return flight.run()


class StopOnSignal:
    """SIGINT/SIGTERM set a flag the flight loop checks every tick (then Land/Hold, flush, exit 0)."""

    def __init__(self):
        self.reason = None
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, _frame):
        self.reason = signal.Signals(signum).name

    def __call__(self):
        return self.reason

    def __exit__(self, *exc):
        for sig, h in self._old.items():
            signal.signal(sig, h)
