"""Augmented-Lagrangian iLQR (paper Section III-A to III-C, Eq. 5-24).

Notation (shapes for horizon N, n = 12 states, m = 4 inputs):
  xs (N+1, n)  state plan x_0..x_N        us (N, m)  input plan u_0..u_{N-1}
  xr (N+1, n)  reference x_d              ur (N, m)  reference u_d
  q, qf (n,), r (m,)  diagonals of Q, Q_f, R (Eq. 8: l = |x - x_d|^2_Q + |u - u_d|^2_R)
  tau (N,)     stage weights tau_i (Eq. 12)
  lam, mu (N, 2m)  AL multipliers and penalties, one per bound: j < m is u_j - u_max_j <= 0,
               j >= m is u_min_j - u_j <= 0 (Eq. 6 split into 8 inequalities per stage)
  A (N, n, n), B (N, n, m)   Jacobians of the RK4 map at the plan
  K (N, m, n), kff (N, m)    feedback and feed-forward gains (Eq. 18/21)
  gamma        regularization on V'_xx (Eq. 21)
The AL penalty of Eq. (9) per inequality c: lam c + mu/2 c^2 when "c > 0 or lam > 0" (Eq. 10).

``al_ilqr`` is one compiled, allocation-free kernel; ``ILQRSolver`` owns the workspace (allocated
once) and returns a ``SolveResult``.
"""
from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from offboard.config import setting
from offboard.model.dynamics import JIT, rk4_step, rk4_step_jac
from offboard.model.params import NU, NX

# cfg array layout (floats handed to the kernel)
C_MAX_ITER, C_GAMMA0, C_GAMMA_MIN, C_GAMMA_MAX, C_GAMMA_FACTOR = 0, 1, 2, 3, 4
C_EPS0, C_EPS_FACTOR, C_EPS_MIN, C_Z_MIN = 5, 6, 7, 8
C_KAPPA, C_MU_MAX, C_VIOL_TOL, C_AL_UPDATE, C_CONV_TOL = 9, 10, 11, 12, 13
N_CFG = 14

# stats array layout (kernel outputs)
S_STATUS, S_ITERS, S_COST, S_COST0, S_GAMMA, S_VIOL, S_LS_TRIES, S_ACCEPTED, S_AL_UPDATES = range(9)
S_EXPECTED, S_REG_RAISES = 9, 10
N_STATS = 11

ST_OK, ST_MAX_ITER, ST_LINE_SEARCH_FAILED, ST_REG_CAP, ST_NON_FINITE = 0, 1, 2, 3, 4


class SolveStatus(enum.IntEnum):
    CONVERGED = ST_OK               # expected reduction below tolerance
    MAX_ITERATIONS = ST_MAX_ITER    # iteration budget used (normal in MPC: 2 iterations)
    LINE_SEARCH_FAILED = ST_LINE_SEARCH_FAILED  # no step size reduced the cost; plan unchanged
    REGULARIZATION_CAP = ST_REG_CAP  # Q~uu not positive definite up to gamma_max: failure
    NON_FINITE = ST_NON_FINITE      # NaN/Inf in the rollout or the backward pass: failure

    @property
    def failed(self) -> bool:
        return self in (SolveStatus.REGULARIZATION_CAP, SolveStatus.NON_FINITE)


@njit(**dict(JIT, fastmath=False))
def _finite(v):
    """math.isfinite without fast-math: under the kernels' flags LLVM may fold the test of a sum
    that is NaN to True."""
    return math.isfinite(v)


@njit(**JIT)
def stage_cost(x, u, xr, ur, q, r, tau_i):
    """tau_i l_i of Eq. (8)."""
    c = 0.0
    for i in range(NX):
        d = x[i] - xr[i]
        c += q[i] * d * d
    for j in range(NU):
        d = u[j] - ur[j]
        c += r[j] * d * d
    return tau_i * c


@njit(**JIT)
def al_penalty(u, umin, umax, lam, mu):
    """C(u) of Eq. (9)-(10), bounds split into 2m inequalities."""
    c = 0.0
    for j in range(NU):
        cu = u[j] - umax[j]
        if cu > 0.0 or lam[j] > 0.0:
            c += lam[j] * cu + 0.5 * mu[j] * cu * cu
        cl = umin[j] - u[j]
        if cl > 0.0 or lam[NU + j] > 0.0:
            c += lam[NU + j] * cl + 0.5 * mu[NU + j] * cl * cl
    return c


@njit(**JIT)
def plan_cost(xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu):
    """J of Eq. (7): sum tau_i l_i + l_N + sum C(u_i)."""
    N = us.shape[0]
    J = 0.0
    for k in range(N):
        J += stage_cost(xs[k], us[k], xr[k], ur[k], q, r, tau[k])
        J += al_penalty(us[k], umin, umax, lam[k], mu[k])
    for i in range(NX):
        d = xs[N, i] - xr[N, i]
        J += qf[i] * d * d
    return J


