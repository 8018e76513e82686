"""Receding-horizon iLQR-MPC (paper Algorithm 1) and its configuration.

Each ``step(x, t_s)``: fill the reference window x_d(t + kT), warm start by shifting the previous
plan one knot (tail: last input), roll it out from the measured state, run ``iterations`` AL-iLQR
iterations, apply only the first input, clipped to [u_min, u_max].

With ``estimation.enabled`` (docs/estimation.md) the step first fuses the sample into the
disturbance estimator (the inputs it fuses with are the ones this MPC applied), writes the
estimates into the solver's model parameters (held over the horizon), predicts the state over its
age plus the actuation delay under the inputs still in flight, and computes the reference window
with the estimates. Disabled, the step is the estimation-free one, bit for bit.

Re-plan timing: re-plans follow a fixed schedule t_k = t_0 + kT; a tick re-plans when it is the
tick nearest to the next t_k (it is due, or due within half a tick interval), so jittered ticks
re-plan once per T on average instead of falling back to plan-plus-feedback whenever they arrive
just under T.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
import math
import time
from pathlib import Path

import numpy as np
from numba import njit

from offboard.config import Section, default_config_dir, group, load_dataclass, load_yaml, setting
from offboard.control.ilqr import ILQRSolver, SolveResult, SolverSettings, _finite, al_ilqr, rollout_lin, tau_schedule
from offboard.control.capture import CaptureSchedule, TrackingConfig
from offboard.control.rate_lag import RateLagConfig, RateLagIdentifier
from offboard.estimation import DisturbanceEstimator, EstimationConfig, Estimates
from offboard.estimation.ekf import SC_T
from offboard.model import frames
from offboard.model.dynamics import JIT, rk4_step
from offboard.model.params import NU, NX, VehicleParams


def _r_positive(r) -> str | None:
    return "must be > 0 (R positive definite keeps Q~uu invertible)" if min(r) <= 0.0 else None


@dataclass(frozen=True)
class ControllerConfig:
    """config/controller.yaml (docs/solver.md): each field's key, bounds and default once."""
    horizon: int = setting(40, required=True, lo=2, hi=1000)                          # N
    sample_time_s: float = setting(0.1, required=True, lo=0.0, lo_open=True, hi=1.0)  # T
    iterations: int = setting(2, required=True, lo=1, hi=1000)
    q_diag: tuple = setting((100, 100, 100, 1, 1, 1, 100, 100, 100, 1, 1, 1), "weights.q_diag", required=True,
                            item_lo=0.0)
    r_diag: tuple = setting((1, 1, 1, 1), "weights.r_diag", required=True, item_lo=0.0, check=_r_positive)
    qf_diag: tuple = setting((100,) * 12, "weights.qf_diag", required=True, item_lo=0.0)
    tau_schedule: str = setting("decaying", "tau.schedule", choices=("decaying", "paper_literal", "uniform"))
    tau_alpha: float = setting(10.0, "tau.alpha", lo=1.0, hi=50.0)                    # Eq. (12)
    tau_n: int = setting(10, "tau.n", lo=0, hi="horizon")
    warm_start: str = setting("feedback", choices=("feedback", "open_loop"))
    initial_sequence: str = setting("hover", choices=("hover", "paper_eq25"))
    reference: str = setting("flatness", choices=("flatness", "zero_angle"))
    solver: SolverSettings = group(SolverSettings, "")
    estimation: EstimationConfig = group(EstimationConfig, "estimation")
    rate_lag: RateLagConfig = group(RateLagConfig, "rate_lag")
    tracking: TrackingConfig = group(TrackingConfig, "tracking")

    def tau(self) -> np.ndarray:
        return tau_schedule(self.tau_schedule, self.horizon, self.tau_alpha, self.tau_n)

    def with_(self, **kw) -> "ControllerConfig":
        return replace(self, **kw)

    @staticmethod
    def config_checks(v: dict, fields) -> None:
        v["solver"] = replace(v["solver"], max_iter=v["iterations"])

    @classmethod
    def from_section(cls, s: Section) -> "ControllerConfig":
        return load_dataclass(cls, s)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "ControllerConfig":
        path = Path(path) if path is not None else default_config_dir() / "controller.yaml"
        return cls.from_section(Section(load_yaml(path), str(path)))


