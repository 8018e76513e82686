"""The rotor mixer of Eq. (2)-(3): u <-> (Fz, Mx, My, Mz), and its normalized form.

Layout ("+", paper frame forward-left-up): rotor 1 front (+x), 2 right (-y), 3 back (-x),
4 left (+y); 1 and 3 spin so that their drag torque is -beta u about z, 2 and 4 +beta u.
Normalized form (the `actuator` interface, paper body frame; ``frames`` flips it to FRD):
  thrust = sum(u) / (4 u_max)          in [0, 1]
  roll   = (u4 - u2) / u_max           in [-1, 1]   (Mx / (alpha L u_max))
  pitch  = (u3 - u1) / u_max           in [-1, 1]   (My / (alpha L u_max))
  yaw    = (-u1 + u2 - u3 + u4) / (2 u_max) in [-1, 1] (Mz / (2 beta u_max))
Both maps are linear and exactly invertible.
"""
from __future__ import annotations

import numpy as np

from offboard.model.params import VehicleParams


def wrench_from_u(u, params: VehicleParams) -> np.ndarray:
    """Eq. (2)-(3): [Fz_n, Mx_nm, My_nm, Mz_nm] in the paper body frame."""
    u = np.asarray(u, dtype=float)
    a, L, b = params.thrust_coeff_n, params.arm_length_m, params.drag_torque_coeff_nm
    return np.array([a * u.sum(), a * L * (u[3] - u[1]), a * L * (u[2] - u[0]),
                     b * (-u[0] + u[1] - u[2] + u[3])])


def u_from_wrench(w, params: VehicleParams) -> np.ndarray:
    """Exact inverse of ``wrench_from_u`` (no clipping)."""
    Fz, Mx, My, Mz = (float(v) for v in w)
    a, L, b = params.thrust_coeff_n, params.arm_length_m, params.drag_torque_coeff_nm
    s, x, y, z = Fz / a, Mx / (a * L), My / (a * L), Mz / b
    u13, u24 = 0.5 * (s - z), 0.5 * (s + z)
    return np.array([0.5 * (u13 - y), 0.5 * (u24 - x), 0.5 * (u13 + y), 0.5 * (u24 + x)])


def normalized_from_u(u, params: VehicleParams) -> np.ndarray:
    """[roll, pitch, yaw, thrust] normalized as in the module docstring (paper body frame)."""
    u = np.asarray(u, dtype=float)
    um = params.u_max
    return np.array([(u[3] - u[1]) / um, (u[2] - u[0]) / um,
                     (-u[0] + u[1] - u[2] + u[3]) / (2.0 * um), u.sum() / (4.0 * um)])


def u_from_normalized(n, params: VehicleParams) -> np.ndarray:
    """Exact inverse of ``normalized_from_u``."""
    roll, pitch, yaw, thrust = (float(v) for v in n)
    um = params.u_max
    s, x, y, z = 4.0 * um * thrust, um * roll, um * pitch, 2.0 * um * yaw
    u13, u24 = 0.5 * (s - z), 0.5 * (s + z)
    return np.array([0.5 * (u13 - y), 0.5 * (u24 - x), 0.5 * (u13 + y), 0.5 * (u24 + x)])


def collective_thrust_normalized(u, params: VehicleParams) -> float:
    """Collective thrust as a 0-1 fraction of the maximum 4 alpha u_max (SET_ATTITUDE_TARGET.thrust)."""
    return float(np.sum(u)) / (4.0 * params.u_max)
