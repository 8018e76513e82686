"""Reference trajectories x_d(t), u_d(t) for the MPC (paper Eq. 26 and a flatness-consistent variant).

A ``Trajectory`` gives position and its first four derivatives (paper world frame, z up).
``zero_angle_reference`` follows the paper literally: angles and rates 0, u_d = hover.
``flatness_reference`` derives attitude, Euler rates and u_d from the desired acceleration
(yaw held at 0), so that x_d, u_d satisfy Eq. (1)-(3) exactly in continuous time.
Both are tabulated on a fine grid; ``TabulatedReference.fill`` interpolates a horizon window
in a compiled kernel (linear; exact at grid points).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from offboard.model.dynamics import JIT
from offboard.model.mixer import u_from_wrench
from offboard.model.params import NU, NX, VehicleParams


class Trajectory:
    """Position p(t) with derivatives: ``derivs(t)`` -> (p, v, a, j, s), each (len(t), 3)."""

    duration_s: float = float("inf")

    def derivs(self, t: np.ndarray):  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class Helix(Trajectory):
    """Paper Eq. (26) generalized: x = cx + R sin(w t), y = cy + R cos(w t), z = cz + climb t."""
    radius_m: float = 1.0
    rate_rad_s: float = 1.0
    climb_m_s: float = 1.0
    center_x_m: float = 1.0
    center_y_m: float = 0.0
    start_z_m: float = 0.0
    duration_s: float = float("inf")

    def derivs(self, t):
        t = np.asarray(t, dtype=float)
        R, w = self.radius_m, self.rate_rad_s
        s, c = np.sin(w * t), np.cos(w * t)
        z0 = np.zeros_like(t)
        p = np.stack([self.center_x_m + R * s, self.center_y_m + R * c, self.start_z_m + self.climb_m_s * t], -1)
        v = np.stack([R * w * c, -R * w * s, z0 + self.climb_m_s], -1)
        a = np.stack([-R * w**2 * s, -R * w**2 * c, z0], -1)
        j = np.stack([-R * w**3 * c, R * w**3 * s, z0], -1)
        sn = np.stack([R * w**4 * s, R * w**4 * c, z0], -1)
        return p, v, a, j, sn


def zero_angle_reference(traj: Trajectory, t: np.ndarray, params: VehicleParams):
    """Paper Section IV: x_d = [p, v, 0, 0, 0, 0, 0, 0], u_d = hover."""
    p, v, _, _, _ = traj.derivs(t)
    xd = np.zeros((len(t), NX))
    xd[:, 0:3] = p
    xd[:, 3:6] = v
    ud = np.full((len(t), NU), params.u_hover)
    return xd, ud


def flatness_reference(traj: Trajectory, t: np.ndarray, params: VehicleParams):
    """Differential flatness of Eq. (1) with psi_d = 0.

    With psi = 0, Eq. (1) gives t_vec = a + g e_z = (Fz/m) (cos phi sin theta, -sin phi, cos phi cos theta),
    so theta = atan2(tx, tz), phi = atan2(-ty, sqrt(tx^2 + tz^2)), Fz = m |t_vec|; their rates follow
    from jerk and snap; Mx = Ix phi_dd, My = Iy theta_dd, Mz = -(Ix - Iy) phi_d theta_d; u_d from the mixer.
    """
    p, v, a, j, s = traj.derivs(t)
    g = params.gravity_m_s2
    tx, ty, tz = a[:, 0], a[:, 1], a[:, 2] + g
    jx, jy, jz = j[:, 0], j[:, 1], j[:, 2]
    sx, sy, sz = s[:, 0], s[:, 1], s[:, 2]
    D = tx * tx + tz * tz
    if np.any(D < 1e-9):
        raise ValueError("flatness reference: thrust direction undefined (free fall or horizontal thrust)")
    rho = np.sqrt(D)
    Dd = 2.0 * (tx * jx + tz * jz)
    Ddd = 2.0 * (jx * jx + tx * sx + jz * jz + tz * sz)
    theta = np.arctan2(tx, tz)
    Nt = jx * tz - tx * jz
    Ntd = sx * tz - tx * sz
    theta_d = Nt / D
    theta_dd = (Ntd * D - Nt * Dd) / (D * D)
    rho_d = Dd / (2.0 * rho)
    rho_dd = (0.5 * Ddd - rho_d * rho_d) / rho
    n2 = ty * ty + D
    n2d = 2.0 * ty * jy + Dd
    phi = np.arctan2(-ty, rho)
    Nf = -jy * rho + ty * rho_d
    Nfd = -sy * rho + ty * rho_dd
    phi_d = Nf / n2
    phi_dd = (Nfd * n2 - Nf * n2d) / (n2 * n2)
    Ix, Iy = params.inertia_x_kg_m2, params.inertia_y_kg_m2
    Fz = params.mass_kg * np.sqrt(n2)
    xd = np.zeros((len(t), NX))
    xd[:, 0:3] = p
    xd[:, 3:6] = v
    xd[:, 6] = phi
    xd[:, 7] = theta
    xd[:, 9] = phi_d
    xd[:, 10] = theta_d
    ud = np.empty((len(t), NU))
    for i in range(len(t)):
        ud[i] = u_from_wrench((Fz[i], Ix * phi_dd[i], Iy * theta_dd[i], -(Ix - Iy) * phi_d[i] * theta_d[i]),
                              params)
    return xd, ud


@njit(**JIT)
def _fill(t0_tab, dt_tab, X, U, t_start, T, xr, ur):
    M = X.shape[0]
    N = ur.shape[0]
    for k in range(N + 1):
        f = (t_start + k * T - t0_tab) / dt_tab
        if f <= 0.0:
            i0 = 0
            w = 0.0
        elif f >= M - 1:
            i0 = M - 2
            w = 1.0
        else:
            i0 = int(f)
            w = f - i0
            if w < 1e-9:  # exact grid hits stay exact
                w = 0.0
        for i in range(X.shape[1]):
            xr[k, i] = (1.0 - w) * X[i0, i] + w * X[i0 + 1, i]
        if k < N:
            for j in range(U.shape[1]):
                ur[k, j] = (1.0 - w) * U[i0, j] + w * U[i0 + 1, j]


class TabulatedReference:
    """x_d, u_d sampled on a uniform grid; beyond the ends the end values are held."""

    def __init__(self, t0_s: float, dt_s: float, xd: np.ndarray, ud: np.ndarray):
        if xd.shape[0] < 2 or xd.shape != (ud.shape[0], NX) or ud.shape[1] != NU:
            raise ValueError("reference table needs >= 2 rows of 12 states and 4 inputs")
        if not (np.all(np.isfinite(xd)) and np.all(np.isfinite(ud))):
            raise ValueError("reference table holds non-finite values")
        self.t0_s = float(t0_s)
        self.dt_s = float(dt_s)
        self.xd = np.ascontiguousarray(xd)
        self.ud = np.ascontiguousarray(ud)

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.dt_s * (len(self.xd) - 1)

    def fill(self, t_start_s: float, T: float, xr: np.ndarray, ur: np.ndarray) -> None:
        """xr[k] = x_d(t_start + k T) for k = 0..N, ur[k] = u_d(...) for k = 0..N-1."""
        _fill(self.t0_s, self.dt_s, self.xd, self.ud, float(t_start_s), float(T), xr, ur)

    def at(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        xr = np.zeros((len(t), NX))
        ur = np.zeros((max(len(t), 1), NU))
        for i, ti in enumerate(t):
            xw = np.zeros((2, NX))
            uw = np.zeros((1, NU))
            _fill(self.t0_s, self.dt_s, self.xd, self.ud, float(ti), 0.0, xw, uw)
            xr[i] = xw[0]
            ur[i] = uw[0]
        return xr, ur


def tabulate(traj: Trajectory, params: VehicleParams, kind: str, duration_s: float,
             dt_s: float = 0.005, t0_s: float = 0.0) -> TabulatedReference:
    """Tabulate a trajectory over [t0, t0 + duration] as the chosen reference kind."""
    n = int(round(duration_s / dt_s)) + 1
    t = t0_s + dt_s * np.arange(n)
    if kind == "zero_angle":
        xd, ud = zero_angle_reference(traj, t, params)
    elif kind == "flatness":
        xd, ud = flatness_reference(traj, t, params)
    else:
        raise ValueError(f"unknown reference kind {kind!r} (zero_angle, flatness)")
    return TabulatedReference(t0_s, dt_s, xd, ud)
