"""Offset-free MPC (issue 9): the disturbance estimator, the MPC with its estimates, re-plan timing.

Plants are the paper's model with disturbances set through the same packed-parameter slots the
estimator feeds (``P_TSCALE``, ``P_FORCE``, ``P_TORQUE``, ``P_DRAG``) of a separate Model.
"""
import hashlib
from dataclasses import replace
import math
import time
import tracemalloc

import numpy as np
import pytest

from offboard.config import ConfigError, Section
from offboard.control.closed_loop import fly
from offboard.control.mpc import ControllerConfig, mpc_from_config
from offboard.control.reference import Helix, tabulate
from offboard.estimation import DisturbanceEstimator, EstimationConfig, ekf
from offboard.model.dynamics import Model, rk4_step_jac
from offboard.model.params import NU, NX, P_DRAG, P_FORCE, P_TORQUE, P_TSCALE

SIM_NOISE = np.array([0.002] * 3 + [0.01] * 3 + [0.002] * 3 + [0.005] * 3)  # sim_mismatch telemetry noise


def cfg_est(**kw) -> ControllerConfig:
    c = ControllerConfig.load()
    return c.with_(estimation=c.estimation.with_(**kw))


def disturbed(params, h, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0), tscale=1.0, drag=0.0) -> Model:
    m = Model(params, h)
    m.prm[P_FORCE:P_FORCE + 3] = force
    m.prm[P_TORQUE:P_TORQUE + 3] = torque
    m.prm[P_TSCALE] = tscale
    m.prm[P_DRAG] = drag
    return m


def open_loop(params, rotation, std, match_r, dur=3.0, seed=3, f=(0.5, -0.4, 0.2), tq=(0.01, -0.015, 0.004),
              s=0.85):
    """Open loop on the model (no MPC): collective thrust of the truth's hover +-15 % and small
    torque sweeps with a weak attitude hold, sampled at 50 Hz with white telemetry noise std."""
    dt = 0.02
    plant = disturbed(params, dt, force=f, torque=tq if rotation == "model" else (0.0, 0.0, 0.0), tscale=s)
    est = DisturbanceEstimator(params, ControllerConfig.load().estimation, 0.1, rotation=rotation)
    if match_r:
        est.set_telemetry_variance(std ** 2)
    rng = np.random.default_rng(seed)
    x = np.zeros(NX)
    x[2] = 5.0
    rows = []
    uh = params.u_hover / s * (1.0 - f[2] / (params.mass_kg * params.gravity_m_s2))
    for k in range(int(round(dur / dt))):
        t = k * dt
        col = uh * (1.0 + 0.15 * math.sin(2.0 * t))
        mx = -2.0 * x[6] - 0.4 * x[9] + 0.3 * math.sin(3.0 * t)
        my = -2.0 * x[7] - 0.4 * x[10] + 0.3 * math.cos(2.5 * t)
        mz = -0.4 * x[11]
        u = np.clip(np.array([col - my, col - mx, col + my, col + mx]) + 0.5 * mz * np.array([-1, 1, -1, 1]),
                    0.0, params.u_max)
        est.update(x + rng.standard_normal(NX) * std, t)
        est.record_input(t, u)
        # what the model sees: total horizontal force f - c v_h, vertical balance s T + f_z (N)
        T = params.thrust_coeff_n * u.sum()
        seen = np.array([est.force_world_n[0] - est.drag_n_s_m * est.x[3],
                         est.force_world_n[1] - est.drag_n_s_m * est.x[4],
                         est.thrust_scale * T + est.force_world_n[2]])
        truth = np.array([f[0], f[1], s * T + f[2]])
        rows.append((t, seen - truth, est.torque_body_nm.copy(), est.thrust_scale))
        x = plant.step(x, u)
    return est, rows


