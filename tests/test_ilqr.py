"""AL-iLQR (Eq. 5-24): LQ oracle for the backward pass, monotone cost, AL on forced-active bounds."""
import numpy as np
import pytest

from offboard.control.ilqr import (ILQRSolver, SolverSettings, SolveStatus, _backward, _linearize,
                                   plan_cost, tau_schedule)
from offboard.control.mpc import ControllerConfig, initial_sequence
from offboard.control.reference import Helix, tabulate
from offboard.model.params import NU, NX


def make_solver(params, N=20, T=0.1, tau=None, **settings):
    q = np.array([100.0] * 3 + [1.0] * 3 + [100.0] * 3 + [1.0] * 3)
    tau = np.ones(N) if tau is None else tau
    return ILQRSolver(params.as_array(), T, N, q, np.ones(NU), np.full(NX, 100.0), tau,
                      params.u_min, params.u_max, SolverSettings(**settings))


def lq_oracle(s, xs, us):
    """Minimize the second-order model of J about (xs, us) subject to the linearized dynamics,
    as one dense quadratic program in du (numpy), independently of the backward pass."""
    N = s.N
    A, B = s.A, s.B
    # dx = G du (dx_0 = 0)
    G = np.zeros(((N + 1) * NX, N * NU))
    for k in range(N):
        blk = B[k]
        G[(k + 1) * NX:(k + 2) * NX, k * NU:(k + 1) * NU] = blk
        for j in range(k + 1, N):
            blk = A[j] @ blk
            G[(j + 1) * NX:(j + 2) * NX, k * NU:(k + 1) * NU] = blk
    Wx = np.zeros((N + 1) * NX)
    for k in range(N):
        Wx[k * NX:(k + 1) * NX] = 2 * s.tau[k] * s.q
    Wx[N * NX:] = 2 * s.qf
    Wu = np.concatenate([2 * s.tau[k] * s.r for k in range(N)])
    gx = Wx * (xs - s.xr).ravel()
    gu = Wu * (us - s.ur).ravel()
    H = G.T @ (Wx[:, None] * G) + np.diag(Wu)
    g = G.T @ gx + gu
    du = np.linalg.solve(H, -g)
    return du.reshape(N, NU), float(g @ du + 0.5 * du @ H @ du)  # minimizer, model change there


def test_backward_pass_equals_dense_lq_solution(params, rng):
    """With no active bound and gamma = 0, one backward pass gives the exact minimizer of the local
    LQ problem (the finite-horizon Riccati/LQR solution): du_k = k_k + K_k dx_k along dx = A dx + B du."""
    N = 15
    s = make_solver(params, N=N, tau=tau_schedule("decaying", N, 10.0, 5))
    s.xr[:] = rng.normal(scale=0.3, size=s.xr.shape)
    s.ur[:] = params.u_hover + rng.normal(scale=0.2, size=s.ur.shape)
    s.us[:] = params.u_hover + rng.uniform(-0.5, 0.5, size=s.us.shape)
    x0 = rng.normal(scale=0.2, size=NX)
    s.rollout(x0)
    _linearize(s.xs, s.us, s.prm, s.h, s.A, s.B, s.xs_new[0], s.scratch, s.jscratch)
    res = _backward(s.xs, s.us, s.xr, s.ur, s.q, s.r, s.qf, s.tau, s.umin, s.umax, s.lam, s.mu,
                    s.A, s.B, s.K, s.kff, 0.0, s.bw, s.dJ)
    assert res == 0
    du_ref, dJ_ref = lq_oracle(s, s.xs.copy(), s.us.copy())
    dx = np.zeros(NX)
    du = np.zeros((N, NU))
    for k in range(N):
        du[k] = s.kff[k] + s.K[k] @ dx
        dx = s.A[k] @ dx + s.B[k] @ du[k]
    assert np.abs(du - du_ref).max() < 1e-8 * (1 + np.abs(du_ref).max())
    # expected change of Eq. (24) at eps = 1 equals the LQ model's change at its minimizer
    assert dJ_ref < 0.0
    assert s.dJ[0] + s.dJ[1] == pytest.approx(dJ_ref, rel=1e-8)


