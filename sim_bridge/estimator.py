"""What the simulated vehicle's EKF2 reports: the measured truth in the EKF's local frame, with the
reset counter, the ESTIMATOR_STATUS flags and the variances that ODOMETRY carries (docs/sim-bridge.md
"Estimator").

Local frame: position_local = position_truth_ned + offset, with offset = ``start_local_ned_m`` at boot
(the EKF origin lies away from where the vehicle starts) plus ``reset_position_ned_m`` once the reset
at ``reset_at_s`` has happened; the heading gains ``reset_yaw_rad`` at the same moment. Every reset
increments ``reset_counter`` (uint8, as ODOMETRY's), like PX4's EKF2 on a position or heading reset.
Inside the window [invalid_at_s, invalid_at_s + invalid_s) the estimate is reported bad (the reported
values stay the truth's): no position or velocity solution flags and GPS_GLITCH set, variances large,
or both (``invalid_report``). ``variances_unknown`` sends ODOMETRY's covariance as NaN (unknown).
The truth itself never moves with any of this; the autopilot's own controllers fly on the truth.
"""
from __future__ import annotations

import math

import numpy as np

from offboard.model import frames
from sim_bridge.config import EstimatorConfig, NoiseConfig
from sim_bridge.mavlink import mavlink

GOOD_FLAGS = (mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
              | mavlink.ESTIMATOR_POS_HORIZ_REL | mavlink.ESTIMATOR_POS_HORIZ_ABS | mavlink.ESTIMATOR_POS_VERT_ABS
              | mavlink.ESTIMATOR_PRED_POS_HORIZ_REL | mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS)
BAD_FLAGS = mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_GPS_GLITCH  # attitude only, GPS glitch
INVALID_POSITION_VARIANCE_M2 = 100.0     # (10 m)^2 while the estimate is bad
INVALID_VELOCITY_VARIANCE_M2_S2 = 25.0   # (5 m/s)^2


class Estimator:
    def __init__(self, cfg: EstimatorConfig, noise: NoiseConfig):
        self.cfg = cfg
        self.noise = noise
        self.offset_ned_m = np.array(cfg.start_local_ned_m, dtype=float)
        self.yaw_offset_rad = 0.0
        self.reset_counter = 0
        self._reset_done = False

    def update(self, t_s: float) -> bool:
        """Apply the configured reset once its time has come; True when it happened now."""
        c = self.cfg
        if self._reset_done or c.reset_at_s is None or t_s + 1e-9 < c.reset_at_s:
            return False
        self._reset_done = True
        self.offset_ned_m = self.offset_ned_m + np.asarray(c.reset_position_ned_m, dtype=float)
        self.yaw_offset_rad += c.reset_yaw_rad
        self.reset_counter = (self.reset_counter + 1) % 256
        return True

    def view(self, obs: dict) -> dict:
        """A measurement (``Sensors.measure``) as the EKF reports it: local-frame position, heading."""
        if not np.any(self.offset_ned_m) and self.yaw_offset_rad == 0.0:
            return obs
        out = dict(obs)
        out["position_ned_m"] = obs["position_ned_m"] + self.offset_ned_m
        if self.yaw_offset_rad != 0.0:
            e = np.array(obs["euler_ned_rad"], dtype=float)
            e[2] = (e[2] + self.yaw_offset_rad + math.pi) % (2.0 * math.pi) - math.pi
            out["euler_ned_rad"] = e
            out["quat_ned"] = frames.quat_from_euler(e)
        return out

    def valid(self, t_s: float) -> bool:
        c = self.cfg
        return c.invalid_at_s is None or not c.invalid_at_s <= t_s < c.invalid_at_s + c.invalid_s

    def flags_valid(self, t_s: float) -> bool:
        """What ESTIMATOR_STATUS says (``invalid_report`` "variances" keeps its flags good)."""
        return self.cfg.invalid_report == "variances" or self.valid(t_s)

    def flags(self, t_s: float) -> int:
        return GOOD_FLAGS if self.flags_valid(t_s) else BAD_FLAGS

    def variances(self, t_s: float) -> dict:
        """Diagonal variances as EKF2 publishes them (position, orientation, velocity; SI units); NaN
        when configured unknown."""
        n = self.noise
        if self.cfg.variances_unknown:
            return {k: (math.nan,) * 3 for k in ("position", "orientation", "velocity")}
        good = self.cfg.invalid_report == "flags" or self.valid(t_s)
        return {"position": (n.position_std_m ** 2 if good else INVALID_POSITION_VARIANCE_M2,) * 3,
                "orientation": (n.attitude_std_rad ** 2,) * 3,
                "velocity": (n.velocity_std_m_s ** 2 if good else INVALID_VELOCITY_VARIANCE_M2_S2,) * 3}

    def origin_geodetic(self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float) -> tuple:
        """(lat, lon, alt AMSL) of the local frame's origin, given the truth's start (config home)."""
        s = np.asarray(self.cfg.start_local_ned_m, dtype=float)
        lat, lon = frames.geodetic_from_ned(home_lat_deg, home_lon_deg, -s)
        return lat, lon, home_alt_m + float(s[2])