@pytest.mark.parametrize("rotation", ["model", "telemetry"])
def test_open_loop_converges_to_constant_disturbances(params, rotation):
    """Constant force (0.5, -0.4, 0.2) N, torque (0.01, -0.015, 0.004) N m (actuator only) and
    thrust scale 0.85, sim-mismatch telemetry noise with R matched (as ODOMETRY's covariance
    gives it), three noise seeds: from 1 s on (median), the horizontal force the model sees is within
    10 % of |f_h| (0.064 N), the vertical balance s T + f_z within 2 % of the weight (0.2 N), s within
    3 % always, each torque axis within 10 % of |t| (0.0019 N m); torque exactly 0 for attitude_rate."""
    f = np.array([0.5, -0.4, 0.2])
    tq = np.array([0.01, -0.015, 0.004])
    weight = params.mass_kg * params.gravity_m_s2
    for seed in (3, 4, 5):
        est, rows = open_loop(params, rotation, SIM_NOISE, match_r=True, seed=seed)
        late = [r for r in rows if r[0] >= 1.0]
        err_h = np.median([np.linalg.norm(r[1][:2]) for r in late])
        err_v = np.median([abs(r[1][2]) for r in late])
        assert err_h <= 0.1 * np.linalg.norm(f[:2]), (seed, err_h)
        assert err_v <= 0.02 * weight, (seed, err_v)
        assert max(abs(r[3] - 0.85) for r in late) <= 0.03 * 0.85
        if rotation == "model":
            err_t = np.array([np.abs(r[2] - tq).max() for r in late])
            assert err_t.max() <= 0.1 * np.linalg.norm(tq), (seed, err_t.max())
        else:
            assert all(np.all(r[2] == 0.0) for r in rows)
        assert est.counts["rejected"] == 0 and est.counts["resets"] == 0


def test_open_loop_converges_with_the_shipped_noise(params):
    """The shipped (EKF-output level) noise 2 cm / 5 cm/s / 0.01 rad / 0.05 rad/s and R from the
    config: after 2 s, s within 3 % and the horizontal force the model sees within 25 % of |f_h|
    (median)."""
    t_ = ControllerConfig.load().estimation.telemetry
    std = np.array([t_.position_m] * 3 + [t_.velocity_m_s] * 3 + [t_.attitude_rad] * 3 + [t_.rate_rad_s] * 3)
    est, rows = open_loop(params, "model", std, match_r=False)
    late = [r for r in rows if r[0] >= 2.0]
    assert max(abs(r[3] - 0.85) for r in late) <= 0.03 * 0.85
    assert np.median([np.linalg.norm(r[1][:2]) for r in late]) <= 0.25 * np.linalg.norm([0.5, -0.4])


def _hover_flight(params, cfg, plant, dur=12.0):
    from offboard.mission.pieces import Hold  # noqa: F401  (a constant reference)

    class Still:
        duration_s = math.inf

        def derivs(self, t):
            t = np.asarray(t, float)
            z = np.zeros((len(t), 3))
            p = z.copy()
            p[:, 2] = 2.0
            return p, z, z.copy(), z.copy(), z.copy()

    mpc = mpc_from_config(params, cfg, Still(), dur)
    x0 = np.zeros(NX)
    x0[2] = 2.0
    return fly(mpc, x0, dur, plant=plant)


@pytest.mark.parametrize("what", ["force", "thrust_scale", "torque"])
def test_closed_loop_constant_disturbance_zero_steady_state(params, what):
    """Hover at 2 m with a constant disturbance: estimation on -> steady-state error below 0.1 mm;
    estimation off -> it stays (above 5 mm)."""
    kw = {"force": dict(force=(0.4, -0.3, 0.3)), "thrust_scale": dict(tscale=0.8),
          "torque": dict(torque=(0.01, -0.01, 0.003))}[what]
    errs = {}
    for enabled in (True, False):
        run = _hover_flight(params, cfg_est(enabled=enabled), disturbed(params, 0.1, **kw))
        e = run.position_error_m()[run.t_s >= 8.0]
        errs[enabled] = float(e.max())
    assert errs[True] <= 1e-4, errs
    assert errs[False] >= 5e-3, errs