@njit(**JIT)
def max_violation(us, umin, umax):
    """Largest bound violation of a plan (0 when all inputs lie within bounds)."""
    v = 0.0
    for k in range(us.shape[0]):
        for j in range(NU):
            a = us[k, j] - umax[j]
            b = umin[j] - us[k, j]
            if a > v:
                v = a
            if b > v:
                v = b
    return v


@njit(**JIT)
def _add_feedback(us, xs, xs_ref_fb, K, fb_gain, k):
    """us_k += fb_gain K_k (x_k - xs_ref_fb_k) (a rollout's feedback on a shifted plan)."""
    for j in range(NU):
        s = 0.0
        for i in range(NX):
            s += K[k, j, i] * (xs[k, i] - xs_ref_fb[k, i])
        us[k, j] += fb_gain * s


@njit(**JIT)
def rollout(x0, us, xs, xs_ref_fb, K, fb_gain, prm, h, scratch):
    """xs = states of applying u_k + fb_gain K_k (x_k - xs_ref_fb_k); writes the applied us back."""
    N = us.shape[0]
    for i in range(NX):
        xs[0, i] = x0[i]
    for k in range(N):
        if fb_gain != 0.0:
            _add_feedback(us, xs, xs_ref_fb, K, fb_gain, k)
        rk4_step(xs[k], us[k], prm, h, xs[k + 1], scratch)


@njit(**JIT)
def rollout_lin(x0, us, xs, xs_ref_fb, K, fb_gain, prm, h, A, B, scratch, jscratch):
    """``rollout`` with the Jacobians of every step into A, B (``_linearize`` of the result, in
    the same pass: the RK4 stages are evaluated once)."""
    N = us.shape[0]
    for i in range(NX):
        xs[0, i] = x0[i]
    for k in range(N):
        if fb_gain != 0.0:
            _add_feedback(us, xs, xs_ref_fb, K, fb_gain, k)
        rk4_step_jac(xs[k], us[k], prm, h, xs[k + 1], A[k], B[k], scratch, jscratch)


@njit(**JIT)
def _linearize(xs, us, prm, h, A, B, xtmp, scratch, jscratch):
    N = us.shape[0]
    for k in range(N):
        rk4_step_jac(xs[k], us[k], prm, h, xtmp, A[k], B[k], scratch, jscratch)


@njit(**JIT)
def _chol4(M, L):
    """Cholesky of a 4x4 SPD matrix into lower L; False when not positive definite."""
    for i in range(NU):
        for j in range(i + 1):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not (s > 1e-12):
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, NU):
            L[i, j] = 0.0
    return True


@njit(**JIT)
def _chol4_solve(L, b, out):
    """out = -(L L^T)^-1 b."""
    y0 = b[0] / L[0, 0]
    y1 = (b[1] - L[1, 0] * y0) / L[1, 1]
    y2 = (b[2] - L[2, 0] * y0 - L[2, 1] * y1) / L[2, 2]
    y3 = (b[3] - L[3, 0] * y0 - L[3, 1] * y1 - L[3, 2] * y2) / L[3, 3]
    z3 = y3 / L[3, 3]
    z2 = (y2 - L[3, 2] * z3) / L[2, 2]
    z1 = (y1 - L[2, 1] * z2 - L[3, 1] * z3) / L[1, 1]
    z0 = (y0 - L[1, 0] * z1 - L[2, 0] * z2 - L[3, 0] * z3) / L[0, 0]
    out[0] = -z0
    out[1] = -z1
    out[2] = -z2
    out[3] = -z3


@njit(**JIT)
def _ax12(c, a, M, r):
    """The 12-tuple c + a M[r, :] (a row kept in registers; the element order of a loop)."""
    return (c[0] + a * M[r, 0], c[1] + a * M[r, 1], c[2] + a * M[r, 2], c[3] + a * M[r, 3],
            c[4] + a * M[r, 4], c[5] + a * M[r, 5], c[6] + a * M[r, 6], c[7] + a * M[r, 7],
            c[8] + a * M[r, 8], c[9] + a * M[r, 9], c[10] + a * M[r, 10], c[11] + a * M[r, 11])


@njit(**JIT)
def _ax12_tail9(c, a, M, r):
    """c + a M[r, :] on columns 3..11 (M[r, :3] known zero)."""
    return (c[0], c[1], c[2], c[3] + a * M[r, 3],
            c[4] + a * M[r, 4], c[5] + a * M[r, 5], c[6] + a * M[r, 6], c[7] + a * M[r, 7],
            c[8] + a * M[r, 8], c[9] + a * M[r, 9], c[10] + a * M[r, 10], c[11] + a * M[r, 11])


@njit(**JIT)
def _ax12_tail6(c, a, M, r):
    """c + a M[r, :] on columns 6..11."""
    return (c[0], c[1], c[2], c[3], c[4], c[5], c[6] + a * M[r, 6], c[7] + a * M[r, 7],
            c[8] + a * M[r, 8], c[9] + a * M[r, 9], c[10] + a * M[r, 10], c[11] + a * M[r, 11])


