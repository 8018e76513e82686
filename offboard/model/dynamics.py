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
def _jc_stage(x, u, prm, P, c, first, S, fout):
    """One RK4 stage of the variational equations, row by row (contiguous columns NJ0..15):
    S = Jx(x, u) (I + c P) + [0 | Ju(x, u)] (the stage's state map I + c P, P the previous stage's
    S; first: the map is [I | 0]), using the sparsity of Eq. (1); fout = f(x, u) of Eq. (1) from
    the same trigonometry. Columns below NJ0 are never written (they are zero: ``rk4_step_jac``);
    P's rows from 3 on are read (Jx's position columns are zero).

    Jx has nonzeros only in: d pos_dot/d vel (I), d acc/d angles (3x3), d angles_dot/d rates (I),
    d rates_dot/d rates (3x3), and d acc_xy/d vel_xy (-c/m) when the drag slot is set. Ju has
    nonzeros in the acceleration rows (the thrust direction, equal for all rotors) and the
    angular-acceleration rows (constant mixer).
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
    Mx = alpha * L * _g_dot(prm, 1, u)
    My = alpha * L * _g_dot(prm, 2, u)
    Mz = beta * _g_dot(prm, 3, u)
    fout[0] = x[3]
    fout[1] = x[4]
    fout[2] = x[5]
    fout[3] = d0 * Fm + prm[P_FORCE] / m
    fout[4] = d1 * Fm + prm[P_FORCE + 1] / m
    fout[5] = d2 * Fm - g + prm[P_FORCE + 2] / m
    cd = prm[P_DRAG] / m
    drag = prm[P_DRAG] != 0.0
    if drag:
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
    # d rates_dot / d rates
    c1 = (Iy - Iz) / Ix
    c2 = (Iz - Ix) / Iy
    c3 = (Ix - Iy) / Iz
    w01 = c1 * x[11]
    w02 = c1 * x[10]
    w10 = c2 * x[11]
    w12 = c2 * x[9]
    w20 = c3 * x[10]
    w21 = c3 * x[9]
    nc = S.shape[1]
    if first:
        for r in range(NX):
            for j in range(NJ0, nc):
                S[r, j] = 0.0
    else:  # the rows of Jx c P (Jx's nonzeros only)
        for j in range(NJ0, nc):
            p3 = c * P[3, j]
            p4 = c * P[4, j]
            S[0, j] = p3
            S[1, j] = p4
            S[2, j] = c * P[5, j]
            p6 = c * P[6, j]
            p7 = c * P[7, j]
            p8 = c * P[8, j]
            S[3, j] = a00 * p6 + a01 * p7 + a02 * p8
            S[4, j] = a10 * p6 + a11 * p7 + a12 * p8
            S[5, j] = a20 * p6 + a21 * p7
            p9 = c * P[9, j]
            p10 = c * P[10, j]
            p11 = c * P[11, j]
            S[6, j] = p9
            S[7, j] = p10
            S[8, j] = p11
            S[9, j] = w01 * p10 + w02 * p11
            S[10, j] = w10 * p9 + w12 * p11
            S[11, j] = w20 * p9 + w21 * p10
            if drag:  # d acc_xy / d v_xy = -c/m
                S[3, j] -= cd * p3
                S[4, j] -= cd * p4
    # + Jx I: its nonzeros placed
    S[0, 3] += 1.0
    S[1, 4] += 1.0
    S[2, 5] += 1.0
    S[3, 6] += a00
    S[3, 7] += a01
    S[3, 8] += a02
    S[4, 6] += a10
    S[4, 7] += a11
    S[4, 8] += a12
    S[5, 6] += a20
    S[5, 7] += a21
    S[6, 9] += 1.0
    S[7, 10] += 1.0
    S[8, 11] += 1.0
    S[9, 10] += w01
    S[9, 11] += w02
    S[10, 9] += w10
    S[10, 11] += w12
    S[11, 9] += w20
    S[11, 10] += w21
    if drag:
        S[3, 3] -= cd
        S[4, 4] -= cd
    # + [0 | Ju]: thrust direction per unit u, d acc / d u_j = d alpha G[0, j] / m; mixer rows
    t0 = d0 * alpha / m
    t1 = d1 * alpha / m
    t2 = d2 * alpha / m
    kx = alpha * L / Ix
    ky = alpha * L / Iy
    kz = beta / Iz
    for j in range(NU):
        col = NX + j
        g0 = prm[P_ALLOC + j]
        S[3, col] += t0 * g0
        S[4, col] += t1 * g0
        S[5, col] += t2 * g0
        S[9, col] += kx * prm[P_ALLOC + 4 + j]
        S[10, col] += ky * prm[P_ALLOC + 8 + j]
        S[11, col] += kz * prm[P_ALLOC + 12 + j]


@njit(**JIT)
def rk4_step_jac(x, u, prm, h, out, A, B, scratch, jscratch):
    """out = F(x, u) and its exact Jacobians A = dF/dx, B = dF/du.

    RK4 differentiated stage by stage (the variational equations integrated by the same RK4):
    S_i = d k_i / d[x, u] = J(x_i) (d x_i / d[x, u]) + [0 | Ju(x_i)], with x_1 = x,
    x_2 = x + h/2 k_1, x_3 = x + h/2 k_2, x_4 = x + h k_3 (so d x_i / d[x, u] = [I | 0] + c S_{i-1}).
    scratch: (5, 12); jscratch: (5, 12, 16) holding S1..S4.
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
    _jc_stage(x, u, prm, S1, 0.0, True, S1, k1)
    for i in range(NX):
        xt[i] = x[i] + 0.5 * h * k1[i]
    _jc_stage(xt, u, prm, S1, 0.5 * h, False, S2, k2)
    for i in range(NX):
        xt[i] = x[i] + 0.5 * h * k2[i]
    _jc_stage(xt, u, prm, S2, 0.5 * h, False, S3, k3)
    for i in range(NX):
        xt[i] = x[i] + h * k3[i]
    _jc_stage(xt, u, prm, S3, h, False, S4, k4)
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