def _gust_helix_rmse_m(params, cfg, seed, dur=12.0, rate_hz=50.0, gust_n=0.15, tau_s=2.0, noise=SIM_NOISE,
                       rdiag=SIM_NOISE ** 2):
    """The helix at 50 Hz ticks against the model with a first-order (Ornstein-Uhlenbeck) gust force
    of std gust_n per axis around (0.3, -0.2, 0) N, telemetry with white noise ``noise`` (R: rdiag,
    None = the configured one); position RMSE for t >= 5 s."""
    mpc = mpc_from_config(params, cfg, Helix(), dur)
    T = 1.0 / rate_hz
    plant = Model(params, T)
    mpc.estimator.set_telemetry_variance(rdiag)
    rng = np.random.default_rng(seed)
    a = math.exp(-T / tau_s)
    gust = np.zeros(3)
    x = np.zeros(NX)
    x[[0, 1, 3, 5]] = 1.0  # on Eq. (26) at t = 0
    err = []
    for k in range(int(round(dur / T))):
        t = k * T
        gust = a * gust + gust_n * math.sqrt(1.0 - a * a) * rng.standard_normal(3)
        plant.prm[P_FORCE:P_FORCE + 3] = np.array([0.3, -0.2, 0.0]) + gust
        r = mpc.step(x + rng.standard_normal(NX) * noise, t)
        if t >= 5.0:
            err.append(np.linalg.norm(x[:3] - mpc.reference.at(np.array([t]))[0][0, :3]))
        x = plant.step(x, r.u)
    return float(np.sqrt(np.mean(np.square(err))))


def test_gust_force_is_tracked_under_telemetry_noise(params):
    """0.5 m/s gusts (2 s) on 0.3 N s/m of drag, as config/sim_mismatch.yaml, with its EKF-level noise:
    the white acceleration the filter assumes competes with the force walk for the velocity
    innovations. With Table 1's weights throughout (tracking off) the helix stays within 15.5 mm
    RMSE (mean of 3 seeds: 13.8 mm; the former 5 % g white acceleration: 19.7 mm); the tracking
    weights (10x position and velocity once on the reference) bring it under 9.5 mm (7.7 mm)."""
    cfg = ControllerConfig.load()
    assert cfg.tracking.enabled
    off = cfg.with_(tracking=replace(cfg.tracking, enabled=False))
    rmse_off = [_gust_helix_rmse_m(params, off, seed) for seed in (1, 2, 3)]
    rmse_on = [_gust_helix_rmse_m(params, cfg, seed) for seed in (1, 2, 3)]
    assert np.mean(rmse_off) <= 0.0155, rmse_off
    assert np.mean(rmse_on) <= 0.0095 and max(rmse_on) < 0.8 * min(rmse_off), (rmse_on, rmse_off)


def test_bounded_under_noise_and_bad_telemetry(params, rng):
    """NaN, time going backwards and single outliers are refused or skipped and counted; under
    heavy noise and random junk every estimate stays finite and inside its configured range."""
    cfg = ControllerConfig.load().estimation
    est = DisturbanceEstimator(params, cfg, 0.1)
    m = Model(params, 0.02)
    x = np.zeros(NX)
    x[2] = 3.0
    u = np.full(NU, params.u_hover)
    t = 0.0
    for k in range(200):
        t = 0.02 * k
        est.record_input(t, u)
        est.update(x + rng.standard_normal(NX) * 0.05, t)
        x = m.step(x, u)
    z_before = est.z.copy()
    bad = x.copy()
    bad[4] = np.nan
    assert est.update(bad, t + 0.02) == ekf.R_BAD_INPUT and np.array_equal(est.z, z_before)
    assert est.update(x, t - 1.0) == ekf.R_BAD_INPUT  # not newer
    assert est.refused == 2
    jump = x.copy()
    jump[0] += 50.0  # one wild sample
    before = est.counts["rejected"]
    assert est.update(jump, t + 0.02) == ekf.R_REJECTED
    assert est.counts["rejected"] == before + 1
    lo, hi = est.V[ekf.V_LO, NX:], est.V[ekf.V_HI, NX:]
    t += 0.02
    for k in range(3000):  # junk: huge noise, outliers, random inputs
        t += 0.02
        est.record_input(t, rng.uniform(0.0, params.u_max, NU))
        meas = x + rng.standard_normal(NX) * (5.0 if k % 7 == 0 else 0.5)
        est.update(meas, t)
        assert np.all(np.isfinite(est.z)) and np.all(np.isfinite(est.P))
        d = est.z[NX:]
        assert np.all(d >= lo - 1e-12) and np.all(d <= hi + 1e-12)
    assert est.counts["rejected"] > before + 1