def initial_sequence(kind: str, N: int, T: float, params: VehicleParams) -> np.ndarray:
    """U_0 of Algorithm 1: hover, or Eq. (25) u_{1,3} = 4 + sin t, u_{2,4} = 3 + cos t at t = kT."""
    if kind == "hover":
        return np.full((N, NU), params.u_hover)
    if kind == "paper_eq25":
        t = T * np.arange(N)
        us = np.empty((N, NU))
        us[:, 0] = us[:, 2] = 4.0 + np.sin(t)
        us[:, 1] = us[:, 3] = 3.0 + np.cos(t)
        return us
    raise ValueError(f"unknown initial sequence {kind!r} (hover, paper_eq25)")


@njit(**JIT)
def _shift(xs, us, K, lam, mu, xs_fb, mu0):
    """Shift the plan one knot: knot k takes knot k+1; the tail repeats the last input and gain."""
    N = us.shape[0]
    for k in range(N - 1):
        for i in range(NX):
            xs_fb[k, i] = xs[k + 1, i]
        for j in range(NU):
            us[k, j] = us[k + 1, j]
            for i in range(NX):
                K[k, j, i] = K[k + 1, j, i]
        for c in range(2 * NU):
            lam[k, c] = lam[k + 1, c]
            mu[k, c] = mu[k + 1, c]
    for i in range(NX):
        xs_fb[N - 1, i] = xs[N, i]
        xs_fb[N, i] = xs[N, i]
    for c in range(2 * NU):
        lam[N - 1, c] = 0.0
        mu[N - 1, c] = mu0


@njit(**JIT)
def _shift_frac(xs, us, K, lam, mu, xs_fb, shift):
    """Shift the plan by a fractional number of knots (control period shorter than T): knot k takes
    the plan at k + shift, linearly interpolated; multipliers take the nearest knot. In place,
    valid for shift >= 0 (sources lie at or after their targets)."""
    N = us.shape[0]
    for k in range(N + 1):
        src = k + shift
        i0 = int(src)
        w = src - i0
        if i0 >= N:
            i0 = N - 1
            w = 1.0
        for i in range(NX):
            xs_fb[k, i] = (1.0 - w) * xs[i0, i] + w * xs[i0 + 1, i]
        if k < N:
            j0 = i0 if i0 < N - 1 else N - 2
            wu = w if i0 < N - 1 else 1.0
            for j in range(NU):
                us[k, j] = (1.0 - wu) * us[j0, j] + wu * us[j0 + 1, j]
                for i in range(NX):
                    K[k, j, i] = (1.0 - wu) * K[j0, j, i] + wu * K[j0 + 1, j, i]
            near = i0 if w < 0.5 else min(i0 + 1, N - 1)
            for c in range(2 * NU):
                lam[k, c] = lam[near, c]
                mu[k, c] = mu[near, c]


@njit(**JIT)
def _policy(xs, us, K, x, f, prm, T, xp, scratch, out):
    """u = u_k + K_k (x - x_plan), f = elapsed knots since the solve (0 <= f < N); x_plan is the
    plan's own state f knots in: knot k integrated under u_k for (f - k) T (same RK4 as the plan)."""
    k = int(f)
    w = f - k
    if w > 0.0:
        rk4_step(xs[k], us[k], prm, w * T, xp, scratch)
    else:
        for i in range(NX):
            xp[i] = xs[k, i]
    for j in range(NU):
        s = us[k, j]
        for i in range(NX):
            s += K[k, j, i] * (x[i] - xp[i])
        out[j] = s


@njit(**JIT)
def _clip_into(u, lo, hi, out):
    """out = np.clip(u, lo, hi) element by element, as numpy's float loop does it: a NaN stays
    NaN, max(u, lo) takes lo unless u > lo, min(., hi) takes hi unless . < hi (signed zeros too)."""
    for j in range(NU):
        v = u[j]
        if v == v:
            v = v if v > lo[j] else lo[j]
            if v == v:
                v = v if v < hi[j] else hi[j]
        out[j] = v


@njit(**JIT)
def _feedback_tick(xs, us, K, x, f, prm, T, xp, scratch, umin, umax, u_raw, u_out):
    """A tick between re-plans in one call: ``_policy`` into u_raw, clipped into u_out."""
    _policy(xs, us, K, x, f, prm, T, xp, scratch, u_raw)
    _clip_into(u_raw, umin, umax, u_out)