def test_backward_pass_reports_a_non_finite_gain_anywhere(params):
    """A NaN in one column of A (here the yaw column, j = 8) reaches only K[:, :, 8], V_x[8] and
    row/column 8 of V_xx; k and V_xx[0, 0] stay finite. The pass must still say non-finite (2)."""
    N = 1
    s = make_solver(params, N=N)
    s.us[:] = params.u_hover + 0.1
    s.rollout(np.zeros(NX))
    _linearize(s.xs, s.us, s.prm, s.h, s.A, s.B, s.xs_new[0], s.scratch, s.jscratch)
    s.A[0, 0, 8] = np.nan
    res = _backward(s.xs, s.us, s.xr, s.ur, s.q, s.r, s.qf, s.tau, s.umin, s.umax, s.lam, s.mu,
                    s.A, s.B, s.K, s.kff, 0.0, s.bw, s.dJ)
    assert np.all(np.isfinite(s.kff)) and not np.all(np.isfinite(s.K))
    assert res == 2


def test_accepted_iterations_never_increase_cost(params):
    N = 40
    cfg = ControllerConfig()
    s = make_solver(params, N=N, tau=cfg.tau(), al_update=False)
    ref = tabulate(Helix(), params, "zero_angle", 10.0)
    ref.fill(0.0, 0.1, s.xr, s.ur)
    s.us[:] = initial_sequence("paper_eq25", N, 0.1, params)
    x0 = np.zeros(NX)
    costs = []
    for _ in range(15):
        r = s.solve(x0, max_iter=1)
        assert np.isfinite(r.cost)
        if r.accepted_steps:
            assert r.cost < r.cost_initial
        else:
            assert r.cost == r.cost_initial
        costs.append(r.cost)
    assert np.all(np.diff(costs) <= 1e-9 * costs[0])
    assert costs[-1] < 0.2 * costs[0]


def test_forced_active_bounds_end_within_tolerance(params):
    """A climb at 15 m/s^2 exceeds what u_max allows (4 alpha u_max / m - g = 9.79 m/s^2): the
    unconstrained optimum violates u_max; after AL updates the plan's violation is small."""
    N = 30
    T = 0.1
    t = T * np.arange(N + 1)
    xr = np.zeros((N + 1, NX))
    xr[:, 2] = 0.5 * 15.0 * t**2
    xr[:, 5] = 15.0 * t

    def run(al_update, iters):
        s = make_solver(params, N=N, al_update=al_update, kappa=5.0)
        s.xr[:] = xr
        s.ur[:] = params.u_hover
        s.us[:] = params.u_hover
        return s.solve(np.zeros(NX), max_iter=iters)

    plain = run(False, 60)
    al = run(True, 60)
    assert plain.max_violation > 1.0          # the bound really is forced active
    assert al.max_violation < 2e-2            # stated tolerance after the AL updates
    assert al.al_updates >= 3
    assert not al.failed


def test_non_finite_start_reports_status(params):
    s = make_solver(params, N=10)
    s.us[:] = params.u_hover
    s.xr[:] = 0.0
    r = s.solve(np.full(NX, np.nan))
    assert r.status is SolveStatus.NON_FINITE and r.failed


def test_regularization_cap_reports_failure(params):
    """A negative input weight makes Q~uu indefinite whatever gamma on V'xx does at the last knot."""
    N = 5
    s = ILQRSolver(params.as_array(), 0.1, N, np.ones(NX), -np.ones(NU), np.ones(NX), np.ones(N),
                   params.u_min, params.u_max, SolverSettings(gamma_max=1e3))
    s.us[:] = params.u_hover
    r = s.solve(np.zeros(NX), max_iter=2)
    assert r.status is SolveStatus.REGULARIZATION_CAP and r.failed