def test_update_allocates_nothing(params):
    """Per update: no array allocation (tracemalloc sees no growth over 2000 updates and at most
    Python's own small objects at the peak). Its time is the bench's (`offboard bench --json`:
    estimator_update_median_us), not a timed test's: this one runs beside other work."""
    est = DisturbanceEstimator(params, ControllerConfig.load().estimation, 0.1)
    m = Model(params, 0.02)
    x = np.zeros(NX)
    x[2] = 3.0
    u = np.full(NU, params.u_hover)
    for k in range(100):  # compile and fill the ring
        est.record_input(0.02 * k, u)
        est.update(x, 0.02 * k + 0.01)
    xs = [m.step(x, u) for _ in range(10)]
    times = np.zeros(2000)
    tracemalloc.start()
    snap0 = tracemalloc.get_traced_memory()[0]
    for k in range(2000):
        t = 2.0 + 0.02 * k
        est.record_input(t, u)
        t0 = time.perf_counter()
        est.update(xs[k % 10], t + 0.01)
        times[k] = time.perf_counter() - t0
    now, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert now - snap0 < 2048, (now, snap0)   # nothing kept
    assert peak - snap0 < 4096, (peak, snap0)  # an array of the filter's size would be 3 kB
    print("update median (under tracemalloc)", np.median(times))


def test_reference_with_estimates_satisfies_the_model(params):
    """x_d, u_d of the estimated window satisfy Eq. (1) with the disturbance terms (the same prm):
    f(x_d, u_d) = dx_d/dt by central differences."""
    ref = tabulate(Helix(), params, "flatness", 12.0, dt_s=0.001, tables="derivatives")
    m = Model(params, 0.1)
    m.prm[P_FORCE:P_FORCE + 3] = [0.3, -0.2, 0.4]
    m.prm[P_TORQUE:P_TORQUE + 3] = [0.01, -0.02, 0.003]
    m.prm[P_TSCALE] = 0.8
    m.prm[P_DRAG] = 0.3
    h = 1e-4
    for t in (1.0, 3.7, 8.2):
        xr = np.zeros((2, NX))
        ur = np.zeros((1, NU))
        xp = np.zeros((2, NX))
        xm = np.zeros((2, NX))
        ref.fill_estimated(t, 0.0, xr, ur, m.prm)
        ref.fill_estimated(t + h, 0.0, xp, np.zeros((1, NU)), m.prm)
        ref.fill_estimated(t - h, 0.0, xm, np.zeros((1, NU)), m.prm)
        np.testing.assert_allclose(m.deriv(xr[0], ur[0]), (xp[0] - xm[0]) / (2 * h), atol=2e-4)


def test_rk4_jacobian_with_drag_matches_finite_differences(params, rng):
    m = disturbed(params, 0.1, force=(0.2, 0.1, -0.1), tscale=0.9, drag=0.4)
    x = rng.normal(0, 0.3, NX)
    x[3:6] = [1.5, -0.8, 0.4]
    u = np.full(NU, params.u_hover) + rng.normal(0, 0.3, NU)
    out, A, B = m.step_jac(x, u)
    eps = 1e-6
    for j in range(NX):
        d = np.zeros(NX)
        d[j] = eps
        np.testing.assert_allclose(A[:, j], (m.step(x + d, u) - m.step(x - d, u)) / (2 * eps), atol=1e-6)
    for j in range(NU):
        d = np.zeros(NU)
        d[j] = eps
        np.testing.assert_allclose(B[:, j], (m.step(x, u + d) - m.step(x, u - d)) / (2 * eps), atol=1e-6)