@njit(**JIT)
def _replan(shift, elapsed, fb, mu0, x, x0, xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu, A, B, K, kff,
            xs_new, us_new, xs_fb, prm, h, cfg, stats, scratch, jscratch, bw, dJ, u_raw, u_out):
    """A re-plan in one call (Algorithm 1 lines 3-21): warm start (shift: 0 none, 1 one knot,
    2 ``elapsed`` knots), rollout from x (feedback gain fb on the shifted plan), AL-iLQR
    iterations, the first input into u_raw and clipped into u_out."""
    for i in range(NX):
        x0[i] = x[i]
    if shift == 1:
        _shift(xs, us, K, lam, mu, xs_fb, mu0)
    elif shift == 2:
        _shift_frac(xs, us, K, lam, mu, xs_fb, elapsed)
    rollout_lin(x0, us, xs, xs_fb, K, fb, prm, h, A, B, scratch, jscratch)
    al_ilqr(x0, xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu, A, B, K, kff,
            xs_new, us_new, prm, h, cfg, stats, scratch, jscratch, bw, dJ, True)
    for j in range(NU):
        u_raw[j] = us[0, j]
    _clip_into(u_raw, umin, umax, u_out)


@njit(cache=True, nogil=True)
def _body_rates(x, out):
    """``frames.body_rates_from_euler_rates(x[6:9], x[9:12])`` into out, the same operations in
    the same order (no fast-math: bit for bit the Python function's numbers)."""
    phi = x[6]
    th = x[7]
    dphi = x[9]
    dth = x[10]
    dpsi = x[11]
    out[0] = dphi - math.sin(th) * dpsi
    out[1] = math.cos(phi) * dth + math.sin(phi) * math.cos(th) * dpsi
    out[2] = -math.sin(phi) * dth + math.cos(phi) * math.cos(th) * dpsi


@njit(**JIT)
def _plan_state(xs, us, k, prm, h, out, scratch):
    """Knot k of the plan integrated under its input for h seconds (``MPC.plan_state``)."""
    rk4_step(xs[k], us[k], prm, h, out, scratch)


@njit(**JIT)
def _all_finite(x):
    for i in range(x.shape[0]):
        if not _finite(x[i]):
            return False
    return True


@njit(**JIT)
def _max_abs_diff(a, b):
    """np.max(np.abs(a - b)) of two inputs (a NaN gives NaN)."""
    m = abs(a[0] - b[0])
    for j in range(1, NU):
        v = abs(a[j] - b[j])
        if v != v:
            return v
        if v > m:
            m = v
    return m


@dataclass
class StepResult:
    u: np.ndarray               # applied input (clipped), shape (4,)
    u_unclipped: np.ndarray     # first input of the plan before clipping
    solve: SolveResult | None  # None on ticks between re-plans (plan + feedback gains)

    @property
    def clip_amount(self) -> float:
        return float(_max_abs_diff(self.u, self.u_unclipped))


