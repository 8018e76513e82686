"""Reference trajectories x_d(t), u_d(t) for the MPC (paper Eq. 26 and a flatness-consistent variant).

A ``Trajectory`` gives position and its first four derivatives (paper world frame, z up) and a
heading reference psi_d with two derivatives (``yaw``; 0 unless the trajectory has one).
``zero_angle_reference`` follows the paper literally: roll, pitch and their rates 0 (the heading
kept), u_d = hover. ``flatness_reference`` derives attitude, Euler rates and u_d from the desired
acceleration and heading, so that x_d, u_d satisfy Eq. (1)-(3) exactly in continuous time.
The flatness math has one home, the compiled ``_flat_row``: the tables (``flatness_reference``)
and the per-solve windows with disturbance estimates (``fill_estimated``) both call it.
x_d, u_d tables are interpolated by ``TabulatedReference.fill`` (linear; exact at grid points).

With disturbance estimates (docs/estimation.md) the window is computed per solve from tabulated
derivatives (p, v, a, j, s, psi, psi_dot, psi_ddot: 18 numbers per row): the thrust vector becomes
t_vec = a + g e_z - (f_ext - c v_h) / m (v_h the horizontal velocity), the moments lose t_ext, and
u_d = W^-1 wrench / s, so that x_d, u_d satisfy Eq. (1) with the disturbance terms.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from offboard.model.dynamics import JIT
from offboard.model.mixer import u_from_wrench
from offboard.model.params import NU, NX, P_DRAG, P_FORCE, P_TORQUE, P_TSCALE, VehicleParams

KIND_CODES = {"flatness": 0, "zero_angle": 1}


class Trajectory:
    """Position p(t) with derivatives: ``derivs(t)`` -> (p, v, a, j, s), each (len(t), 3)."""

    duration_s: float = float("inf")

    def derivs(self, t: np.ndarray):  # pragma: no cover - interface
        raise NotImplementedError

    def yaw(self, t: np.ndarray):
        """Heading reference (psi, psi_dot, psi_ddot), each (len(t),), paper frame (yaw about z up,
        ZYX as in frames.py): held at 0 unless a trajectory says otherwise."""
        z = np.zeros(len(np.atleast_1d(t)))
        return z, z.copy(), z.copy()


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


DERIV_COLUMNS = 18  # derivative table row: p, v, a, j, s (3 each), psi, psi_dot, psi_ddot


def heading_of(traj, t: np.ndarray):
    """(psi, psi_dot, psi_ddot) of a trajectory: its ``yaw``, or 0 for one that has only ``derivs``
    (any object with derivs(t) is a trajectory; without a heading reference it holds 0, as always)."""
    yaw = getattr(traj, "yaw", None)
    return Trajectory.yaw(traj, t) if yaw is None else yaw(t)


def derivative_table(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """Rows (p, v, a, j, s, psi, psi_dot, psi_ddot) of a trajectory at times t: (len(t), 18)."""
    p, v, a, j, sn = traj.derivs(t)
    psi, r, rd = heading_of(traj, t)
    return np.concatenate([p, v, a, j, sn, np.stack([psi, r, rd], -1)], axis=1)


def zero_angle_reference(traj: Trajectory, t: np.ndarray, params: VehicleParams):
    """Paper Section IV: x_d = [p, v, 0, 0, psi_d, 0, 0, psi_dot_d], u_d = hover (psi_d = 0 unless the
    trajectory has a heading reference)."""
    p, v, _, _, _ = traj.derivs(t)
    psi, r, _ = heading_of(traj, t)
    xd = np.zeros((len(t), NX))
    xd[:, 0:3] = p
    xd[:, 3:6] = v
    xd[:, 8] = psi
    xd[:, 11] = r
    ud = np.full((len(t), NU), params.u_hover)
    return xd, ud


def flatness_reference(traj: Trajectory, t: np.ndarray, params: VehicleParams):
    """Differential flatness of Eq. (1) with the trajectory's heading psi_d(t) (``_flat_row``):
    x_d (len(t), 12) and u_d (len(t), 4) satisfy Eq. (1)-(3) exactly in continuous time."""
    D = np.ascontiguousarray(derivative_table(traj, np.asarray(t, dtype=float)))
    xd = np.zeros((len(D), NX))
    ud = np.empty((len(D), NU))
    bad = _flat_table(D, params.as_array(), np.ascontiguousarray(np.linalg.inv(params.allocation_paper())), xd, ud)
    if bad:
        raise ValueError("flatness reference: thrust direction undefined (free fall or horizontal thrust)")
    return xd, ud


@njit(**JIT)
def _flat_row(d, prm, Winv, kind, xk, uk, with_u):
    """x_d (into xk) and, with_u, u_d (into uk) of one row d (p, v, a, j, s, psi, psi_dot, psi_ddot) with
    the disturbance slots of prm; returns 1 where the thrust direction is undefined (clamped), else 0.

    Flatness of Eq. (1), ZYX Euler (frames.py), Euler-angle rates: the thrust vector
    t_vec = a + g e_z - (f_ext - c v_h) / m = (Fz/m) Rz(psi) (cos phi sin theta, -sin phi, cos phi cos theta),
    so t' = Rz(-psi) t_vec gives theta = atan2(t'x, t'z), phi = atan2(-t'y, |(t'x, t'z)|), Fz = m |t_vec|;
    t'_dot = Rz(-psi) t_vec_dot + psi_dot (t'y, -t'x, 0) and its derivative give the angle rates; the
    rate rows of Eq. (1) give Mx = Ix phi_dd - (Iy - Iz) theta_d psi_d - t_ext_x, My = Iy theta_dd
    - (Iz - Ix) phi_d psi_d - t_ext_y, Mz = Iz psi_dd - (Ix - Iy) phi_d theta_d - t_ext_z; u_d = W^-1 wrench / s.
    kind 1 (zero-angle): roll and pitch 0, the heading kept, u_d the hover wrench with the estimates."""
    m = prm[0]
    g = prm[1]
    Ix = prm[2]
    Iy = prm[3]
    Iz = prm[4]
    fx = prm[P_FORCE] / m
    fy = prm[P_FORCE + 1] / m
    fz = prm[P_FORCE + 2] / m
    cm = prm[P_DRAG] / m
    for i in range(6):
        xk[i] = d[i]
    psi = d[15]
    r = d[16]
    rd = d[17]
    xk[8] = psi
    xk[11] = r
    bad = 0
    if kind == 0:
        # t_vec and its two derivatives (f, c constant; v_h = (vx, vy, 0))
        tx = d[6] - fx + cm * d[3]
        ty = d[7] - fy + cm * d[4]
        tz = d[8] + g - fz
        jx = d[9] + cm * d[6]
        jy = d[10] + cm * d[7]
        jz = d[11]
        sx = d[12] + cm * d[9]
        sy = d[13] + cm * d[10]
        sz = d[14]
        if psi != 0.0 or r != 0.0 or rd != 0.0:  # into the heading's frame (psi = 0: nothing to do)
            c = math.cos(psi)
            sn = math.sin(psi)
            ux = c * tx + sn * ty
            uy = -sn * tx + c * ty
            jrx = c * jx + sn * jy
            jry = -sn * jx + c * jy
            srx = c * sx + sn * sy
            sry = -sn * sx + c * sy
            jx = jrx + r * uy
            jy = jry - r * ux
            sx = srx + r * jry + rd * uy + r * jy
            sy = sry - r * jrx - rd * ux - r * jx
            tx = ux
            ty = uy
        Dn = tx * tx + tz * tz
        if Dn < 1e-9:
            Dn = 1e-9
            bad = 1
        rho = math.sqrt(Dn)
        Dd = 2.0 * (tx * jx + tz * jz)
        Ddd = 2.0 * (jx * jx + tx * sx + jz * jz + tz * sz)
        theta = math.atan2(tx, tz)
        Nt = jx * tz - tx * jz
        Ntd = sx * tz - tx * sz
        theta_d = Nt / Dn
        theta_dd = (Ntd * Dn - Nt * Dd) / (Dn * Dn)
        rho_d = Dd / (2.0 * rho)
        rho_dd = (0.5 * Ddd - rho_d * rho_d) / rho
        n2 = ty * ty + Dn
        n2d = 2.0 * ty * jy + Dd
        phi = math.atan2(-ty, rho)
        Nf = -jy * rho + ty * rho_d
        Nfd = -sy * rho + ty * rho_dd
        phi_d = Nf / n2
        phi_dd = (Nfd * n2 - Nf * n2d) / (n2 * n2)
        xk[6] = phi
        xk[7] = theta
        xk[9] = phi_d
        xk[10] = theta_d
        w0 = m * math.sqrt(n2)
        w1 = Ix * phi_dd - (Iy - Iz) * theta_d * r - prm[P_TORQUE]
        w2 = Iy * theta_dd - (Iz - Ix) * phi_d * r - prm[P_TORQUE + 1]
        w3 = Iz * rd - (Ix - Iy) * phi_d * theta_d - prm[P_TORQUE + 2]
    else:
        xk[6] = 0.0
        xk[7] = 0.0
        xk[9] = 0.0
        xk[10] = 0.0
        fzn = m * (g - fz)
        w0 = fzn if fzn > 0.1 * m * g else 0.1 * m * g
        w1 = -prm[P_TORQUE]
        w2 = -prm[P_TORQUE + 1]
        w3 = Iz * rd - prm[P_TORQUE + 2]
    if with_u:
        sc = prm[P_TSCALE]
        for j in range(NU):
            uk[j] = (Winv[j, 0] * w0 + Winv[j, 1] * w1 + Winv[j, 2] * w2 + Winv[j, 3] * w3) / sc
    return bad


@njit(**JIT)
def _flat_table(D, prm, Winv, X, U):
    """``_flat_row`` (flatness) over every row of D; returns the number of undefined rows."""
    bad = 0
    for i in range(D.shape[0]):
        bad += _flat_row(D[i], prm, Winv, 0, X[i], U[i], True)
    return bad


@njit(**JIT)
def _interp_index(t0_tab, dt_tab, M, t):
    """(i0, weight) of time t in a uniform table of M rows; ends held; exact grid hits stay exact."""
    f = (t - t0_tab) / dt_tab
    if f <= 0.0:
        return 0, 0.0
    if f >= M - 1:
        return M - 2, 1.0
    i0 = int(f)
    w = f - i0
    if w < 1e-9:
        w = 0.0
    return i0, w


# The kernels below read the rows base .. base + n - 1 of a uniform table of M rows, held in the first
# n rows of their arrays: the whole table (base 0, n = M) or a window of it (``WindowedReference``).
# A fill returns the last table row it read, or -1 when it needs a row that is not held.

@njit(**JIT)
def _column_at(t0_tab, dt_tab, M, base, n, col, t):
    """col interpolated at t; NaN when its rows are not held."""
    i0, w = _interp_index(t0_tab, dt_tab, M, t)
    j = i0 - base
    if j < 0 or j + 1 >= n:
        return math.nan
    return (1.0 - w) * col[j] + w * col[j + 1]


@njit(**JIT)
def _fill(t0_tab, dt_tab, M, base, n, X, U, t_start, T, xr, ur):
    N = ur.shape[0]
    hi = -1
    for k in range(N + 1):
        i0, w = _interp_index(t0_tab, dt_tab, M, t_start + k * T)
        j = i0 - base
        if j < 0 or j + 1 >= n:
            return -1
        for i in range(X.shape[1]):
            xr[k, i] = (1.0 - w) * X[j, i] + w * X[j + 1, i]
        if k < N:
            for c in range(U.shape[1]):
                ur[k, c] = (1.0 - w) * U[j, c] + w * U[j + 1, c]
        if i0 + 1 > hi:
            hi = i0 + 1
    return hi


@njit(**JIT)
def _fill_derivs(t0_tab, dt_tab, M, base, n, D, t_start, T, prm, Winv, kind, xr, ur, row):
    """Window x_d, u_d from the derivative table D (rows of ``DERIV_COLUMNS``) with the disturbance
    slots of prm: each knot's row interpolated into ``row`` (scratch), then ``_flat_row``."""
    N = ur.shape[0]
    hi = -1
    for k in range(N + 1):
        i0, wt = _interp_index(t0_tab, dt_tab, M, t_start + k * T)
        j = i0 - base
        if j < 0 or j + 1 >= n:
            return -1
        c0 = 1.0 - wt
        for i in range(D.shape[1]):
            row[i] = c0 * D[j, i] + wt * D[j + 1, i]
        _flat_row(row, prm, Winv, kind, xr[k], ur[min(k, N - 1)], k < N)
        if i0 + 1 > hi:
            hi = i0 + 1
    return hi


