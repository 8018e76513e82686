"""The ground, which the paper's model does not have: when the vehicle may be resting on it, and the
rotor input the `actuator` interface sends then (shared by the daemon and campaigns' direct mode).

The MPC plans to tilt toward the reference; the ground holds the vehicle level; the next solve, from
level again, asks for the same moment, and the rotors' differential thrust builds up while the
collective climbs to the weight: at lift-off all of it acts at once and the vehicle flips. So while
resting, only the MPC's collective thrust goes out, on every rotor alike.

At the end of a landing the reference rests on the ground, where the model's thrust balance holds the
vehicle at its weight: it hops and the wind slides it. Once it rests there, the rotors are spooled
down to idle for the rest of the mission (PX4's land detector does the same before disarming).
"""
from __future__ import annotations

import numpy as np

from offboard.model.mixer import u_from_wrench, wrench_from_u
from offboard.model.params import VehicleParams


RESTING_HEIGHT_M = 0.05     # may be resting: within this of the start height, |vz| < 0.1 m/s
TOUCHDOWN_HEIGHT_M = 0.01   # touched down at a landing's end (5 sigma of an EKF's 2 mm)
TOUCHDOWN_MARGIN_M = 0.05   # the reference this close above its final height: the touchdown part
TOUCHDOWN_SCAN_S = 120.0    # how far back from the end the touchdown part is looked for


def resting_on_start_ground(x, z0_m: float | None, within_m: float = RESTING_HEIGHT_M) -> bool:
    """Barely moving vertically (|vz| < 0.1 m/s) within ``within_m`` of the height of the mission's
    first tick (paper frame, z up); False before that tick."""
    if z0_m is None:
        return False
    return abs(float(x[5])) < 0.1 and float(x[2]) - z0_m < within_m


def thrust_only_u(u, params: VehicleParams) -> np.ndarray:
    """The collective thrust of u on every rotor (no moments), within the bounds."""
    fz = float(wrench_from_u(u, params)[0])
    return np.clip(u_from_wrench((fz, 0.0, 0.0, 0.0), params), params.u_min, params.u_max)


def touchdown_time_s(reference, duration_s: float, step_s: float = 0.02) -> float | None:
    """Mission time from which the reference stays within TOUCHDOWN_MARGIN_M above its final height,
    when it ends at rest at the height it started from (a landing on the start ground); else None.
    ``reference.state_at(t)``: x_d(t) in the paper frame (z up)."""
    x_end = np.array(reference.state_at(duration_s))
    z_start = float(reference.state_at(0.0)[2])
    if abs(float(x_end[2]) - z_start) > 0.01 or float(np.max(np.abs(x_end[3:6]))) > 1e-3:
        return None
    t = float(duration_s)
    t_stop = max(0.0, t - TOUCHDOWN_SCAN_S)
    while t - step_s >= t_stop and float(reference.state_at(t - step_s)[2]) - float(x_end[2]) < TOUCHDOWN_MARGIN_M:
        t -= step_s
    return t