# Applied inputs of the estimation-free controller at the base commit cd5b124 (before issue 9),
# computed once with that code on this project's machine (numba 0.68.1, numpy 2.4.6): the paper's
# helix in-process, 20 s at 10 Hz, and 12 s at 50 Hz (feedback ticks between re-plans).
# The flatness hashes and RMSE were re-pinned when the flatness math became one compiled kernel
# (issue 13, headings): its u_d = W^-1 wrench differs from the old numpy table's mixer by ULPs; the
# sums (the cross-toolchain check below) still agree with cd5b124's to rel 2e-16.
# All hashes and RMSE were re-pinned when the solver kernel was sped up (rows of the backward pass
# in registers, symmetric halves, the rollouts linearized in the same
# pass): the sums equal cd5b124's (the totals below), the RMSE differ by ULPs (rel 4e-16).
BASE_FINGERPRINT = {
    "helix_flatness": ("265ff06b9c31511f64344f76449216d4eeeb21fc38c1c8fcb948c46707895db1", 2850.3026029757148,
                       4.138332321632068e-06),
    "helix_zero_angle": ("ef525a8edec7b6523d615cdfa38b9552e4915ab609c0481cef9ba1ae0be8184b", 2849.5183863084912,
                         0.015229448056386452),
    "helix_50hz": ("6e74361a8c9a54d43f7b7a1f55a105744714dd443b5bd438eb462f2517947d7a", 8615.863672187066, None),
}


def _same_toolchain() -> bool:
    import numba
    return numba.__version__ == "0.68.1" and np.__version__ == "2.4.6"


@pytest.mark.parametrize("ref", ["flatness", "zero_angle"])
def test_disabled_is_bit_for_bit_the_estimation_free_controller(params, ref):
    """estimation.enabled: false flies exactly the inputs of the code before issue 9 (hash of the
    applied inputs; on another numba/numpy the sums must agree to 1e-12 instead)."""
    from offboard.control.closed_loop import fly_paper_helix
    run = fly_paper_helix(params, cfg_est(enabled=False).with_(reference=ref), 20.0)
    digest, total, rmse = BASE_FINGERPRINT[f"helix_{ref}"]
    if _same_toolchain():
        assert hashlib.sha256(np.ascontiguousarray(run.u).tobytes()).hexdigest() == digest
        assert run.rmse_pos_m(5.0) == rmse
    assert float(run.u.sum()) == pytest.approx(total, rel=1e-12)


def test_disabled_is_bit_for_bit_at_50_hz(params):
    """Also at 50 Hz, where the tracking weights (docs/solver.md "Tracking weights", after cd5b124)
    would engage with the estimator: without it they never do."""
    assert ControllerConfig.load().tracking.enabled
    mpc = mpc_from_config(params, cfg_est(enabled=False), Helix(), 12.0)
    plant = Model(params, 0.02)
    x = np.zeros(NX)
    us = []
    for k in range(600):
        r = mpc.step(x, 0.02 * k)
        us.append(r.u)
        x = plant.step(x, r.u)
    u = np.array(us)
    digest, total, _ = BASE_FINGERPRINT["helix_50hz"]
    if _same_toolchain():
        assert hashlib.sha256(u.tobytes()).hexdigest() == digest
    assert float(u.sum()) == pytest.approx(total, rel=1e-12)