@njit(**JIT)
def _rows_to_front(A, start, count):
    """A[0:count] = A[start:start + count] in place (rows ascending: the overlap is safe)."""
    for i in range(count):
        for c in range(A.shape[1]):
            A[i, c] = A[start + i, c]


class TabulatedReference:
    """A reference sampled on a uniform grid t0 + i dt (i = 0 .. M-1); beyond the ends the end values are held.

    Holds x_d, u_d (``xd``, ``ud``: the estimation-free path, bit for bit as before) and/or the
    derivatives (``derivs`` (M, 18): p, v, a, j, s, psi, psi_dot, psi_ddot) from which ``fill_estimated``
    computes a window with disturbance estimates; ``fill``/``at`` use x_d, u_d when present,
    else the derivative path with neutral estimates. This class holds the whole table;
    ``WindowedReference`` (what a flight uses) the same rows, a window at a time."""

    def __init__(self, t0_s: float, dt_s: float, xd: np.ndarray | None, ud: np.ndarray | None,
                 derivs: np.ndarray | None = None, kind: str = "flatness", params: VehicleParams | None = None):
        if xd is not None:
            if xd.shape[0] < 2 or ud is None or xd.shape != (ud.shape[0], NX) or ud.shape[1] != NU:
                raise ValueError("reference table needs >= 2 rows of 12 states and 4 inputs")
            if not (np.all(np.isfinite(xd)) and np.all(np.isfinite(ud))):
                raise ValueError("reference table holds non-finite values")
        if derivs is not None:
            if derivs.ndim != 2 or derivs.shape[0] < 2 or derivs.shape[1] != DERIV_COLUMNS:
                raise ValueError("derivative table needs >= 2 rows of (p, v, a, j, s, psi, psi_dot, psi_ddot)")
            if not np.all(np.isfinite(derivs)):
                raise ValueError("derivative table holds non-finite values")
            if params is None or kind not in KIND_CODES:
                raise ValueError("a derivative table needs the vehicle parameters and the reference kind")
        if xd is None and derivs is None:
            raise ValueError("reference needs x_d, u_d or a derivative table")
        rows = len(xd) if xd is not None else len(derivs)
        self._setup(t0_s, dt_s, rows, kind, params if derivs is not None else None)
        self._X = None if xd is None else np.ascontiguousarray(xd)
        self._U = None if ud is None else np.ascontiguousarray(ud)
        self._D = None if derivs is None else np.ascontiguousarray(derivs, dtype=float)
        # the heading reference alone (MPC.step unwraps a measured yaw next to it)
        self._psi = np.ascontiguousarray(self._X[:, 8] if self._X is not None else self._D[:, 15])
        self._n = rows

    def _setup(self, t0_s: float, dt_s: float, rows: int, kind: str, params: VehicleParams | None) -> None:
        """The grid (t0, dt, M rows), the kind, the compiled path's constants and the scratch rows."""
        self.t0_s = float(t0_s)
        self.dt_s = float(dt_s)
        self.kind = kind
        self._rows = int(rows)
        self._base = 0                 # the table row held in the arrays' row 0
        self._refill_row = self._rows  # a fill reading this row or a later one asks for rows ahead
        if params is not None:
            self._kind_code = KIND_CODES[kind]
            self._prm0 = params.as_array()
            self._winv = np.ascontiguousarray(np.linalg.inv(params.allocation_paper()))
            self._row = np.zeros(DERIV_COLUMNS)
        self._xw = np.zeros((2, NX))   # state_at / at scratch
        self._uw = np.zeros((1, NU))

    @property
    def xd(self):
        return self._X

    @property
    def ud(self):
        return self._U

    @property
    def derivs(self):
        return self._D

    @property
    def has_derivatives(self) -> bool:
        return self._D is not None

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.dt_s * (self._rows - 1)

    def fill(self, t_start_s: float, T: float, xr: np.ndarray, ur: np.ndarray) -> None:
        """xr[k] = x_d(t_start + k T) for k = 0..N, ur[k] = u_d(...) for k = 0..N-1."""
        if self._X is None:
            self.fill_estimated(t_start_s, T, xr, ur, self._prm0)
            return
        t, T = float(t_start_s), float(T)
        hi = _fill(self.t0_s, self.dt_s, self._rows, self._base, self._n, self._X, self._U, t, T, xr, ur)
        if hi < 0 or hi >= self._refill_row:
            self._advance(t, t + ur.shape[0] * T, hi)
            if hi < 0:
                _fill(self.t0_s, self.dt_s, self._rows, self._base, self._n, self._X, self._U, t, T, xr, ur)

    def fill_estimated(self, t_start_s: float, T: float, xr: np.ndarray, ur: np.ndarray, prm: np.ndarray) -> None:
        """The window with the disturbance slots of ``prm`` (thrust scale, force, torque)."""
        t, T = float(t_start_s), float(T)
        hi = _fill_derivs(self.t0_s, self.dt_s, self._rows, self._base, self._n, self._D, t, T, prm, self._winv,
                          self._kind_code, xr, ur, self._row)
        if hi < 0 or hi >= self._refill_row:
            self._advance(t, t + ur.shape[0] * T, hi)
            if hi < 0:
                _fill_derivs(self.t0_s, self.dt_s, self._rows, self._base, self._n, self._D, t, T, prm, self._winv,
                             self._kind_code, xr, ur, self._row)

    def yaw_at(self, t_s: float) -> float:
        """psi_d at t_s (paper frame, rad), interpolated as ``fill`` does."""
        t = float(t_s)
        psi = _column_at(self.t0_s, self.dt_s, self._rows, self._base, self._n, self._psi, t)
        if psi != psi:
            self._advance(t, t, -1)
            psi = _column_at(self.t0_s, self.dt_s, self._rows, self._base, self._n, self._psi, t)
        return psi

    def _advance(self, t_from_s: float, t_to_s: float, hi: int) -> None:
        """Make rows for [t_from, t_to] held (hi < 0) or rows ahead ready: the whole table holds all."""
        raise AssertionError("a whole table holds every row")

    def state_at(self, t_s: float) -> np.ndarray:
        """x_d(t_s) (12,) in a buffer that the next call overwrites (per-tick use: no allocation)."""
        self.fill(t_s, 0.0, self._xw, self._uw)
        return self._xw[0]

    def at(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """(x_d, u_d) at each time of t_s: new arrays (len(t), 12), (len(t), 4)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        xr = np.zeros((len(t), NX))
        ur = np.zeros((max(len(t), 1), NU))
        for i, ti in enumerate(t):
            self.fill(float(ti), 0.0, self._xw, self._uw)
            xr[i] = self._xw[0]
            ur[i] = self._uw[0]
        return xr, ur


class WindowedReference(TabulatedReference):
    """The reference ``tabulate`` makes, held as a window of its rows around the times asked for and
    computed from the trajectory as time advances: same grid t0 + i dt (the same integers i), same
    vectorized code, same kernels, so every fill gives the whole table's numbers bit for bit, while
    memory and start-up do not depend on the duration.

    A fill that reads within ``PIECE_ROWS`` of the window's end adds the next ``PIECE_ROWS`` rows
    (a fraction of a millisecond: a tick never waits long), first dropping the rows more than
    ``BACK_ROWS`` before the time asked when the buffers are full. A time outside the window (the
    start, a jump) moves the window there at once. ``shift_paper_m``: the whole reference translated
    (positions of x_d and of the derivative rows, as the campaign's start offsets need).
    Rows where the thrust direction is undefined (free fall) are clamped by the kernels and counted in
    ``undefined_rows``; in the first window they raise, as ``tabulate`` does (a mission's validation
    covers the rest: docs/missions.md)."""

    BACK_ROWS = 40     # kept before the time asked (the state's time can lag the tick's)
    PIECE_ROWS = 200   # computed per top-up

    def __init__(self, traj: Trajectory, params: VehicleParams, kind: str, duration_s: float,
                 dt_s: float = 0.005, t0_s: float = 0.0, tables: str = "both", horizon_s: float = 4.2,
                 shift_paper_m=None, rows_source=None):
        _check_kind_tables(kind, tables)
        rows = int(round(duration_s / dt_s)) + 1
        if rows < 2:
            raise ValueError("reference table needs >= 2 rows of 12 states and 4 inputs")
        self._setup(t0_s, dt_s, rows, kind, params)
        self.traj = traj
        # rows_source: the derivative rows of this grid, computed once (``derivative_rows``) and
        # shared by the windows of one trajectory (a campaign's flights of one mission): the same
        # numbers as computed here piece by piece, without computing them again
        if rows_source is not None and rows_source.shape != (rows, DERIV_COLUMNS):
            raise ValueError(f"rows_source must hold ({rows}, {DERIV_COLUMNS}) rows, got {rows_source.shape}")
        self._source = rows_source
        self._params = params
        shift = None if shift_paper_m is None else np.asarray(shift_paper_m, dtype=float)
        self._shift = shift.copy() if shift is not None and np.any(shift) else None
        self._states = tables != "derivatives"
        self._with_derivs = tables != "states"
        self._X = self._U = self._D = None
        self._horizon_rows = int(math.ceil(float(horizon_s) / self.dt_s)) + 2
        self._allocate(self._horizon_rows + self.BACK_ROWS + 2 * self.PIECE_ROWS)
        self._n = 0
        self.undefined_rows = 0
        self.refills = 0              # top-ups (rows ahead added during a fill)
        self.worst_refill_s = 0.0     # the longest top-up (wall time)
        self.moves = 0                # windows moved to a time not held (the start, jumps)
        self.worst_move_s = 0.0
        for a in (self._X, self._U, self._D):  # compiled (or loaded) now, not at the first drop mid-flight
            if a is not None:
                _rows_to_front(a, 0, 0)
        self._compute(0, min(self._rows, self._horizon_rows + self.PIECE_ROWS))
        if self.undefined_rows:
            raise ValueError("flatness reference: thrust direction undefined (free fall or horizontal thrust)")

    @staticmethod
    def derivative_rows(traj: Trajectory, duration_s: float, dt_s: float = 0.005, t0_s: float = 0.0) -> np.ndarray:
        """Every derivative row of the grid a window of these arguments holds, in one table (its
        ``rows_source``): the rows ``_compute`` makes (same times t0 + i dt, same vectorized code)."""
        rows = int(round(duration_s / dt_s)) + 1
        return np.ascontiguousarray(derivative_table(traj, t0_s + dt_s * np.arange(0, rows)))

    @property
    def xd(self):
        raise AttributeError("a windowed reference holds no whole x_d table (tabulate makes one)")

    @property
    def ud(self):
        raise AttributeError("a windowed reference holds no whole u_d table (tabulate makes one)")

    @property
    def derivs(self):
        raise AttributeError("a windowed reference holds no whole derivative table (tabulate makes one)")

    @property
    def has_derivatives(self) -> bool:
        return self._with_derivs

    @property
    def nbytes(self) -> int:
        """Bytes of the window's arrays."""
        return sum(a.nbytes for a in (self._X, self._U, self._D, self._psi) if a is not None)

    def _allocate(self, capacity: int) -> None:
        """Buffers of ``capacity`` rows, the rows held so far kept."""
        n = getattr(self, "_n", 0)
        def grown(old, cols):
            new = np.zeros((capacity, cols))
            if old is not None:
                new[:n] = old[:n]
            return new
        if self._states:
            self._X = grown(self._X, NX)
            self._U = grown(self._U, NU)
        if self._with_derivs:
            self._D = grown(self._D, DERIV_COLUMNS)
        psi = np.zeros(capacity)
        if n:
            psi[:n] = self._psi[:n]
        self._psi = psi
        self._capacity = capacity

    def _row_of(self, t_s: float) -> int:
        return _interp_index(self.t0_s, self.dt_s, self._rows, t_s)[0]

    def _advance(self, t_from_s: float, t_to_s: float, hi: int) -> None:
        if not (math.isfinite(t_from_s) and math.isfinite(t_to_s)):
            raise ValueError(f"reference asked at a non-finite time ({t_from_s}, {t_to_s})")
        t0 = time.perf_counter()
        lo = self._row_of(t_from_s)
        if hi < 0:  # not held: move the window to [t_from, t_to]
            first = max(0, lo - self.BACK_ROWS)
            last = min(self._rows, self._row_of(t_to_s) + 2 + self.PIECE_ROWS)
            self._base = first
            self._n = 0
            if last - first > self._capacity:
                self._allocate(last - first)
            self._compute(first, last)
        else:       # held: the next rows ahead
            end = self._base + self._n
            count = min(self.PIECE_ROWS, self._rows - end)
            if count <= 0:
                self._refill_row = self._rows
                return
            if self._n + count > self._capacity:
                drop = max(0, lo - self.BACK_ROWS) - self._base
                if drop > 0:
                    self._drop_front(drop)
                if self._n + count > self._capacity:
                    self._allocate(self._n + count)
            self._compute(end, end + count)
        dt = time.perf_counter() - t0
        if hi < 0:
            self.moves += 1
            self.worst_move_s = max(self.worst_move_s, dt)
        else:
            self.refills += 1
            self.worst_refill_s = max(self.worst_refill_s, dt)

    def _drop_front(self, rows: int) -> None:
        keep = self._n - rows
        for a in (self._X, self._U, self._D):
            if a is not None:
                _rows_to_front(a, rows, keep)
        self._psi[:keep] = self._X[:keep, 8] if self._X is not None else self._D[:keep, 15]
        self._base += rows
        self._n = keep

    def _compute(self, i_from: int, i_to: int) -> None:
        """Table rows i_from .. i_to - 1 (just after the held ones) from the trajectory, as ``tabulate``
        computes them."""
        j0, j1 = i_from - self._base, i_to - self._base
        if self._source is not None:
            D = self._source[i_from:i_to]
        else:
            t = self.t0_s + self.dt_s * np.arange(i_from, i_to)
            D = np.ascontiguousarray(derivative_table(self.traj, t))
        if self._states:
            X, U = self._X[j0:j1], self._U[j0:j1]
            X[:] = 0.0
            if self.kind == "zero_angle":  # zero_angle_reference's rows, from the same numbers
                X[:, 0:6] = D[:, 0:6]
                X[:, 8] = D[:, 15]
                X[:, 11] = D[:, 16]
                U[:] = self._params.u_hover
            else:
                self.undefined_rows += _flat_table(D, self._prm0, self._winv, X, U)
            if self._shift is not None:
                X[:, 0:3] += self._shift
            self._psi[j0:j1] = X[:, 8]
        if self._with_derivs:
            self._D[j0:j1] = D
            Dw = self._D[j0:j1]
            if self.kind == "flatness":
                self.undefined_rows += int(np.count_nonzero(_thrust_undefined(Dw, self._params)))
            if self._shift is not None:
                Dw[:, 0:3] += self._shift
            if not self._states:
                self._psi[j0:j1] = Dw[:, 15]
        self._n = j1
        end = self._base + self._n
        self._refill_row = end - self.PIECE_ROWS if end < self._rows else self._rows


def _thrust_undefined(D: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Rows of a derivative table where the thrust direction is undefined (Rz(-psi) a, as _flat_row
    rotates it)."""
    tx = np.cos(D[:, 15]) * D[:, 6] + np.sin(D[:, 15]) * D[:, 7]
    tz = D[:, 8] + params.gravity_m_s2
    return tx ** 2 + tz ** 2 < 1e-9


def _check_kind_tables(kind: str, tables: str) -> None:
    if kind not in KIND_CODES:
        raise ValueError(f"unknown reference kind {kind!r} (zero_angle, flatness)")
    if tables not in ("both", "states", "derivatives"):
        raise ValueError(f"tables must be both, states or derivatives, got {tables!r}")


def tabulate(traj: Trajectory, params: VehicleParams, kind: str, duration_s: float,
             dt_s: float = 0.005, t0_s: float = 0.0, tables: str = "both") -> TabulatedReference:
    """Tabulate a trajectory over [t0, t0 + duration] as the chosen reference kind, the whole table at once
    (short spans, analysis; a flight holds a ``WindowedReference``).
    ``tables``: "states" (x_d, u_d: the estimation-free path), "derivatives" (p, v, a, j, s: the
    window is computed per solve, with estimates) or "both"."""
    _check_kind_tables(kind, tables)
    n = int(round(duration_s / dt_s)) + 1
    t = t0_s + dt_s * np.arange(n)
    xd = ud = D = None
    if tables != "derivatives":
        if kind == "zero_angle":
            xd, ud = zero_angle_reference(traj, t, params)
        else:
            xd, ud = flatness_reference(traj, t, params)
    if tables != "states":
        D = derivative_table(traj, t)
        if kind == "flatness" and np.any(_thrust_undefined(D, params)):
            raise ValueError("flatness reference: thrust direction undefined (free fall or horizontal thrust)")
    return TabulatedReference(t0_s, dt_s, xd, ud, derivs=D, kind=kind, params=params)