@njit(**JIT)
def _ax12_tail3(c, a, M, r):
    """c + a M[r, :] on columns 9..11."""
    return (c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8],
            c[9] + a * M[r, 9], c[10] + a * M[r, 10], c[11] + a * M[r, 11])


@njit(**JIT)
def _ax9(c, a, M, r):
    """The 9-tuple c + a M[r, 3:12]."""
    return (c[0] + a * M[r, 3], c[1] + a * M[r, 4], c[2] + a * M[r, 5], c[3] + a * M[r, 6],
            c[4] + a * M[r, 7], c[5] + a * M[r, 8], c[6] + a * M[r, 9], c[7] + a * M[r, 10],
            c[8] + a * M[r, 11])


@njit(**JIT)
def _ax3(c, a, M, r):
    """The 3-tuple c + a M[r, 9:12]."""
    return (c[0] + a * M[r, 9], c[1] + a * M[r, 10], c[2] + a * M[r, 11])


@njit(**JIT)
def _ax4(c, a, M, r):
    """The 4-tuple c + a M[r, :4]."""
    return (c[0] + a * M[r, 0], c[1] + a * M[r, 1], c[2] + a * M[r, 2], c[3] + a * M[r, 3])


@njit(**JIT)
def _add12(c, M, r):
    """c + M[r, :] (a product with an identity row)."""
    return (c[0] + M[r, 0], c[1] + M[r, 1], c[2] + M[r, 2], c[3] + M[r, 3], c[4] + M[r, 4], c[5] + M[r, 5],
            c[6] + M[r, 6], c[7] + M[r, 7], c[8] + M[r, 8], c[9] + M[r, 9], c[10] + M[r, 10], c[11] + M[r, 11])


@njit(**JIT)
def _unit12(i, d):
    """The 12-tuple d e_i."""
    return (d if i == 0 else 0.0, d if i == 1 else 0.0, d if i == 2 else 0.0, d if i == 3 else 0.0,
            d if i == 4 else 0.0, d if i == 5 else 0.0, d if i == 6 else 0.0, d if i == 7 else 0.0,
            d if i == 8 else 0.0, d if i == 9 else 0.0, d if i == 10 else 0.0, d if i == 11 else 0.0)


@njit(**JIT)
def _st12(out, i, c):
    """out[i, :] = the 12-tuple c."""
    out[i, 0] = c[0]
    out[i, 1] = c[1]
    out[i, 2] = c[2]
    out[i, 3] = c[3]
    out[i, 4] = c[4]
    out[i, 5] = c[5]
    out[i, 6] = c[6]
    out[i, 7] = c[7]
    out[i, 8] = c[8]
    out[i, 9] = c[9]
    out[i, 10] = c[10]
    out[i, 11] = c[11]