@pytest.mark.parametrize("rate_hz", [10.0, 50.0])
@pytest.mark.parametrize("enabled", [False, True])
def test_jittered_ticks_replan_once_per_T(params, rng, rate_hz, enabled):
    """Ticks jittered by up to +-30 % of their period (as telemetry-driven ticks are): solves per
    T stay 1 on average (within 3 %; the old "elapsed >= T" rule: 0.67 at 10 Hz, 0.9 at 50 Hz), with ticks faster
    than 1/T never two within half a period, at 1/T every tick, and the loop tracks."""
    T = 0.1
    P = 1.0 / rate_hz
    dur = 20.0
    mpc = mpc_from_config(params, cfg_est(enabled=enabled), Helix(), dur + 1.0)
    plant = Model(params, 0.1)
    x = np.zeros(NX)
    t_prev = 0.0
    solves = []
    errs = []
    k = 0
    while True:
        t = k * P + (rng.uniform(-0.3, 0.3) * P if k else 0.0)
        if t > dur:
            break
        x = plant.step(x, r.u, h=t - t_prev) if k else x
        r = mpc.step(x, t)
        if r.solve is not None:
            solves.append(t)
        if t >= 5.0:
            errs.append(np.linalg.norm(x[:3] - mpc.reference.at(t)[0][0, :3]))
        t_prev = t
        k += 1
    per_T = len(solves) / (dur / T)
    assert 0.97 <= per_T <= 1.03, per_T
    if P < T:
        assert np.min(np.diff(solves)) >= 0.5 * T
    else:
        assert len(solves) == k
    assert np.sqrt(np.mean(np.square(errs))) < 0.01


def _fly_with_delay(params, mpc, delay_s, ticks, on_tick=None):
    """50 Hz ticks of ``mpc`` on the model's own RK4 (10 ms substeps) whose inputs act delay_s
    after they are returned; ``on_tick(mpc)`` after every step."""
    plant = Model(params, 0.01)
    x = np.zeros(NX)
    queue = [(0.0, np.full(NU, params.u_hover))]
    u_act = queue[0][1]
    for k in range(ticks):
        t = 0.02 * k
        r = mpc.step(x, t)
        if on_tick is not None:
            on_tick(mpc)
        queue.append((t + delay_s, r.u.copy()))
        for sub in range(2):
            ts = t + 0.01 * sub
            while queue and queue[0][0] <= ts + 1e-9:
                u_act = queue.pop(0)[1]
            x = plant.step(x, u_act)


def test_delay_is_identified(params):
    """A plant whose inputs act 30 ms late (50 Hz ticks): the identified actuation delay is 30 ms,
    and 0 for a plant without delay."""
    for delay in (0.0, 0.03):
        mpc = mpc_from_config(params, ControllerConfig.load(), Helix(), 12.0)
        _fly_with_delay(params, mpc, delay, 600)
        assert mpc.estimator.actuation_delay_s == pytest.approx(delay, abs=1e-9)


def test_delay_is_fixed_with_attitude_rate_unless_asked(params):
    """With attitude_rate the vehicle's rate loop makes the torques, so the delay is start_s, fixed
    (actuation_delay.identify_with_attitude_rate: false, docs/estimation.md): the same 30 ms plant as
    above leaves it at 0, and at 20 ms with start_s 0.02; with identify_with_attitude_rate: true it is
    identified (30 ms) as with the actuator interface."""
    c = ControllerConfig.load()
    for start, ask, expect in ((0.0, False, 0.0), (0.02, False, 0.02), (0.0, True, 0.03)):
        cfg = c.with_(estimation=c.estimation.with_(actuation_delay_s=start, delay_identify_attitude_rate=ask))
        mpc = mpc_from_config(params, cfg, Helix(), 12.0, interface="attitude_rate")
        assert mpc.estimator.delay_identified is ask
        _fly_with_delay(params, mpc, 0.03, 600)
        assert mpc.estimator.actuation_delay_s == pytest.approx(expect, abs=1e-9), (start, ask)


def test_no_vertical_force_the_thrust_scale_carries_the_vertical_channel(params):
    """force.vertical_fraction 0 (shipped): the vertical force estimate stays exactly 0 under a true
    vertical force of 0.2 N; the thrust scale takes it (the vertical balance s T + f_z within 2 % of the
    weight from 1 s on), and the horizontal force is still learned (within 10 % of |f_h|)."""
    weight = params.mass_kg * params.gravity_m_s2
    est, rows = open_loop(params, "model", SIM_NOISE, match_r=True, seed=3)
    assert est.config.force_vertical_fraction == 0.0
    late = [r for r in rows if r[0] >= 1.0]
    e = est.estimates
    assert est.force_world_n[2] == 0.0 and e.force_world_n[2] == 0.0 and e.force_std_n[2] == 0.0
    assert np.median([abs(r[1][2]) for r in late]) <= 0.02 * weight
    assert np.median([np.linalg.norm(r[1][:2]) for r in late]) <= 0.1 * np.linalg.norm([0.5, -0.4])


