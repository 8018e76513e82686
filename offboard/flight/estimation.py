"""The vehicle's estimate watched every tick, and the disturbance estimator's feed."""
from __future__ import annotations

import logging
import math

import numpy as np

from offboard.control.ground import resting_on_start_ground
from offboard.estimation import group_names
from offboard.guard import estimate_problem
from offboard.model import frames
from offboard.model.params import NX

ESTIMATOR_STATUS_MAX_AGE_S = 3.0  # older ESTIMATOR_STATUS flags are not judged


class EstimateWatch:
    """In-flight estimator gates: ESTIMATOR_STATUS flags, ODOMETRY variances (NaN = unknown) and
    reset_counter. On a reset the jump (position and heading beyond what the previous state's
    velocity and yaw rate explain) joins ``frame_offset`` (``guard.estimator_reset: shift``): the
    mission goes on where the vehicle physically is, as PX4 shifts its own setpoints on an EKF2
    reset, and the MPC is reset so that it re-plans from the new state instead of chasing the jump."""

    def __init__(self, link, mpc, guard_cfg, event):
        self.link, self.mpc, self.guard_cfg = link, mpc, guard_cfg
        self.event = event
        # EKF resets so far, as jumps of the estimate (paper frame: position 0:3, yaw 8)
        self.frame_offset = np.zeros(NX)
        self._shifted = False       # any(frame_offset), kept with it
        self.reset_counter = None   # ODOMETRY reset_counter last seen
        self._problem = None        # the estimate problem in force, None = fine
        self._x_prev = None         # the previous state as received, and its vehicle time
        self._x_prev_usec = -1

    def update(self, x, fresh: bool):
        """(estimate problem or None, reset description or None) for this tick; events on every change."""
        tel = self.link.tel
        reset = None
        rc = tel.x_reset_counter
        if fresh and rc is not None:
            if self.reset_counter is not None and rc != self.reset_counter:
                reset = self._on_reset(x, rc)
            self.reset_counter = rc
        if fresh:
            self._x_prev = None if x is None else np.array(x, dtype=float)
            self._x_prev_usec = tel.x_time_usec
        recent = self.link.clock() - tel.estimator_status_s <= ESTIMATOR_STATUS_MAX_AGE_S
        problem = estimate_problem(tel.estimator_flags if recent else None, tel.x_position_var_m2,
                                   tel.x_velocity_var_m2_s2, self.guard_cfg)
        if (problem is None) != (self._problem is None):
            if problem is None:
                self.event("estimate valid again: the MPC re-plans from the current state")
                self.mpc.reset()
            else:
                self.event(f"estimate invalid: {problem[1]}", logging.WARNING)
        self._problem = problem
        return problem, reset

    def _on_reset(self, x, rc) -> str:
        tel = self.link.tel
        jump = np.zeros(NX)
        if self._x_prev is not None and x is not None:
            dt = max(0.0, (tel.x_time_usec - self._x_prev_usec) * 1e-6)
            p = self._x_prev
            jump[0:3] = x[0:3] - (p[0:3] + p[3:6] * dt)
            jump[8] = (x[8] - (p[8] + p[11] * dt) + math.pi) % (2 * math.pi) - math.pi
        ned = frames.world_paper_to_ned(jump[0:3])
        text = (f"ODOMETRY reset_counter {self.reset_counter} -> {rc}: position jumped "
                f"{float(np.linalg.norm(jump[0:3])):.2f} m (NED {np.round(ned, 2).tolist()}), heading "
                f"{math.degrees(frames.yaw_paper_to_ned(jump[8])):+.1f} deg")
        if self.guard_cfg.estimator_reset == "shift":
            self.frame_offset += jump
            self._shifted = bool(np.any(self.frame_offset))
        self.mpc.reset()
        if self.mpc.estimator is not None:  # the state jumped, the disturbances did not
            self.mpc.estimator.restart()
        return text

    def in_mission_frame(self, x):
        """The state with the EKF resets' jumps taken out (identity until the first reset)."""
        if x is None or not self._shifted:
            return x
        return np.asarray(x, dtype=float) - self.frame_offset

    def offset_summary(self) -> dict:
        return {"ned_m": [round(float(v), 4) for v in frames.world_paper_to_ned(self.frame_offset[0:3])],
                "yaw_ned_deg": round(math.degrees(frames.yaw_paper_to_ned(self.frame_offset[8])), 3)}


# A variance ODOMETRY reports below this 1-sigma (m, m/s, rad, rad/s) is taken as this: a noiseless source
# (a simulator's truth) reports 0, and ODOMETRY's float32 fields resolve 1e-5 at 100 m or 100 m/s. The
# filter then trusts the sample as what it is: its force estimate follows as fast as its process noise allows.
EXACT_TELEMETRY_STD = 1e-5