class MPC:
    """iLQR-MPC: allocate once, call ``step`` every control period.

    ``interface`` tells the estimator how the vehicle turns the command into torques:
    "actuator" (the rotor inputs as planned: the model's torque path) or "attitude_rate" (the
    vehicle's rate loop: rotation from telemetry, no torque estimate)."""

    def __init__(self, params: VehicleParams, config: ControllerConfig, reference, interface: str = "actuator"):
        if interface not in ("actuator", "attitude_rate"):
            raise ValueError(f"interface must be actuator or attitude_rate, got {interface!r}")
        self.params = params
        self.config = config
        self.reference = reference
        self.interface = interface
        self.T = config.sample_time_s
        self.N = config.horizon
        self.solver = ILQRSolver(params.as_array(), self.T, self.N, config.q_diag, config.r_diag,
                                 config.qf_diag, config.tau(), params.u_min, params.u_max,
                                 replace(config.solver, max_iter=config.iterations))
        self._xs_fb = np.zeros((self.N + 1, NX))
        self._u_applied = np.zeros(NU)
        self._u_plan = np.zeros(NU)
        self._x_plan = np.zeros(NX)
        self._plan_scratch = np.zeros((5, NX))
        self._w_body = np.zeros(3)  # body rates (scratch of step and rate_target)
        self._fb = 1.0 if config.warm_start == "feedback" else 0.0
        self._mu0 = float(config.solver.mu_initial)
        est = config.estimation
        self.estimator: DisturbanceEstimator | None = None
        if est.enabled:
            if not getattr(reference, "has_derivatives", False):
                raise ValueError("estimation needs a reference with derivative tables "
                                 "(tabulate(..., tables='derivatives' or 'both'))")
            self.estimator = DisturbanceEstimator(params, est, self.T,
                                                  rotation="telemetry" if interface == "attitude_rate" else "model")
        self._lead = bool(est.enabled and est.compensate_latency)
        s = self.solver  # _replan's workspace arguments around cfg (the arrays are allocated once)
        self._ws_head = (s.x0, s.xs, s.us, s.xr, s.ur, s.q, s.r, s.qf, s.tau, s.umin, s.umax, s.lam, s.mu, s.A, s.B,
                         s.K, s.kff, s.xs_new, s.us_new, self._xs_fb, s.prm, s.h)
        self._ws_tail = (s.stats, s.scratch, s.jscratch, s.bw, s.dJ)
        self.last_state_lead_s = 0.0  # the prediction span of the last step (state age + delay)
        # attitude_rate: how late the vehicle's rates follow the commanded ones (docs/solver.md)
        self.rate_lag = RateLagIdentifier(config.rate_lag) if interface == "attitude_rate" else None
        self._t_knot0 = 0.0           # the time the last plan's first knot stands for
        # tracking: the paper's weights to acquire the reference, stiffer ones on it (capture.py);
        # only with the estimator, whose corrected model (disturbances, delay) the stiff loop leans on
        self.capture = CaptureSchedule(config.tracking if est.enabled else replace(config.tracking, enabled=False))
        self._q_paper = s.q.copy()
        self._q_stiff = s.q.copy()
        self._q_stiff[0:6] *= config.tracking.position_weight_scale
        self.reset()

    def reset(self) -> None:
        """Forget the plan: the next step starts from the initial control sequence. The
        disturbance estimates are kept (they describe the vehicle, not the plan)."""
        s = self.solver
        s.us[:] = initial_sequence(self.config.initial_sequence, self.N, self.T, self.params)
        s.K[:] = 0.0
        s.reset_multipliers()
        self.capture.reset()
        s.q[:] = self._q_paper
        self._started = False
        self._t_last = 0.0
        self._t_next = 0.0          # scheduled instant of the next re-plan
        self._t_tick = None         # time of the previous tick
        self._tick_dt = None        # tick interval (smoothed), for the nearest-tick rule

    def step(self, x, t_s: float, max_iter: int | None = None, state_time_s: float | None = None) -> StepResult:
        """One control tick at reference time t_s, on the state x measured at ``state_time_s``
        (default t_s: a fresh state).

        Every T (the paper's rate) the plan is re-solved: shifted by the elapsed knots (fractional
        when ticks are irregular), rolled out from x, iterated. Ticks that come sooner (control
        faster than 1/T) execute the current plan with its feedback gains instead,
        u = u_k + K_k (x - x_plan(t)), x_plan interpolated along the plan: re-solving a
        zero-order-hold-T problem every 1/100 s keeps deferring its first knot and tracks badly.
        With estimation the returned input is recorded as applied at t_s (``replace_applied`` /
        ``discard_applied`` when something else was sent)."""
        s = self.solver
        x = np.asarray(x, dtype=float)
        if x.shape != (NX,) or not _all_finite(x):
            raise ValueError(f"MPC state must be 12 finite values, got {x!r}")
        x = self._unwrapped(x, t_s)
        t0 = time.perf_counter()
        est = self.estimator
        elapsed = (t_s - self._t_last) / self.T if self._started else 0.0
        if self._started and not -1e-9 <= elapsed <= self.N:
            self.reset()  # time went backwards or jumped past the plan: start over
            elapsed = 0.0
            if est is not None and (state_time_s if state_time_s is not None else t_s) <= est.t_s:
                est.restart()
            if self.rate_lag is not None and t_s < self._t_last:
                self.rate_lag.reset()  # a new clock: the commands on record belong to another
        if self._t_tick is not None and t_s > self._t_tick:  # the tick interval, measured (smoothed)
            dt = t_s - self._t_tick
            self._tick_dt = min(self.T, dt if self._tick_dt is None else 0.7 * self._tick_dt + 0.3 * dt)
        self._t_tick = t_s
        if self.rate_lag is not None:  # the measured body rates against the commands in force
            _body_rates(x, self._w_body)
            self.rate_lag.update(t_s if state_time_s is None else float(state_time_s), self._w_body)
        replan = not self._started or self._due(t_s)
        t_plan = t_s
        if est is not None:
            ts = t_s if state_time_s is None else float(state_time_s)
            lead = self._lead
            # fuse the sample unless ``observe`` already did; the solver's state predicted over
            # its age plus the actuation delay; at a re-plan the estimates go into the model
            t_plan = est.tick(x, ts, ts > est.SC[SC_T] + 1e-9, t_s, lead, s.prm, replan)
            x = est.x_solver
            if lead:
                self.last_state_lead_s = t_plan - ts
        u_raw = np.empty(NU)
        if not replan:
            _feedback_tick(s.xs, s.us, s.K, x, elapsed, s.prm, self.T, self._x_plan, s.scratch, s.umin, s.umax,
                           u_raw, self._u_applied)
            if est is not None:
                est.record_input(t_s, self._u_applied)
            return StepResult(u=self._u_applied.copy(), u_unclipped=u_raw, solve=None)
        if est is not None:
            self.reference.fill_estimated(t_plan, self.T, s.xr, s.ur, s.prm)
        else:
            self.reference.fill(t_s, self.T, s.xr, s.ur)
        if self.capture.config.enabled:
            stiff = self.capture.update(t_s, math.sqrt((x[0] - s.xr[0, 0]) ** 2 + (x[1] - s.xr[0, 1]) ** 2
                                                       + (x[2] - s.xr[0, 2]) ** 2), self._tick_dt)
            s.q[:] = self._q_stiff if stiff else self._q_paper
        if self._started:
            shift = 1 if abs(elapsed - 1.0) < 1e-6 else 2
            fb = self._fb
            late = t_s - self._t_next
            self._t_next = self._t_next + self.T if late < 0.5 * self.T else t_s + self.T
        else:
            shift = 0
            fb = 0.0
            self._started = True
            self._t_next = t_s + self.T
        self._t_last = t_s
        self._t_knot0 = t_plan if self._lead else t_s
        # shift, rollout, iterations and clipping in one compiled call (s._iterate's kernel)
        _replan(shift, elapsed, fb, self._mu0, x, *self._ws_head, s.cfg if max_iter is None else s.cfg_with(max_iter),
                *self._ws_tail, u_raw, self._u_applied)
        res = s.result(t0)
        if est is not None:
            est.record_input(t_s, self._u_applied)
        return StepResult(u=self._u_applied.copy(), u_unclipped=u_raw, solve=res)

    def _due(self, t_s: float) -> bool:
        """Re-plan on this tick: the scheduled instant has come, or it is nearer to this tick
        than to the next one (due within half a tick interval)."""
        dt = self.T if self._tick_dt is None else self._tick_dt
        return self._t_next - t_s <= 0.5 * dt + 1e-9 * self.T

    # ---------------------------------------------------------------- estimation API
    def observe(self, x, t_s: float) -> int | None:
        """Fuse a telemetry sample that no tick uses (samples faster than ticks); None without
        estimation. Returns the estimator status."""
        if self.estimator is None:
            return None
        x = self._unwrapped(np.asarray(x, dtype=float), t_s)
        if t_s <= self.estimator.t_s + 1e-9:
            return None
        return self.estimator.update(x, t_s)

    def rate_target(self, t_s: float, period_s: float) -> np.ndarray:
        """attitude_rate: the plan's state whose body rates the setpoint sent at t_s asks for, at
        t_s + period / 2 + the identified rate lag (``rate_lag``); recorded as the command in force
        from t_s (``discard_applied`` if it is not sent)."""
        if self.rate_lag is None:
            return self.plan_state(t_s - self._t_knot0 + period_s)
        lead = self.rate_lag.leads_s(period_s)
        x_target = self.plan_state(t_s - self._t_knot0 + lead[0])
        w = self._w_body
        _body_rates(x_target, w)
        if lead[1] != lead[0] or lead[2] != lead[0]:  # each axis from the plan at its own lead
            for ax in (1, 2):
                x_ax = x_target if lead[ax] == lead[0] else self.plan_state(t_s - self._t_knot0 + lead[ax])
                w[ax] = frames.body_rates_from_euler_rates(x_ax[6:9], x_ax[9:12])[ax]
            try:  # the state's Euler rates re-expressed so that its body rates are w
                x_target[9:12] = frames.euler_rates_from_body_rates(x_target[6:9], w)
            except ValueError:  # pitch +-90 deg: keep the roll axis' state as it is
                w = frames.body_rates_from_euler_rates(x_target[6:9], x_target[9:12])
        self.rate_lag.record(t_s, w)
        return x_target

    def rate_command_not_sent(self) -> None:
        """The setpoint of the last ``rate_target`` did not go out (the one before keeps acting)."""
        if self.rate_lag is not None:
            self.rate_lag.discard_last()

    def rate_command_replaced(self, t_s: float, body_rate_frd_rad_s) -> None:
        """Other body rates (FRD, e.g. the guard's hover command) were sent at t_s."""
        if self.rate_lag is not None:
            self.rate_lag.record(t_s, frames.body_frd_to_paper(body_rate_frd_rad_s))

    def _unwrapped(self, x: np.ndarray, t_s: float) -> np.ndarray:
        """x with its yaw moved by whole turns to within pi of psi_d(t_s): a measured heading is
        wrapped to [-pi, pi], the reference's is continuous (a mission may turn several times).
        Within pi already: x itself, untouched."""
        e = x[8] - self.reference.yaw_at(t_s)
        if -math.pi <= e <= math.pi:
            return x
        x = x.copy()
        x[8] -= 2.0 * math.pi * round(e / (2.0 * math.pi))
        return x

    def replace_applied(self, u) -> None:
        """The last step's input was replaced before sending (e.g. the guard's hover command)."""
        if self.estimator is not None:
            self.estimator.replace_last_input(u)

    def discard_applied(self) -> None:
        """The last step's input was not sent: the one before keeps acting."""
        if self.estimator is not None:
            self.estimator.discard_last_input()


    @property
    def estimates(self) -> Estimates | None:
        """The current estimates (named fields with units), None without estimation."""
        return None if self.estimator is None else self.estimator.estimates

    def warm_up(self) -> None:
        """Compile (or load from cache) every kernel a flight can reach, then forget the plan, so
        that no tick of a flight ever waits for the JIT: first solve, feedback tick, one-knot and
        fractional shifts (and the estimator's update and prediction)."""
        x = np.zeros(NX)
        for t in (0.0, 0.5 * self.T, self.T, 2.3 * self.T):
            self.step(x, t).clip_amount
        self.plan_state(0.5 * self.T)
        if self.estimator is not None:
            # a sample no tick uses (the daemon fuses every ODOMETRY): the update's own entry point,
            # else its first call in flight loads it from numba's cache (16 ms, a 100 Hz overrun)
            self.observe(x, 2.5 * self.T)
            self.estimator.predict(2.6 * self.T)
            self.estimator.reset()
        if self.rate_lag is not None:
            self.rate_lag.reset()
        self.reset()

    def plan_state(self, dt_s: float) -> np.ndarray:
        """The plan's state dt_s after the last solve (knot integrated under its input)."""
        s = self.solver
        f = min(max(dt_s / self.T, 0.0), float(self.N) - 1e-9)
        k = int(f)
        out = np.empty(NX)
        _plan_state(s.xs, s.us, k, s.prm, (f - k) * self.T, out, self._plan_scratch)
        return out

    @property
    def last_solve_t_s(self) -> float:
        return self._t_last