@njit(**JIT)
def _backward(xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu, A, B, K, kff, gamma, bw, dJ):
    """Backward pass, Eq. (16), (21), (22). Returns 0 ok, 1 not PD, 2 non-finite (any entry of
    k, K, V_x or V_xx at any stage).

    Exploits the structure of A: the RK4 map of Eq. (1) is block upper triangular in the blocks
    (position, velocity, angles, rates), so column j of A is zero below row 3 (j // 3 + 1), and
    its position and angle diagonal blocks are the identity (nothing in Eq. 1 depends on the
    position; the angles' derivatives are the rates, whose derivatives do not depend on the
    angles): a product with one of their ones is an addition, with their zeros nothing.
    dJ[0] = sum k^T Q_u, dJ[1] = 1/2 sum k^T Q~uu k (Eq. 24).
    """
    N = us.shape[0]
    Vx = bw[0, 0]
    Vxx = bw[1]
    VA = bw[2]
    Qxx = bw[3]
    VB = bw[4, :, :NU]
    Qux = bw[5, :NU, :]
    Quu = bw[6, :NU, :NU]
    Lc = bw[7, :NU, :NU]
    Qx = bw[0, 1]
    Qu = bw[0, 2, :NU]
    lu = bw[0, 3, :NU]
    colk = bw[8, :NU, :]
    kk = bw[0, 4, :NU]
    dJ[0] = 0.0
    dJ[1] = 0.0
    for i in range(NX):
        d = xs[N, i] - xr[N, i]
        Vx[i] = 2.0 * qf[i] * d
        for j in range(NX):
            Vxx[i, j] = 0.0
        Vxx[i, i] = 2.0 * qf[i]
    for k in range(N - 1, -1, -1):
        Ak = A[k]
        Bk = B[k]
        tk = tau[k]
        # AL gradient and Hessian (Eq. 9-10); lu = tau l_u + C_u, Quu starts at tau l_uu + C_uu
        for j in range(NU):
            lu[j] = 2.0 * tk * r[j] * (us[k, j] - ur[k, j])
            for i in range(NU):
                Quu[j, i] = 0.0
            Quu[j, j] = 2.0 * tk * r[j]
            cu = us[k, j] - umax[j]
            if cu > 0.0 or lam[k, j] > 0.0:
                lu[j] += lam[k, j] + mu[k, j] * cu
                Quu[j, j] += mu[k, j]
            cl = umin[j] - us[k, j]
            if cl > 0.0 or lam[k, NU + j] > 0.0:
                lu[j] -= lam[k, NU + j] + mu[k, NU + j] * cl
                Quu[j, j] += mu[k, NU + j]
        # The products below keep each row in registers (12-tuples: ``_ax12`` and its tails) and
        # skip the known zeros of A: A[r, j] = 0 unless j >= 3 (r // 3); in the identity blocks
        # (rows 0-2, 6-8) only A[r, r] = 1, an addition. Every element's sum keeps ascending r.
        # VA = V'xx A
        for i in range(NX):
            c = (0.0,) * 9  # columns 3..11: rows 0..5 of A, the angle block's identity, the rates
            for rr in range(6):
                c = _ax9(c, Vxx[i, rr], Ak, rr)
            c = (c[0], c[1], c[2], c[3] + Vxx[i, 6], c[4] + Vxx[i, 7], c[5] + Vxx[i, 8], c[6], c[7], c[8])
            w = (c[6], c[7], c[8])
            for rr in range(6, NX):
                w = _ax3(w, Vxx[i, rr], Ak, rr)
            _st12(VA, i, (Vxx[i, 0], Vxx[i, 1], Vxx[i, 2], c[0], c[1], c[2], c[3], c[4], c[5], w[0], w[1], w[2]))
        # Qxx = tau l_xx + A^T V'xx A ; Qx = tau l_x + A^T V'x  (Eq. 16), row i from A's column i;
        # Qxx is symmetric: row i only from its block's first column on (the upper part read below)
        for i in range(NX):
            d = 2.0 * tk * q[i]
            g = d * (xs[k, i] - xr[k, i])
            c = _unit12(i, d)
            blk = i // 3
            if blk == 0:
                c = _add12(c, VA, i)
                g += Vx[i]
            elif blk == 1:
                for rr in range(6):
                    a = Ak[rr, i]
                    c = _ax12_tail9(c, a, VA, rr)
                    g += a * Vx[rr]
            elif blk == 2:
                for rr in range(6):
                    a = Ak[rr, i]
                    c = _ax12_tail6(c, a, VA, rr)
                    g += a * Vx[rr]
                c = _add12(c, VA, i)
                g += Vx[i]
            else:
                for rr in range(NX):
                    a = Ak[rr, i]
                    c = _ax12_tail3(c, a, VA, rr)
                    g += a * Vx[rr]
            _st12(Qxx, i, c)
            Qx[i] = g
        # Qu = tau l_u + C_u + B^T V'x
        for j in range(NU):
            s = lu[j]
            for rr in range(NX):
                s += Bk[rr, j] * Vx[rr]
            Qu[j] = s
        # VB = (V'xx + gamma I) B
        for i in range(NX):
            b = (gamma * Bk[i, 0], gamma * Bk[i, 1], gamma * Bk[i, 2], gamma * Bk[i, 3])
            for rr in range(NX):
                b = _ax4(b, Vxx[i, rr], Bk, rr)
            VB[i, 0] = b[0]
            VB[i, 1] = b[1]
            VB[i, 2] = b[2]
            VB[i, 3] = b[3]
        # Q~uu = tau l_uu + C_uu + B^T (V'xx + gamma I) B ; Q~ux = B^T (V'xx + gamma I) A  (Eq. 21)
        for a in range(NU):
            b = (Quu[a, 0], Quu[a, 1], Quu[a, 2], Quu[a, 3])
            for rr in range(NX):
                b = _ax4(b, Bk[rr, a], VB, rr)
            Quu[a, 0] = b[0]
            Quu[a, 1] = b[1]
            Quu[a, 2] = b[2]
            Quu[a, 3] = b[3]
            c = (0.0,) * 12
            for rr in range(3):
                c = _ax12(c, VB[rr, a], Ak, rr)
            for rr in range(3, 6):
                c = _ax12_tail9(c, VB[rr, a], Ak, rr)
            for rr in range(6, 9):
                c = _ax12_tail6(c, VB[rr, a], Ak, rr)
            for rr in range(9, NX):
                c = _ax12_tail3(c, VB[rr, a], Ak, rr)
            _st12(Qux, a, c)
        for a in range(NU):
            for b in range(a + 1, NU):
                m = 0.5 * (Quu[a, b] + Quu[b, a])
                Quu[a, b] = m
                Quu[b, a] = m
        if not _chol4(Quu, Lc):
            for a in range(NU):
                for b in range(NU):
                    if not _finite(Quu[a, b]):
                        return 2
            return 1
        # k = -Q~uu^-1 Q_u, K = -Q~uu^-1 Q~ux  (Eq. 21)
        _chol4_solve(Lc, Qu, kk)
        probe = 0.0  # sum of every gain and value entry of this stage: NaN/Inf anywhere shows
        for j in range(NX):
            for a in range(NU):
                colk[a, 0] = Qux[a, j]
            _chol4_solve(Lc, colk[:, 0], colk[:, 1])
            for a in range(NU):
                K[k, a, j] = colk[a, 1]
                probe += colk[a, 1]
        d1 = 0.0
        d2 = 0.0
        for a in range(NU):
            kff[k, a] = kk[a]
            d1 += kk[a] * Qu[a]
            s = 0.0
            for b in range(NU):
                s += Quu[a, b] * kk[b]
            d2 += 0.5 * kk[a] * s
        dJ[0] += d1
        dJ[1] += d2
        # Eq. (22). With k, K from Q~uu: K^T Q~uu k + K^T Q_u = 0 and K^T Q~uu K + K^T Q~ux = 0,
        # so V_x = Q_x + Q~ux^T k and V_xx = Q_xx + Q~ux^T K exactly.
        for i in range(NX):
            s = Qx[i]
            for a in range(NU):
                s += Qux[a, i] * kk[a]
            Vx[i] = s
            probe += s
        # VA <- Q~ux^T K (symmetric: its upper part, by block as Qxx), then V_xx = Q_xx + Q~ux^T K
        # from the upper parts, mirrored
        Kk = K[k]
        for i in range(NX):
            c = (0.0,) * 12
            blk = i // 3
            for a in range(NU):
                qa = Qux[a, i]
                if blk == 0:
                    c = _ax12(c, qa, Kk, a)
                elif blk == 1:
                    c = _ax12_tail9(c, qa, Kk, a)
                elif blk == 2:
                    c = _ax12_tail6(c, qa, Kk, a)
                else:
                    c = _ax12_tail3(c, qa, Kk, a)
            _st12(VA, i, c)
        for i in range(NX):
            for j in range(i, NX):
                v = Qxx[i, j] + VA[i, j]
                Vxx[i, j] = v
                Vxx[j, i] = v
                probe += v
        if not _finite(probe + kk[0] + kk[1] + kk[2] + kk[3]):
            return 2
    return 0