def odometry_variance(m, est) -> np.ndarray | None:
    """R (12,) from ODOMETRY's covariance diagonals (pose: x y z roll pitch yaw; velocity: vx vy vz
    and the body rates); a group whose entries are not all finite and >= 0 (NaN: unknown) keeps the
    configured value; reported variances are floored at ``EXACT_TELEMETRY_STD`` squared (0: exact).
    The velocity and rate variances are used as they are for the world velocity and the
    Euler-angle rates (isotropic within a group: the largest entry of the group)."""
    pc = getattr(m, "pose_covariance", None)  # a message without the fields (not a lazy attribute)
    vc = getattr(m, "velocity_covariance", None)
    if pc is None or vc is None:
        return None
    r = est._rdiag_default.copy()
    for k, (cov, idx) in enumerate(((pc, (0, 6, 11)), (vc, (0, 6, 11)), (pc, (15, 18, 20)), (vc, (15, 18, 20)))):
        vals = [float(cov[i]) for i in idx]
        if all(math.isfinite(v) and v >= 0.0 for v in vals):
            r[3 * k:3 * k + 3] = max(max(vals), EXACT_TELEMETRY_STD ** 2)
    return r


class EstimatorFeed:
    """The disturbance estimator's inputs: every accepted ODOMETRY (also those no tick uses) with
    its time stamp, contact with the ground, the inputs that acted, its range events."""

    def __init__(self, link, mpc, watch: EstimateWatch, lockstep: bool, use_odometry_covariance: bool, guard, event):
        self.link, self.mpc, self.watch, self.guard = link, mpc, watch, guard
        self.lockstep = lockstep
        self.use_odometry_covariance = use_odometry_covariance
        self.event = event
        self.origin = None          # MissionOrigin, from the mission's first tick
        self.out_of_range_events = 0
        self._mask = 0              # estimate groups outside their range (last update)
        self._cov_key = None        # the ODOMETRY covariance R was last built from

    @property
    def estimator(self):
        return self.mpc.estimator

    def sample_time_m(self) -> float:
        """Mission time of the newest state sample: the vehicle's time stamp in lockstep; in real
        time our clock at its arrival less its measured backlog (the age ``StateFeed`` reports)."""
        tel = self.link.tel
        if self.lockstep:
            return tel.x_time_usec * 1e-6 - self.origin.t0_s
        return tel.x_received_s - tel.x_backlog_s - self.origin.t0_s

    def resting(self, x) -> bool:
        """Whether the vehicle may rest on the ground: it barely moves vertically (|vz| < 0.1 m/s)
        and is within 5 cm of its start height, or within 0.1 m while it reports ON_GROUND
        (EXTENDED_SYS_STATE shows touchdown and lift-off up to 1 s late, hence the height and
        velocity tests). False before the mission's first tick."""
        if self.origin is None or self.origin.z0_m is None:
            return False
        z0 = self.origin.z0_m
        return resting_on_start_ground(x, z0) or (self.link.tel.on_ground and resting_on_start_ground(x, z0, 0.1))

    def on_message(self, m) -> None:
        """The link's message hook: every accepted ODOMETRY is fused with its time stamp."""
        if m.get_type() != "ODOMETRY" or self.origin is None:
            return
        tel = self.link.tel
        if tel.x is None or tel.x_time_usec != m.time_usec:
            return  # refused by the link (non-finite, not newer, time jump): never fused
        rc = self.watch.reset_counter
        if rc is not None and tel.x_reset_counter != rc:
            return  # an EKF reset the next tick handles (shift, estimator restart): not fused across the jump
        if self.use_odometry_covariance:
            pc, vc = m.pose_covariance, m.velocity_covariance
            key = (pc[0], pc[6], pc[11], pc[15], pc[18], pc[20], vc[0], vc[6], vc[11], vc[15], vc[18], vc[20])
            if key != self._cov_key:  # R changes rarely: rebuild it only then
                self._cov_key = key
                self.estimator.set_telemetry_variance(odometry_variance(m, self.estimator))
        x = self.watch.in_mission_frame(tel.x)
        if self.origin.z0_m is not None:  # contact forces are no disturbance to learn: frozen on the ground
            self.estimator.airborne = not self.resting(x)
        self.mpc.observe(x, self.sample_time_m())

    def note_applied(self, r, t_m: float, u) -> None:
        """The guard sent its own command (u) or nothing (None) in place of the MPC's."""
        if self.estimator is None:
            return
        if r is not None:
            if u is None:
                self.mpc.discard_applied()
            else:
                self.mpc.replace_applied(u)
        elif u is not None:
            self.estimator.record_input(t_m, u)

    def check_ranges(self) -> None:
        """An estimate reaching its configured range is an event; the guard may act on it."""
        mask = self.estimator.out_of_range_mask
        new = mask & ~self._mask
        self._mask = mask
        if new:
            self.out_of_range_events += 1
            groups = group_names(new)
            e = self.estimator.estimates
            self.event(f"estimate out of range: {', '.join(groups)} (force {np.round(e.force_world_n, 3).tolist()} N, "
                       f"thrust scale {e.thrust_scale:.3f}; clamped at estimation ranges)", logging.WARNING)
            self.guard.estimate_out_of_range(groups)

    def summary(self) -> dict:
        """The estimator's final values with units (summary.json, offboard status)."""
        est = self.estimator
        if est is None:
            return {"enabled": False}
        return {"enabled": True, "rotation": est.rotation, **est.estimates.as_dict(),
                "out_of_range_events": self.out_of_range_events}

    def csv_cells(self) -> list:
        est = self.estimator
        if est is None or not est.initialized:
            return [""] * 10
        z = est.z
        return [f"{v:.6g}" for v in z[12:20]] + [f"{est.actuation_delay_s:.3f}", f"{est.stats[0]:.4g}"]