def mpc_from_config(params: VehicleParams, config: ControllerConfig, traj, duration_s: float,
                    interface: str = "actuator") -> MPC:
    """An MPC tracking ``traj`` for ``duration_s`` (plus the horizon) with the configured reference
    (and, if configured, the estimator inside ``step``)."""
    ref = tabulate_for(params, config, traj, duration_s)
    return MPC(params, config, ref, interface=interface)


def reference_tables(config: ControllerConfig) -> str:
    """The reference tables a flight with this configuration needs (``reference.tabulate``)."""
    return "derivatives" if config.estimation.enabled else "states"


def tabulate_for(params, config, traj, duration_s, extra_knots: int = 1, shift_paper_m=None, rows_source=None):
    """The reference a flight of ``duration_s`` holds: T/20 grid over the duration plus the horizon,
    a window at a time (``reference.WindowedReference``: memory independent of the duration).
    rows_source: ``reference_rows`` of the same arguments (rows computed once for many flights)."""
    from offboard.control.reference import WindowedReference
    span = duration_s + (config.horizon + extra_knots) * config.sample_time_s
    dt = config.sample_time_s / 20.0
    return WindowedReference(traj, params, config.reference, span, dt_s=dt, tables=reference_tables(config),
                             horizon_s=config.horizon * config.sample_time_s, shift_paper_m=shift_paper_m,
                             rows_source=rows_source)


def reference_rows(config, traj, duration_s, extra_knots: int = 1):
    """The derivative rows ``tabulate_for`` (same arguments) computes as a flight goes, all at once."""
    from offboard.control.reference import WindowedReference
    span = duration_s + (config.horizon + extra_knots) * config.sample_time_s
    return WindowedReference.derivative_rows(traj, span, dt_s=config.sample_time_s / 20.0)


__all__ = ["MPC", "ControllerConfig", "StepResult", "initial_sequence", "mpc_from_config"]