def test_tau_schedules():
    lit = tau_schedule("paper_literal", 40, 10.0, 10)
    dec = tau_schedule("decaying", 40, 10.0, 10)
    assert np.all(lit[:11] == 1.0) and lit[11] == pytest.approx(400 / 11) and lit[39] == pytest.approx(400 / 39)
    assert np.all(dec[:11] == 1.0) and np.all(np.diff(dec[10:]) < 0) and dec[39] == pytest.approx(10 / 39)
    with pytest.raises(ValueError):
        tau_schedule("nope", 40, 10.0, 10)


def test_plan_cost_counts_al_penalty(params):
    N = 3
    xs = np.zeros((N + 1, NX))
    us = np.full((N, NU), params.u_hover)
    z = np.zeros((N, 2 * NU))
    base = plan_cost(xs, us, xs, us, np.ones(NX), np.ones(NU), np.ones(NX), np.ones(N),
                     np.zeros(NU), np.full(NU, 7.0), z, np.ones((N, 2 * NU)))
    assert base == 0.0
    us[1, 2] = 8.0  # 1 above u_max: mu/2 c^2 = 0.5, plus R (8 - 3.504)^2
    c = plan_cost(xs, us, xs, np.full((N, NU), params.u_hover), np.ones(NX), np.ones(NU), np.ones(NX),
                  np.ones(N), np.zeros(NU), np.full(NU, 7.0), z, np.ones((N, 2 * NU)))
    assert c == pytest.approx(0.5 + (8.0 - params.u_hover) ** 2)


def test_rollouts_linearized_in_the_same_pass_match_the_separate_linearization(params, rng):
    """``rollout_lin`` and the line search's full step with ``lin`` give the states of the plain
    RK4 passes and the Jacobians ``_linearize`` computes at them (what the next iteration uses)."""
    from offboard.control.ilqr import _forward, rollout, rollout_lin
    s = make_solver(params, N=25)
    x0 = rng.normal(scale=0.3, size=NX)
    us = initial_sequence("hover", s.N, s.h, params) + rng.normal(scale=0.3, size=(s.N, NU))
    xs_plain, xs_lin = np.zeros((s.N + 1, NX)), np.zeros((s.N + 1, NX))
    rollout(x0, us.copy(), xs_plain, xs_plain, s.K, 0.0, s.prm, s.h, s.scratch)
    rollout_lin(x0, us.copy(), xs_lin, xs_lin, s.K, 0.0, s.prm, s.h, s.A, s.B, s.scratch, s.jscratch)
    np.testing.assert_allclose(xs_lin, xs_plain, rtol=0, atol=1e-12)
    A_ref, B_ref = np.zeros_like(s.A), np.zeros_like(s.B)
    _linearize(xs_lin, us, s.prm, s.h, A_ref, B_ref, np.zeros(NX), s.scratch, s.jscratch)
    np.testing.assert_allclose(s.A, A_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.B, B_ref, rtol=0, atol=1e-12)
    # a forward pass (Eq. 23) with gains: the same with and without the Jacobians
    K = rng.normal(scale=0.1, size=s.K.shape)
    kff = rng.normal(scale=0.1, size=s.kff.shape)
    out = []
    for lin in (False, True):
        xs_new, us_new = np.zeros_like(xs_lin), np.zeros_like(us)
        A, B = np.zeros_like(s.A), np.zeros_like(s.B)
        _forward(x0, xs_lin, us, K, kff, 0.5, xs_new, us_new, s.prm, s.h, s.scratch, lin, A, B, s.jscratch)
        out.append((xs_new, us_new, A, B))
    np.testing.assert_allclose(out[1][0], out[0][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[1][1], out[0][1], rtol=0, atol=1e-12)  # through K (x^ - x)
    _linearize(out[1][0], out[1][1], s.prm, s.h, A_ref, B_ref, np.zeros(NX), s.scratch, s.jscratch)
    np.testing.assert_allclose(out[1][2], A_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[1][3], B_ref, rtol=0, atol=1e-12)
    assert not out[0][2].any()  # without lin, A and B are not touched