def test_delay_is_identified_at_the_first_large_input_change(params):
    """The helix from x0 = 0 starts 1.41 m off the reference: the first inputs are the largest of
    the flight. With inputs acting 30 ms late the delay in use is 30 ms by 0.2 s (before: only
    after half a second of data, i.e. through the whole transient); without delay it is 0 on
    every tick (no early switch on weak evidence)."""
    for delay in (0.0, 0.03):
        mpc = mpc_from_config(params, ControllerConfig.load(), Helix(), 2.0)
        used = []
        _fly_with_delay(params, mpc, delay, int(round(0.2 / 0.02)) + 1,
                        on_tick=lambda m: used.append(m.estimator.actuation_delay_s))
        if delay == 0.0:
            assert max(used) == 0.0, used
        else:
            assert used[-1] == pytest.approx(delay, abs=1e-9), used


def _odometry(pose_diag, vel_diag):
    """An ODOMETRY message with the given pose (x y z roll pitch yaw) and linear-velocity variances,
    every other covariance entry NaN (as PX4 and sim_bridge send it)."""
    from pymavlink.dialects.v20 import common as mavlink
    pc, vc = [math.nan] * 21, [math.nan] * 21
    for i, v in zip((0, 6, 11, 15, 18, 20), pose_diag):
        pc[i] = v
    for i, v in zip((0, 6, 11), vel_diag):
        vc[i] = v
    return mavlink.MAVLink_odometry_message(1, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, 0.0, 0.0,
                                            0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, pc, vc, 0, 0, 0)


def test_odometry_variance_takes_the_reported_diagonal(params):
    """R per group from ODOMETRY: the largest reported variance; a reported 0 (a noiseless source)
    is floored at EXACT_TELEMETRY_STD^2, not replaced by the configured EKF-level noise; NaN or a
    negative entry keeps the configured group; the body rates (NaN from PX4) stay configured."""
    from offboard.flight.estimation import EXACT_TELEMETRY_STD, odometry_variance
    est = DisturbanceEstimator(params, ControllerConfig.load().estimation, 0.1)
    default = est._rdiag_default
    r = odometry_variance(_odometry([4e-6, 4e-6, 9e-6, 1e-6, 1e-6, 4e-6], [1e-4, 1e-4, 2e-4]), est)
    assert r[0:3] == pytest.approx([9e-6] * 3) and r[3:6] == pytest.approx([2e-4] * 3)
    assert r[6:9] == pytest.approx([4e-6] * 3) and np.array_equal(r[9:12], default[9:12])
    r = odometry_variance(_odometry([0.0] * 6, [0.0] * 3), est)
    assert np.array_equal(r[0:9], np.full(9, EXACT_TELEMETRY_STD ** 2)) and EXACT_TELEMETRY_STD <= 1e-4
    r = odometry_variance(_odometry([math.nan, 0.0, 0.0, 1e-6, 1e-6, 1e-6], [-1.0, 1e-4, 1e-4]), est)
    assert np.array_equal(r[0:6], default[0:6]) and r[6:9] == pytest.approx([1e-6] * 3)


def test_noiseless_telemetry_is_trusted_against_gusts(params):
    """A noiseless source reports zero variance: trusted as exact (R floored at 1e-5), the force
    estimate follows the gusts of the helix test above as fast as its process noise allows,
    RMSE 4.3-5.2 mm over three seeds, against 12-15 mm with the configured EKF-level R (2 cm,
    5 cm/s) that the filter used before for a zero report."""
    from offboard.flight.estimation import odometry_variance
    cfg = ControllerConfig.load()
    est = DisturbanceEstimator(params, cfg.estimation, 0.1)
    exact = odometry_variance(_odometry([0.0] * 6, [0.0] * 3), est)
    none = np.zeros(NX)
    trusted = [_gust_helix_rmse_m(params, cfg, seed, noise=none, rdiag=exact) for seed in (1, 2, 3)]
    configured = [_gust_helix_rmse_m(params, cfg, seed, noise=none, rdiag=None) for seed in (1, 2, 3)]
    assert max(trusted) <= 0.007 and max(trusted) < 0.6 * min(configured), (trusted, configured)