@njit(**JIT)
def _forward(x0, xs, us, K, kff, eps, xs_new, us_new, prm, h, scratch, lin, A, B, jscratch):
    """Eq. (23): u^_k = u_k + eps k_k + K_k (x^_k - x_k), x^_{k+1} = F(x^_k, u^_k); with lin the
    Jacobians of the new plan into A, B as well (the next iteration's linearization)."""
    N = us.shape[0]
    for i in range(NX):
        xs_new[0, i] = x0[i]
    for k in range(N):
        for j in range(NU):
            s = us[k, j] + eps * kff[k, j]
            for i in range(NX):
                s += K[k, j, i] * (xs_new[k, i] - xs[k, i])
            us_new[k, j] = s
        if lin:
            rk4_step_jac(xs_new[k], us_new[k], prm, h, xs_new[k + 1], A[k], B[k], scratch, jscratch)
        else:
            rk4_step(xs_new[k], us_new[k], prm, h, xs_new[k + 1], scratch)


@njit(**JIT)
def _al_update(us, umin, umax, lam, mu, kappa, mu_max, tol):
    """Eq. (11): lam+ = max(0, lam + mu c); mu+ = kappa mu where the bound is violated."""
    N = us.shape[0]
    for k in range(N):
        for j in range(NU):
            for side in range(2):
                idx = j + side * NU
                if side == 0:
                    c = us[k, j] - umax[j]
                else:
                    c = umin[j] - us[k, j]
                v = lam[k, idx] + mu[k, idx] * c
                lam[k, idx] = v if v > 0.0 else 0.0
                if c > tol:
                    m = mu[k, idx] * kappa
                    mu[k, idx] = m if m < mu_max else mu_max


@njit(**JIT)
def _regularized_backward(xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu, A, B, K, kff, gamma,
                          bw, dJ, cfg, stats):
    """Backward pass, raising gamma until Q~uu is positive definite (Eq. 21).
    Returns (ST_MAX_ITER = gains ready | ST_NON_FINITE | ST_REG_CAP, gamma)."""
    while True:
        res = _backward(xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu, A, B, K, kff, gamma, bw, dJ)
        if res == 0:
            return ST_MAX_ITER, gamma
        if res == 2:
            return ST_NON_FINITE, gamma
        gamma = max(cfg[C_GAMMA_MIN], gamma * cfg[C_GAMMA_FACTOR])
        stats[S_REG_RAISES] += 1.0
        if gamma > cfg[C_GAMMA_MAX]:
            return ST_REG_CAP, gamma


