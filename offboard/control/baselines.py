"""The paper's two baselines (Section IV): standalone iLQR and conventional NMPC by SQP.

Both follow one interface with the iLQR-MPC adapter: ``step(x, t_s) -> ControlStep``, so one
closed-loop runner (``offboard.compare``) flies all three on the same plant.

Notation (as in ``ilqr``; horizon N, n = 12 states, m = 4 inputs):
  us (N, m)  input plan u_0..u_{N-1}        xs (N+1, n)  its rollout from x_0
  xr (N+1, n), ur (N, m)  reference window x_d, u_d (Eq. 8)
  q, qf (n,), r (m,)  diagonals of Q, Q_f, R (paper Table 1, one row per method)
  A (N, n, n), B (N, n, m)  exact Jacobians of the RK4 map (``rk4_step_jac``)
  lam (N+1, n)  adjoint (co-state) of the single-shooting cost, lam_k = dJ/dx_k

Standalone iLQR (the paper's "iLQR", 10 iterations). The paper does not say how a finite-horizon
iLQR tracks a 20 s path; our reading: from the current state, plan over the horizon N with
10 AL-iLQR iterations (``ILQRSolver``, the same kernel as iLQR-MPC, uniform tau_i = 1), execute that
plan with its feedback gains, u_k = u_bar_k + K_k (x_k - x_bar_k) (the iLQR policy, Eq. 20 with
eps = 0), and re-plan from the measured state when the N inputs are used up. The first plan starts
from Eq. (25); a re-plan starts from the last planned input held over the horizon.

Conventional NMPC (the paper's "MPC": MATLAB fmincon, SQP). Direct single shooting over the N
inputs, the states eliminated by the RK4 rollout; cost Eq. (8) with tau_i = 1; input bounds as
hard bounds of the QP subproblems; solved every step by scipy's SLSQP with the exact gradient of
the cost from the adjoint (backward) recursion
    lam_N = 2 Q_f (x_N - x_d,N),
    g_k   = 2 R (u_k - u_d,k) + B_k^T lam_{k+1},
    lam_k = 2 Q (x_k - x_d,k) + A_k^T lam_{k+1},
warm started with the previous solution shifted one knot (tail: last input); only the first input
is applied, as SLSQP returned it (no clipping, so its own bound handling is what gets measured).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import Bounds, minimize

from offboard.control.ilqr import ILQRSolver, SolverSettings, tau_schedule
from offboard.control.mpc import MPC, initial_sequence
from offboard.model.dynamics import JIT, rk4_step_jac
from offboard.model.params import NU, NX, VehicleParams


@dataclass(frozen=True)
class Weights:
    """Diagonals of Q, R, Q_f (Eq. 8)."""
    q_diag: tuple
    r_diag: tuple
    qf_diag: tuple

    def __post_init__(self):
        if len(self.q_diag) != NX or len(self.qf_diag) != NX or len(self.r_diag) != NU:
            raise ValueError(f"weights need {NX} Q, {NU} R and {NX} Q_f diagonal entries")
        if min(self.r_diag) <= 0.0 or min(self.q_diag) < 0.0 or min(self.qf_diag) < 0.0:
            raise ValueError("weights: R must be positive, Q and Q_f non-negative")


# Paper Table 1 (weight matrices, one row per method) and its MATLAB runtimes.
TABLE1_WEIGHTS = {
    "ilqr": Weights((10, 10, 10, 1, 1, 1, 10, 10, 10, 1, 1, 1), (1,) * NU, (10,) * NX),
    "nmpc": Weights((1, 1, 1, 0.1, 0.1, 0.1, 1, 1, 1, 0.1, 0.1, 0.1), (0.01,) * NU, (10,) * NX),
    "ilqr_mpc": Weights((100, 100, 100, 1, 1, 1, 100, 100, 100, 1, 1, 1), (1,) * NU, (100,) * NX),
}
TABLE1_RUNTIME_S = {"ilqr": 4.12, "nmpc": 14.30, "ilqr_mpc": 10.80}


@dataclass
class ControlStep:
    """One control period of any method."""
    u: np.ndarray            # input applied to the plant, (4,)
    u_command: np.ndarray    # what the method asked for before any clipping, (4,)
    solve_time_s: float      # controller compute time this period (optimization + policy)
    optimized: bool          # an optimization ran this period (False: plan executed)
    iterations: int          # solver iterations this period (0 when only the policy ran)
    status: str              # solver status name ("" when no optimization ran)
    plan_violation: float    # largest bound violation of a plan made this period (0 if none)


# ---------------------------------------------------------------------------------------------
# Standalone iLQR
# ---------------------------------------------------------------------------------------------
class StandaloneILQR:
    """Plan with AL-iLQR, fly the plan with its gains, re-plan when it is used up (module doc)."""

    def __init__(self, params: VehicleParams, reference, *, horizon: int = 40, sample_time_s: float = 0.1,
                 iterations: int = 10, weights: Weights = TABLE1_WEIGHTS["ilqr"],
                 initial: str = "paper_eq25", tau: str = "uniform", tau_alpha: float = 10.0,
                 tau_n: int = 10, settings: SolverSettings | None = None):
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        self.params = params
        self.reference = reference
        self.T = float(sample_time_s)
        self.N = int(horizon)
        self.iterations = int(iterations)
        self.initial = initial
        settings = settings or SolverSettings()
        self.solver = ILQRSolver(params.as_array(), self.T, self.N, weights.q_diag, weights.r_diag,
                                 weights.qf_diag, tau_schedule(tau, self.N, tau_alpha, tau_n),
                                 params.u_min, params.u_max, settings)
        self._xs = np.zeros((self.N + 1, NX))
        self._us = np.zeros((self.N, NU))
        self._K = np.zeros((self.N, NU, NX))
        self.plans = 0
        self.reset()

    def reset(self) -> None:
        self._k = self.N  # plan used up: the next step plans
        self._us0 = initial_sequence(self.initial, self.N, self.T, self.params)
        self.plans = 0

    def step(self, x, t_s: float) -> ControlStep:
        x = np.asarray(x, dtype=float)
        if x.shape != (NX,) or not np.all(np.isfinite(x)):
            raise ValueError(f"iLQR state must be 12 finite values, got {x!r}")
        t0 = time.perf_counter()
        optimized = False
        iters = 0
        status = ""
        viol = 0.0
        if self._k >= self.N:
            s = self.solver
            self.reference.fill(t_s, self.T, s.xr, s.ur)
            s.us[:] = self._us0 if self.plans == 0 else self._us[-1]
            s.reset_multipliers()
            res = s.solve(x, self.iterations)
            if res.failed:
                raise RuntimeError(f"standalone iLQR plan at t = {t_s:.2f} s failed: {res.status.name}")
            self._xs[:] = res.xs
            self._us[:] = res.us
            self._K[:] = res.K
            self._k = 0
            self.plans += 1
            optimized, iters, status, viol = True, res.iterations, res.status.name, res.max_violation
        k = self._k
        # the iLQR policy: u = u_bar + K (x - x_bar)  (Eq. 20 with no feed-forward step)
        u_cmd = self._us[k] + self._K[k] @ (x - self._xs[k])
        u = np.clip(u_cmd, self.params.u_min, self.params.u_max)
        self._k += 1
        dt = time.perf_counter() - t0
        return ControlStep(u=u, u_command=u_cmd, solve_time_s=dt, optimized=optimized, iterations=iters,
                           status=status, plan_violation=viol)


# ---------------------------------------------------------------------------------------------
# iLQR-MPC (the core controller) behind the same interface
# ---------------------------------------------------------------------------------------------
class ILQRMPCAdapter:
    """``MPC`` (paper Algorithm 1) as a ``ControlStep`` producer."""

    def __init__(self, mpc: MPC):
        self.mpc = mpc
        self.params = mpc.params
        self.T = mpc.T
        self.N = mpc.N

    def reset(self) -> None:
        self.mpc.reset()

    def step(self, x, t_s: float) -> ControlStep:
        r = self.mpc.step(x, t_s)
        if r.solve.failed:
            raise RuntimeError(f"iLQR-MPC solve at t = {t_s:.2f} s failed: {r.solve.status.name}")
        return ControlStep(u=r.u, u_command=r.u_unclipped, solve_time_s=r.solve.solve_time_s,
                           optimized=True, iterations=r.solve.iterations, status=r.solve.status.name,
                           plan_violation=r.solve.max_violation)


# ---------------------------------------------------------------------------------------------
# Conventional NMPC: single shooting + SLSQP with the adjoint gradient
# ---------------------------------------------------------------------------------------------
@njit(**JIT)
def shooting_cost_grad(x0, us, xr, ur, q, r, qf, prm, h, xs, A, B, lam, grad, scratch, jscratch):
    """J(us) of Eq. (8) (tau_i = 1) for the rollout of us from x0, and grad = dJ/dus (adjoint).

    xs (N+1, n), A, B, lam (N+1, n), grad (N, m) are outputs; scratch (5, n), jscratch (5, n, n+m).
    """
    N = us.shape[0]
    for i in range(NX):
        xs[0, i] = x0[i]
    J = 0.0
    for k in range(N):
        rk4_step_jac(xs[k], us[k], prm, h, xs[k + 1], A[k], B[k], scratch, jscratch)
        for i in range(NX):
            d = xs[k, i] - xr[k, i]
            J += q[i] * d * d
        for j in range(NU):
            d = us[k, j] - ur[k, j]
            J += r[j] * d * d
    for i in range(NX):
        d = xs[N, i] - xr[N, i]
        J += qf[i] * d * d
        lam[N, i] = 2.0 * qf[i] * d
    # backward (adjoint) recursion
    for k in range(N - 1, -1, -1):
        for j in range(NU):
            s = 2.0 * r[j] * (us[k, j] - ur[k, j])
            for i in range(NX):
                s += B[k, i, j] * lam[k + 1, i]
            grad[k, j] = s
        for i in range(NX):
            s = 2.0 * q[i] * (xs[k, i] - xr[k, i])
            for rr in range(NX):
                s += A[k, rr, i] * lam[k + 1, rr]
            lam[k, i] = s
    return J


@dataclass(frozen=True)
class NMPCSettings:
    """SLSQP options for the conventional NMPC (scipy.optimize.minimize, method="SLSQP")."""
    maxiter: int = 100     # SQP iterations per control step (cap; most steps converge before it)
    ftol: float = 1e-6     # SLSQP's `ftol`: stop when the cost changes by less (absolute)
    warm_start: str = "shift"  # shift the previous solution one knot (tail: last input)

    def __post_init__(self):
        if self.maxiter < 1:
            raise ValueError(f"NMPC maxiter must be >= 1, got {self.maxiter}")
        if not (self.ftol > 0.0 and math.isfinite(self.ftol)):
            raise ValueError(f"NMPC ftol must be a positive number, got {self.ftol}")
        if self.warm_start not in ("shift", "none"):
            raise ValueError(f"NMPC warm_start must be 'shift' or 'none', got {self.warm_start!r}")


@dataclass
class NMPCSolve:
    """What one SLSQP solve produced."""
    us: np.ndarray
    cost: float
    iterations: int
    evaluations: int
    success: bool
    message: str
    solve_time_s: float


class ShootingNMPC:
    """Conventional NMPC: every step, SLSQP over the N inputs with exact gradients (module doc)."""

    def __init__(self, params: VehicleParams, reference, *, horizon: int = 40, sample_time_s: float = 0.1,
                 weights: Weights = TABLE1_WEIGHTS["nmpc"], initial: str = "paper_eq25",
                 settings: NMPCSettings | None = None):
        self.params = params
        self.reference = reference
        self.T = float(sample_time_s)
        self.N = N = int(horizon)
        self.initial = initial
        self.settings = settings or NMPCSettings()
        self.prm = params.as_array()
        self.q = np.array(weights.q_diag, dtype=float)
        self.r = np.array(weights.r_diag, dtype=float)
        self.qf = np.array(weights.qf_diag, dtype=float)
        self.xr = np.zeros((N + 1, NX))
        self.ur = np.zeros((N, NU))
        self.xs = np.zeros((N + 1, NX))
        self.A = np.zeros((N, NX, NX))
        self.B = np.zeros((N, NX, NU))
        self.lam = np.zeros((N + 1, NX))
        self.grad = np.zeros((N, NU))
        self.scratch = np.zeros((5, NX))
        self.jscratch = np.zeros((5, NX, NX + NU))
        self.x0 = np.zeros(NX)
        self.bounds = Bounds(np.full(N * NU, params.u_min), np.full(N * NU, params.u_max))
        self.reset()

    def reset(self) -> None:
        self.us = initial_sequence(self.initial, self.N, self.T, self.params)
        self._started = False
        self.evaluations = 0

    def cost_grad(self, x0, us_flat) -> tuple[float, np.ndarray]:
        """(J, dJ/dU) for the flat input vector U = us.ravel() from x0 (reference window as set)."""
        us = np.ascontiguousarray(us_flat, dtype=float).reshape(self.N, NU)
        J = shooting_cost_grad(np.asarray(x0, dtype=float), us, self.xr, self.ur, self.q, self.r, self.qf,
                               self.prm, self.T, self.xs, self.A, self.B, self.lam, self.grad,
                               self.scratch, self.jscratch)
        return J, self.grad.ravel().copy()

    def solve(self, x0, t_s: float) -> NMPCSolve:
        t0 = time.perf_counter()
        self.reference.fill(t_s, self.T, self.xr, self.ur)
        self.x0[:] = x0
        if self._started and self.settings.warm_start == "shift":
            self.us[:-1] = self.us[1:].copy()
        elif self._started:
            self.us[:] = initial_sequence(self.initial, self.N, self.T, self.params)
        self._started = True
        n_eval = 0

        def fun(U):
            nonlocal n_eval
            n_eval += 1
            return self.cost_grad(self.x0, U)

        U0 = np.clip(self.us.ravel(), self.params.u_min, self.params.u_max)
        res = minimize(fun, U0, jac=True, method="SLSQP", bounds=self.bounds,
                       options=dict(maxiter=self.settings.maxiter, ftol=self.settings.ftol))
        if not np.all(np.isfinite(res.x)):
            raise RuntimeError(f"NMPC (SLSQP) returned non-finite inputs at t = {t_s:.2f} s: {res.message}")
        self.us[:] = res.x.reshape(self.N, NU)
        self.evaluations += n_eval
        return NMPCSolve(us=self.us, cost=float(res.fun), iterations=int(res.nit), evaluations=n_eval,
                         success=bool(res.success), message=str(res.message),
                         solve_time_s=time.perf_counter() - t0)

    def step(self, x, t_s: float) -> ControlStep:
        x = np.asarray(x, dtype=float)
        if x.shape != (NX,) or not np.all(np.isfinite(x)):
            raise ValueError(f"NMPC state must be 12 finite values, got {x!r}")
        sol = self.solve(x, t_s)
        # SLSQP "Iteration limit reached" is the normal real-time outcome; anything else is loud.
        if not sol.success and sol.iterations < self.settings.maxiter:
            raise RuntimeError(f"NMPC (SLSQP) failed at t = {t_s:.2f} s: {sol.message}")
        u = sol.us[0].copy()
        viol = float(max(0.0, np.max(sol.us - self.params.u_max), np.max(self.params.u_min - sol.us)))
        return ControlStep(u=u, u_command=u.copy(), solve_time_s=sol.solve_time_s, optimized=True,
                           iterations=sol.iterations,
                           status="CONVERGED" if sol.success else "MAX_ITERATIONS", plan_violation=viol)


__all__ = ["Weights", "TABLE1_WEIGHTS", "TABLE1_RUNTIME_S", "ControlStep", "StandaloneILQR",
           "ILQRMPCAdapter", "ShootingNMPC", "NMPCSettings", "NMPCSolve", "shooting_cost_grad"]