def test_estimation_config_is_strict(tmp_path):
    from offboard.config import load_yaml
    base = load_yaml(ControllerConfig.load.__func__.__globals__["default_config_dir"]() / "controller.yaml")
    bad = dict(base, estimation=dict(base["estimation"], forse={}))
    with pytest.raises(ConfigError, match="estimation.forse"):
        ControllerConfig.from_section(Section(bad, "x.yaml"))
    bad = dict(base, estimation=dict(base["estimation"], thrust_scale=dict(min=1.1, max=2.0)))
    with pytest.raises(ConfigError, match="estimation.thrust_scale.min"):
        ControllerConfig.from_section(Section(bad, "x.yaml"))
    bad = dict(base, estimation=dict(base["estimation"], force=dict(gust_time_s=0.0)))
    with pytest.raises(ConfigError, match="estimation.force.gust_time_s"):
        ControllerConfig.from_section(Section(bad, "x.yaml"))
    c = ControllerConfig.from_section(Section(base, "x.yaml"))
    assert c.estimation.enabled and isinstance(c.estimation, EstimationConfig)


def test_mpc_exposes_named_estimates(params):
    mpc = mpc_from_config(params, ControllerConfig.load(), Helix(), 3.0)
    x = np.zeros(NX)
    for k in range(5):
        x = Model(params, 0.1).step(x, mpc.step(x, 0.1 * k).u)
    e = mpc.estimates
    assert len(e.force_world_n) == 3 and len(e.torque_body_nm) == 3 and 0.4 <= e.thrust_scale <= 2.0
    d = e.as_dict()
    assert {"force_world_paper_n", "force_ned_n", "torque_body_frd_nm", "thrust_scale", "drag_n_s_m",
            "hover_thrust_norm", "actuation_delay_s", "samples", "rejected"} <= set(d)
    assert d["samples"] == 4
    assert mpc_from_config(params, cfg_est(enabled=False), Helix(), 3.0).estimates is None


def test_estimation_needs_derivative_tables(params):
    from offboard.control.mpc import MPC
    ref = tabulate(Helix(), params, "flatness", 3.0, tables="states")
    with pytest.raises(ValueError, match="derivative tables"):
        MPC(params, ControllerConfig.load(), ref)
    MPC(params, cfg_est(enabled=False), ref)  # the estimation-free path needs only x_d, u_d


_HASH_SNIPPET = """
import hashlib, sys
import numpy as np
from offboard.control.closed_loop import fly_paper_helix
from offboard.control.mpc import ControllerConfig
from offboard.model.params import VehicleParams
c = ControllerConfig.load()
run = fly_paper_helix(VehicleParams.load(), c.with_(estimation=c.estimation.with_(enabled=False)), 20.0)
print(hashlib.sha256(np.ascontiguousarray(run.u).tobytes()).hexdigest())
"""


@pytest.mark.slow  # a fresh compile of the MPC's kernels: ~30 s
def test_same_bits_compiled_afresh_and_from_the_cache(tmp_path):
    """The kernels give the same plan when compiled in the process and when loaded from numba's
    cache (LLVM's choices in a loop once made them differ): two processes on one empty cache folder."""
    import os
    import subprocess
    import sys
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    runs = [subprocess.run([sys.executable, "-c", _HASH_SNIPPET], env=env, capture_output=True, text=True,
                           check=True, timeout=600).stdout.strip() for _ in range(2)]
    assert runs[0] == runs[1]
    if _same_toolchain():
        assert runs[0] == BASE_FINGERPRINT["helix_flatness"][0]