@njit(**JIT)
def _line_search(x0, xs, us, K, kff, J, dJ, xs_new, us_new, xr, ur, q, r, qf, tau, umin, umax, lam, mu,
                 prm, h, cfg, stats, scratch, lin, A, B, jscratch):
    """Backtracking on eps with the ratio z of Eq. (24); the accepted plan is left in (xs_new,
    us_new). lin: the full step (eps_initial) also linearizes its plan into A, B (A, B are free:
    the backward pass is done). Returns (accepted, its cost, A, B hold the accepted plan's
    Jacobians)."""
    eps = cfg[C_EPS0]
    first = True
    while eps >= cfg[C_EPS_MIN]:
        stats[S_LS_TRIES] += 1.0
        with_lin = lin and first
        _forward(x0, xs, us, K, kff, eps, xs_new, us_new, prm, h, scratch, with_lin, A, B, jscratch)
        first = False
        Jn = plan_cost(xs_new, us_new, xr, ur, q, r, qf, tau, umin, umax, lam, mu)
        expected = -(eps * dJ[0] + eps * eps * dJ[1])
        if _finite(Jn) and expected > 0.0:
            z = (J - Jn) / expected
            if z > cfg[C_Z_MIN] and Jn < J:
                return True, Jn, with_lin
        eps *= cfg[C_EPS_FACTOR]
    return False, J, False


@njit(**JIT)
def _iteration(x0, xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu, A, B, K, kff,
               xs_new, us_new, prm, h, cfg, stats, scratch, jscratch, bw, dJ, J, gamma, linearized, more):
    """One AL-iLQR iteration (Algorithm 1, lines 6-15). Returns (status, J, gamma, A and B hold
    the Jacobians of the plan): status ST_MAX_ITER (step taken), ST_LINE_SEARCH_FAILED (plan
    unchanged) or a final status (ST_OK, ST_NON_FINITE, ST_REG_CAP). linearized: A, B already
    hold the plan's Jacobians; more: another iteration follows (the line search's full step
    linearizes its plan for it)."""
    if not linearized:
        _linearize(xs, us, prm, h, A, B, xs_new[0], scratch, jscratch)
    status, gamma = _regularized_backward(xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu, A, B, K, kff,
                                          gamma, bw, dJ, cfg, stats)
    if status != ST_MAX_ITER:
        return status, J, gamma, True
    expected_full = -(dJ[0] + dJ[1])
    stats[S_EXPECTED] = expected_full
    if expected_full < cfg[C_CONV_TOL] * (1.0 + abs(J)):
        return ST_OK, J, gamma, True
    accepted, Jn, lin_new = _line_search(x0, xs, us, K, kff, J, dJ, xs_new, us_new, xr, ur, q, r, qf, tau, umin,
                                         umax, lam, mu, prm, h, cfg, stats, scratch, more, A, B, jscratch)
    if accepted:
        for k in range(xs.shape[0]):
            for i in range(NX):
                xs[k, i] = xs_new[k, i]
        for k in range(us.shape[0]):
            for j in range(NU):
                us[k, j] = us_new[k, j]
        J = Jn
        stats[S_ACCEPTED] += 1.0
        gamma = gamma / cfg[C_GAMMA_FACTOR]
        if gamma < cfg[C_GAMMA_MIN]:
            gamma = 0.0
        status = ST_MAX_ITER
    else:
        gamma = max(cfg[C_GAMMA_MIN], gamma * cfg[C_GAMMA_FACTOR])
        stats[S_REG_RAISES] += 1.0
        if gamma > cfg[C_GAMMA_MAX]:
            return ST_REG_CAP, J, gamma, False
        status = ST_LINE_SEARCH_FAILED
    # Algorithm 1 line 15: update the multipliers when the plan violates a bound
    if cfg[C_AL_UPDATE] > 0.0 and max_violation(us, umin, umax) > cfg[C_VIOL_TOL]:
        _al_update(us, umin, umax, lam, mu, cfg[C_KAPPA], cfg[C_MU_MAX], cfg[C_VIOL_TOL])
        stats[S_AL_UPDATES] += 1.0
        J = plan_cost(xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu)
    return status, J, gamma, lin_new


