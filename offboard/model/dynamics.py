"""The paper's quadrotor model (Eq. 1-3), its RK4 discretization (Eq. 4) and analytic Jacobians.

Notation (paper frame: world x-y-z with z up, body forward-left-up; see ``frames``):
  x  (12,)  state [x, y, z, vx, vy, vz, phi, theta, psi, p, q, r]; in Eq. (1) the angular
            rates are the Euler-angle rates (p, q, r) = (phi_dot, theta_dot, psi_dot)
  u  (4,)   input [w1^2, w2^2, w3^2, w4^2] (scaled; alpha newtons of thrust per unit)
  prm (32,) packed VehicleParams (``params.P_*`` order): Eq. (1)-(3) scalars, the normalized
            allocation G of the rotor table, and the disturbance terms (thrust scale s, external
            force f_ext in the world frame, external torque t_ext in the body frame, linear drag c)
  wrench    [Fz, Mx, My, Mz] = s diag(alpha, alpha L, alpha L, beta) G u   (Eq. 2-3 for any table)
  Eq. (1) with the disturbance terms: acceleration += (f_ext - c v_h) / m, rate rows += t_ext / I,
  v_h = (vx, vy, 0): rotor drag acts in the rotor plane, the horizontal plane near level
  (c = 0 leaves the arithmetic as without the term: the drag products are skipped)
  h         sample time T in seconds
  A  (12,12) = d x_next / d x,  B (12,4) = d x_next / d u  of the RK4 map x_next = F(x, u)

All kernels are numba-compiled, allocation-free (callers pass output and scratch arrays) and run
unchanged as plain Python with NUMBA_DISABLE_JIT=1.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from offboard.model.params import NU, NX, P_ALLOC, P_DRAG, P_FORCE, P_TORQUE, P_TSCALE

JIT = dict(cache=True, nogil=True, fastmath={"contract", "reassoc", "nsz", "arcp"}, error_model="numpy")


@njit(**JIT)
def _g_dot(prm, row, u):
    """Row ``row`` of the normalized allocation G times u."""
    b = P_ALLOC + 4 * row
    return prm[b] * u[0] + prm[b + 1] * u[1] + prm[b + 2] * u[2] + prm[b + 3] * u[3]


@njit(**JIT)
def wrench(u, prm, out):
    """Eq. (2)-(3) for the rotor table: out = [Fz, Mx, My, Mz] from the four rotor inputs."""
    alpha = prm[6] * prm[P_TSCALE]
    L = prm[5]
    beta = prm[7] * prm[P_TSCALE]
    out[0] = alpha * _g_dot(prm, 0, u)
    out[1] = alpha * L * _g_dot(prm, 1, u)
    out[2] = alpha * L * _g_dot(prm, 2, u)
    out[3] = beta * _g_dot(prm, 3, u)


@njit(**JIT)
def f_cont(x, u, prm, out):
    """Eq. (1): out = dx/dt."""
    m = prm[0]
    g = prm[1]
    Ix = prm[2]
    Iy = prm[3]
    Iz = prm[4]
    L = prm[5]
    alpha = prm[6] * prm[P_TSCALE]
    beta = prm[7] * prm[P_TSCALE]
    Fz = alpha * _g_dot(prm, 0, u)
    Mx = alpha * L * _g_dot(prm, 1, u)
    My = alpha * L * _g_dot(prm, 2, u)
    Mz = beta * _g_dot(prm, 3, u)
    cphi = math.cos(x[6])
    sphi = math.sin(x[6])
    cth = math.cos(x[7])
    sth = math.sin(x[7])
    cpsi = math.cos(x[8])
    spsi = math.sin(x[8])
    p = x[9]
    q = x[10]
    r = x[11]
    ax = (cphi * sth * cpsi + sphi * spsi) * Fz / m + prm[P_FORCE] / m
    ay = (cphi * sth * spsi - sphi * cpsi) * Fz / m + prm[P_FORCE + 1] / m
    cd = prm[P_DRAG]
    if cd != 0.0:  # drag into locals before the stores (a read-modify-write of out slows the RK4)
        ax -= cd / m * x[3]
        ay -= cd / m * x[4]
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = ax
    out[4] = ay
    out[5] = cphi * cth * Fz / m - g + prm[P_FORCE + 2] / m
    out[6] = p
    out[7] = q
    out[8] = r
    out[9] = (Iy - Iz) * q * r / Ix + Mx / Ix + prm[P_TORQUE] / Ix
    out[10] = (Iz - Ix) * p * r / Iy + My / Iy + prm[P_TORQUE + 1] / Iy
    out[11] = (Ix - Iy) * p * q / Iz + Mz / Iz + prm[P_TORQUE + 2] / Iz


@njit(**JIT)
def rk4_step_drag(x, u, prm, h, wind_paper, c_over_m, out, scratch):
    """Eq. (4) with an optional linear air drag c/m (v_wind - v) added to the acceleration rows
    (the sim bridge's wind); c_over_m = 0 is exactly the paper's RK4. scratch: (5, 12)."""
    k1 = scratch[0]
    k2 = scratch[1]
    k3 = scratch[2]
    k4 = scratch[3]
    xt = scratch[4]
    drag = c_over_m != 0.0
    f_cont(x, u, prm, k1)
    if drag:
        for i in range(3):
            k1[3 + i] += c_over_m * (wind_paper[i] - x[3 + i])
    for i in range(NX):
        xt[i] = x[i] + 0.5 * h * k1[i]
    f_cont(xt, u, prm, k2)
    if drag:
        for i in range(3):
            k2[3 + i] += c_over_m * (wind_paper[i] - xt[3 + i])
    for i in range(NX):
        xt[i] = x[i] + 0.5 * h * k2[i]
    f_cont(xt, u, prm, k3)
    if drag:
        for i in range(3):
            k3[3 + i] += c_over_m * (wind_paper[i] - xt[3 + i])
    for i in range(NX):
        xt[i] = x[i] + h * k3[i]
    f_cont(xt, u, prm, k4)
    if drag:
        for i in range(3):
            k4[3 + i] += c_over_m * (wind_paper[i] - xt[3 + i])
    for i in range(NX):
        out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


_NO_WIND = np.zeros(3)


@njit(**JIT)
def rk4_step(x, u, prm, h, out, scratch):
    """Eq. (4): out = F(x, u), classic RK4 with u held over the step. scratch: (5, 12)."""
    rk4_step_drag(x, u, prm, h, _NO_WIND, 0.0, out, scratch)


# Nothing in Eq. (1) depends on the position: the columns of d[x, u] below NJ0 stay exactly zero in
# every RK4 stage (A's are the identity's), and the stage maps' position rows are never read.
NJ0 = 3


@njit(**JIT)
def _jc_mult(x, u, prm, M, S, fout):
    """S = Jx(x, u) @ M + [0 | Ju(x, u)] for M (12, 16), using the sparsity of Eq. (1);
    fout = f(x, u) of Eq. (1) from the same trigonometry. Columns from NJ0 on (the others are
    zero: ``rk4_step_jac``); M's rows from 3 on (Jx's position columns are zero).

    Jx has nonzeros only in: d pos_dot/d vel (I), d acc/d angles (3x3), d angles_dot/d rates (I),
    d rates_dot/d rates (3x3), and d acc_xy/d vel_xy (-c/m) when the drag slot is set. Ju has nonzeros in the acceleration rows (the thrust direction,
    equal for all rotors) and the angular-acceleration rows (constant mixer).
    """
    m = prm[0]
    Ix = prm[2]
    Iy = prm[3]
    Iz = prm[4]
    L = prm[5]
    alpha = prm[6] * prm[P_TSCALE]
    beta = prm[7] * prm[P_TSCALE]
    Fm = alpha * _g_dot(prm, 0, u) / m
    cphi = math.cos(x[6])
    sphi = math.sin(x[6])
    cth = math.cos(x[7])
    sth = math.sin(x[7])
    cpsi = math.cos(x[8])
    spsi = math.sin(x[8])
    g = prm[1]
    d0 = cphi * sth * cpsi + sphi * spsi  # thrust direction in the world (Eq. 1)
    d1 = cphi * sth * spsi - sphi * cpsi
    d2 = cphi * cth
    t0 = d0 * alpha / m
    t1 = d1 * alpha / m
    t2 = d2 * alpha / m
    Mx = alpha * L * _g_dot(prm, 1, u)
    My = alpha * L * _g_dot(prm, 2, u)
    Mz = beta * _g_dot(prm, 3, u)
    fout[0] = x[3]
    fout[1] = x[4]
    fout[2] = x[5]
    fout[3] = d0 * Fm + prm[P_FORCE] / m
    fout[4] = d1 * Fm + prm[P_FORCE + 1] / m
    fout[5] = d2 * Fm - g + prm[P_FORCE + 2] / m
    drag = prm[P_DRAG] != 0.0
    if drag:
        cd = prm[P_DRAG] / m
        fout[3] -= cd * x[3]
        fout[4] -= cd * x[4]
    fout[6] = x[9]
    fout[7] = x[10]
    fout[8] = x[11]
    fout[9] = (Iy - Iz) * x[10] * x[11] / Ix + Mx / Ix + prm[P_TORQUE] / Ix
    fout[10] = (Iz - Ix) * x[9] * x[11] / Iy + My / Iy + prm[P_TORQUE + 1] / Iy
    fout[11] = (Ix - Iy) * x[9] * x[10] / Iz + Mz / Iz + prm[P_TORQUE + 2] / Iz
    # d acc / d (phi, theta, psi)
    a00 = (-sphi * sth * cpsi + cphi * spsi) * Fm
    a01 = (cphi * cth * cpsi) * Fm
    a02 = (-cphi * sth * spsi + sphi * cpsi) * Fm
    a10 = (-sphi * sth * spsi - cphi * cpsi) * Fm
    a11 = (cphi * cth * spsi) * Fm
    a12 = (cphi * sth * cpsi + sphi * spsi) * Fm
    a20 = -sphi * cth * Fm
    a21 = -cphi * sth * Fm
    a22 = 0.0
    # thrust direction per unit u (t0, t1, t2 above): d acc / d u_j = t G[0, j]
    # d rates_dot / d rates
    p = x[9]
    q = x[10]
    r = x[11]
    c1 = (Iy - Iz) / Ix
    c2 = (Iz - Ix) / Iy
    c3 = (Ix - Iy) / Iz
    w01 = c1 * r
    w02 = c1 * q
    w10 = c2 * r
    w12 = c2 * p
    w20 = c3 * q
    w21 = c3 * p
    ncol = M.shape[1]
    for j in range(NJ0, ncol):
        m6 = M[6, j]
        m7 = M[7, j]
        m8 = M[8, j]
        m9 = M[9, j]
        m10 = M[10, j]
        m11 = M[11, j]
        S[0, j] = M[3, j]
        S[1, j] = M[4, j]
        S[2, j] = M[5, j]
        S[3, j] = a00 * m6 + a01 * m7 + a02 * m8
        S[4, j] = a10 * m6 + a11 * m7 + a12 * m8
        S[5, j] = a20 * m6 + a21 * m7 + a22 * m8
        S[6, j] = m9
        S[7, j] = m10
        S[8, j] = m11
        S[9, j] = w01 * m10 + w02 * m11
        S[10, j] = w10 * m9 + w12 * m11
        S[11, j] = w20 * m9 + w21 * m10
    if drag:  # d acc_xy / d v_xy = -c/m
        for j in range(NJ0, ncol):
            S[3, j] -= cd * M[3, j]
            S[4, j] -= cd * M[4, j]
    kx = alpha * L / Ix
    ky = alpha * L / Iy
    kz = beta / Iz
    for j in range(NU):
        c = NX + j
        g0 = prm[P_ALLOC + j]
        S[3, c] += t0 * g0
        S[4, c] += t1 * g0
        S[5, c] += t2 * g0
        S[9, c] += kx * prm[P_ALLOC + 4 + j]
        S[10, c] += ky * prm[P_ALLOC + 8 + j]
        S[11, c] += kz * prm[P_ALLOC + 12 + j]


@njit(**JIT)
def rk4_step_jac(x, u, prm, h, out, A, B, scratch, jscratch):
    """out = F(x, u) and its exact Jacobians A = dF/dx, B = dF/du.

    RK4 differentiated stage by stage (the variational equations integrated by the same RK4):
    S_i = d k_i / d[x, u] = J(x_i) (d x_i / d[x, u]) + [0 | Ju(x_i)], with x_1 = x,
    x_2 = x + h/2 k_1, x_3 = x + h/2 k_2, x_4 = x + h k_3.
    scratch: (5, 12); jscratch: (5, 12, 16) holding S1..S4 and the stage map M.
    """
    k1 = scratch[0]
    k2 = scratch[1]
    k3 = scratch[2]
    k4 = scratch[3]
    xt = scratch[4]
    S1 = jscratch[0]
    S2 = jscratch[1]
    S3 = jscratch[2]
    S4 = jscratch[3]
    M = jscratch[4]
    nc = NX + NU
    # stage 1: M = [I | 0] (columns from NJ0, rows from 3: all that _jc_mult reads)
    for i in range(3, NX):
        for j in range(NJ0, nc):
            M[i, j] = 0.0
        M[i, i] = 1.0
    _jc_mult(x, u, prm, M, S1, k1)
    # stage 2
    for i in range(NX):
        xt[i] = x[i] + 0.5 * h * k1[i]
    for i in range(3, NX):
        for j in range(NJ0, nc):
            M[i, j] = 0.5 * h * S1[i, j]
        M[i, i] += 1.0
    _jc_mult(xt, u, prm, M, S2, k2)
    # stage 3
    for i in range(NX):
        xt[i] = x[i] + 0.5 * h * k2[i]
    for i in range(3, NX):
        for j in range(NJ0, nc):
            M[i, j] = 0.5 * h * S2[i, j]
        M[i, i] += 1.0
    _jc_mult(xt, u, prm, M, S3, k3)
    # stage 4
    for i in range(NX):
        xt[i] = x[i] + h * k3[i]
    for i in range(3, NX):
        for j in range(NJ0, nc):
            M[i, j] = h * S3[i, j]
        M[i, i] += 1.0
    _jc_mult(xt, u, prm, M, S4, k4)
    h6 = h / 6.0
    for i in range(NX):
        out[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        for j in range(NJ0):
            A[i, j] = 0.0
        for j in range(NJ0, NX):
            A[i, j] = h6 * (S1[i, j] + 2.0 * S2[i, j] + 2.0 * S3[i, j] + S4[i, j])
        A[i, i] += 1.0
        for j in range(NU):
            c = NX + j
            B[i, j] = h6 * (S1[i, c] + 2.0 * S2[i, c] + 2.0 * S3[i, c] + S4[i, c])


class Model:
    """Convenience wrapper (allocates; not for hot loops): x_next = model.step(x, u)."""

    def __init__(self, params, sample_time_s: float):
        self.params = params
        self.prm = params.as_array()
        self.h = float(sample_time_s)
        self._scratch = np.zeros((5, NX))
        self._jscratch = np.zeros((5, NX, NX + NU))

    def deriv(self, x, u) -> np.ndarray:
        out = np.zeros(NX)
        f_cont(np.asarray(x, float), np.asarray(u, float), self.prm, out)
        return out

    def step(self, x, u, h: float | None = None) -> np.ndarray:
        out = np.zeros(NX)
        rk4_step(np.asarray(x, float), np.asarray(u, float), self.prm,
                 self.h if h is None else float(h), out, self._scratch)
        return out

    def step_jac(self, x, u):
        out = np.zeros(NX)
        A = np.zeros((NX, NX))
        B = np.zeros((NX, NU))
        rk4_step_jac(np.asarray(x, float), np.asarray(u, float), self.prm, self.h, out, A, B,
                     self._scratch, self._jscratch)
        return out, A, B