@njit(**JIT)
def al_ilqr(x0, xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu, A, B, K, kff,
            xs_new, us_new, prm, h, cfg, stats, scratch, jscratch, bw, dJ, linearized):
    """Algorithm 1, lines 5-21: AL-iLQR iterations on the plan (xs, us), in place.

    On entry xs must be the rollout of us from x0 (linearized: and A, B its Jacobians,
    ``rollout_lin``). On exit (xs, us) is the best plan found,
    K, kff its gains, lam/mu updated. stats receives status, iterations, cost, etc. The loop ends
    in one place: the iteration budget is used or an iteration returned a final status.
    """
    max_iter = int(cfg[C_MAX_ITER])
    gamma = cfg[C_GAMMA0]
    J = plan_cost(xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu)
    stats[S_COST0] = J
    stats[S_LS_TRIES] = 0.0
    stats[S_ACCEPTED] = 0.0
    stats[S_AL_UPDATES] = 0.0
    stats[S_REG_RAISES] = 0.0
    stats[S_EXPECTED] = 0.0
    status = ST_MAX_ITER if _finite(J) else ST_NON_FINITE
    it = 0
    while it < max_iter and (status == ST_MAX_ITER or status == ST_LINE_SEARCH_FAILED):
        it += 1
        status, J, gamma, linearized = _iteration(x0, xs, us, xr, ur, q, r, qf, tau, umin, umax, lam, mu, A, B,
                                                  K, kff, xs_new, us_new, prm, h, cfg, stats, scratch, jscratch,
                                                  bw, dJ, J, gamma, linearized, it < max_iter)
    stats[S_STATUS] = status
    stats[S_ITERS] = it
    stats[S_COST] = J
    stats[S_GAMMA] = gamma
    stats[S_VIOL] = max_violation(us, umin, umax)


def tau_schedule(kind: str, N: int, alpha: float, n: int) -> np.ndarray:
    """Eq. (12) stage weights for knots i = 0..N-1.

    paper_literal: tau_i = alpha N / i for i > n, 1 for i <= n (as printed; note alpha N / i >= alpha
                   for i <= N, so later stages weigh more, against the text).
    decaying:      tau_i = 1 for i <= n, n / i after: decreases with i, as the text says.
    uniform:       tau_i = 1 (plain iLQR cost).
    """
    i = np.arange(N, dtype=float)
    if kind == "paper_literal":
        return np.where(i > n, alpha * N / np.maximum(i, 1.0), 1.0)
    if kind == "decaying":
        return np.where(i > n, n / np.maximum(i, 1.0), 1.0) if n > 0 else np.ones(N)
    if kind == "uniform":
        return np.ones(N)
    raise ValueError(f"unknown tau schedule {kind!r} (paper_literal, decaying, uniform)")


@dataclass
class SolveResult:
    """What one solve produced. Arrays are views into the solver's workspace: copy to keep."""
    xs: np.ndarray
    us: np.ndarray
    K: np.ndarray
    kff: np.ndarray
    cost: float
    cost_initial: float
    iterations: int
    status: SolveStatus
    max_violation: float        # largest bound violation of the plan (before any clipping)
    solve_time_s: float
    gamma: float
    line_search_tries: int
    accepted_steps: int
    al_updates: int

    @property
    def failed(self) -> bool:
        return self.status.failed


_STATUSES = tuple(SolveStatus(i) for i in range(len(SolveStatus)))  # by code, without the enum's lookup


@dataclass(frozen=True)
class SolverSettings:
    """Keys relative to config/controller.yaml's top level (the controller's ``iterations`` sets
    max_iter; convergence_tol is not configurable)."""
    max_iter: int = 2
    gamma_initial: float = setting(0.0, "regularization.gamma_initial", lo=0.0)         # Eq. (21)
    gamma_min: float = setting(1e-6, "regularization.gamma_min", lo=0.0, lo_open=True)
    gamma_max: float = setting(1e8, "regularization.gamma_max", lo="gamma_min")
    gamma_factor: float = setting(10.0, "regularization.gamma_factor", lo=1.0, lo_open=True)
    eps_initial: float = setting(1.0, "line_search.eps_initial", lo=0.0, lo_open=True, hi=1.0)  # Eq. (23)-(24)
    eps_factor: float = setting(0.5, "line_search.eps_factor", lo=0.0, lo_open=True, hi=1.0, hi_open=True)
    eps_min: float = setting(1e-3, "line_search.eps_min", lo=0.0, lo_open=True, hi="eps_initial")
    z_min: float = setting(0.0, "line_search.z_min", lo=0.0)
    kappa: float = setting(5.0, "augmented_lagrangian.kappa", lo=1.0, lo_open=True, hi=10.0)  # Eq. (9)-(11)
    mu_initial: float = setting(1.0, "augmented_lagrangian.mu_initial", lo=0.0, lo_open=True)
    mu_max: float = setting(1e6, "augmented_lagrangian.mu_max", lo="mu_initial")
    violation_tol: float = setting(1e-3, "augmented_lagrangian.violation_tol", lo=0.0)
    al_update: bool = setting(True, "augmented_lagrangian.enabled")
    convergence_tol: float = 1e-9

    def as_array(self, max_iter: int | None = None) -> np.ndarray:
        cfg = np.zeros(N_CFG)
        cfg[C_MAX_ITER] = self.max_iter if max_iter is None else max_iter
        cfg[C_GAMMA0] = self.gamma_initial
        cfg[C_GAMMA_MIN] = self.gamma_min
        cfg[C_GAMMA_MAX] = self.gamma_max
        cfg[C_GAMMA_FACTOR] = self.gamma_factor
        cfg[C_EPS0] = self.eps_initial
        cfg[C_EPS_FACTOR] = self.eps_factor
        cfg[C_EPS_MIN] = self.eps_min
        cfg[C_Z_MIN] = self.z_min
        cfg[C_KAPPA] = self.kappa
        cfg[C_MU_MAX] = self.mu_max
        cfg[C_VIOL_TOL] = self.violation_tol
        cfg[C_AL_UPDATE] = 1.0 if self.al_update else 0.0
        cfg[C_CONV_TOL] = self.convergence_tol
        return cfg


class ILQRSolver:
    """AL-iLQR over a fixed horizon with a workspace allocated once (reused every solve)."""

    def __init__(self, prm: np.ndarray, sample_time_s: float, horizon: int, q_diag, r_diag, qf_diag,
                 tau: np.ndarray, u_min, u_max, settings: SolverSettings):
        N = int(horizon)
        self.N = N
        self.prm = np.ascontiguousarray(prm, dtype=float)
        self.h = float(sample_time_s)
        self.q = np.array(q_diag, dtype=float)
        self.r = np.array(r_diag, dtype=float)
        self.qf = np.array(qf_diag, dtype=float)
        self.tau = np.array(tau, dtype=float)
        if self.tau.shape != (N,):
            raise ValueError(f"tau must have shape ({N},), got {self.tau.shape}")
        self.umin = np.array(u_min, dtype=float) * np.ones(NU)
        self.umax = np.array(u_max, dtype=float) * np.ones(NU)
        self.settings = settings
        self.cfg = settings.as_array()
        self.xs = np.zeros((N + 1, NX))
        self.us = np.zeros((N, NU))
        self.xr = np.zeros((N + 1, NX))
        self.ur = np.zeros((N, NU))
        self.lam = np.zeros((N, 2 * NU))
        self.mu = np.full((N, 2 * NU), settings.mu_initial)
        self.A = np.zeros((N, NX, NX))
        self.B = np.zeros((N, NX, NU))
        self.K = np.zeros((N, NU, NX))
        self.kff = np.zeros((N, NU))
        self.xs_new = np.zeros((N + 1, NX))
        self.us_new = np.zeros((N, NU))
        self.stats = np.zeros(N_STATS)
        self.scratch = np.zeros((5, NX))
        self.jscratch = np.zeros((5, NX, NX + NU))
        self.bw = np.zeros((9, NX, NX))
        self.dJ = np.zeros(2)
        self.x0 = np.zeros(NX)

    def reset_multipliers(self) -> None:
        self.lam[:] = 0.0
        self.mu[:] = self.settings.mu_initial

    def rollout(self, x0, fb_gain: float = 0.0, xs_fb=None) -> None:
        """xs = rollout of self.us from x0 (with feedback on xs_fb through self.K if fb_gain)."""
        self.x0[:] = x0
        ref = self.xs_new if xs_fb is None else xs_fb
        rollout(self.x0, self.us, self.xs, ref, self.K, float(fb_gain), self.prm, self.h, self.scratch)

    def solve(self, x0, max_iter: int | None = None) -> SolveResult:
        """Iterate from the current plan (self.us, rolled out from x0 here) toward the reference."""
        t0 = time.perf_counter()
        self.x0[:] = x0
        rollout_lin(self.x0, self.us, self.xs, self.xs_new, self.K, 0.0, self.prm, self.h, self.A, self.B,
                    self.scratch, self.jscratch)
        return self._iterate(max_iter, t0)

    def cfg_with(self, max_iter: int) -> np.ndarray:
        """The kernel's settings array with another iteration budget (a copy)."""
        cfg = self.cfg.copy()
        cfg[C_MAX_ITER] = max_iter
        return cfg

    def _iterate(self, max_iter: int | None, t0: float) -> SolveResult:
        """The iterations on the plan ``rollout_lin`` left (states and Jacobians)."""
        al_ilqr(self.x0, self.xs, self.us, self.xr, self.ur, self.q, self.r, self.qf, self.tau,
                self.umin, self.umax, self.lam, self.mu, self.A, self.B, self.K, self.kff,
                self.xs_new, self.us_new, self.prm, self.h, self.cfg if max_iter is None else self.cfg_with(max_iter),
                self.stats, self.scratch, self.jscratch, self.bw, self.dJ, True)
        return self.result(t0)

    def result(self, t0: float) -> SolveResult:
        """The SolveResult of the kernel's last run (stats), timed from perf_counter t0."""
        st = self.stats.tolist()
        return SolveResult(  # positional (the fields' order): cheaper than keywords every tick
            self.xs, self.us, self.K, self.kff, st[S_COST], st[S_COST0], int(st[S_ITERS]),
            _STATUSES[int(st[S_STATUS])], st[S_VIOL], time.perf_counter() - t0, st[S_GAMMA],
            int(st[S_LS_TRIES]), int(st[S_ACCEPTED]), int(st[S_AL_UPDATES]))
