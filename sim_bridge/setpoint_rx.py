"""The offboard setpoint messages as PX4's mavlink receiver reads them: target and PX4 gates (MAV_FWDEXTSP,
the actuator interface by version), ignored fields, finiteness and range, then PX4's frames turned
into the autopilot's ``Setpoint`` (paper frame, offboard.model.frames). A message that PX4 would drop
gives None; one that fails a check is rejected (counted, logged, STATUSTEXT) and gives None.
"""
from __future__ import annotations

import logging
import math

from offboard.link import px4
from offboard.model import frames, mixer
from sim_bridge.autopilot import Setpoint
from sim_bridge.mavlink import mavlink

log = logging.getLogger("sim_bridge")

MAX_BODY_RATE_RAD_S = 50.0    # setpoint fields beyond these are rejected as out of range
MAX_POSITION_M = 1.0e4
MAX_VELOCITY_M_S = 50.0
MAX_ACCEL_M_S2 = 50.0
MAX_YAW_RATE_RAD_S = 10.0
# SET_POSITION_TARGET_LOCAL_NED type_mask bits (POSITION_TARGET_TYPEMASK)
_POS_BITS, _VEL_BITS, _ACC_BITS = 7, 56, 448
_YAW_IGNORE, _YAW_RATE_IGNORE = 1024, 2048


def _finite(*vals) -> bool:
    return all(math.isfinite(v) for v in vals)


class SetpointDecoder:
    """``sim`` (Simulation: autopilot parameters, truth parameters, sim time), ``for_us(target_system,
    target_component)`` (counts a wrong target), ``notify(severity, text)``, ``stats`` (a Counter)."""

    def __init__(self, sim, px4_version: tuple, for_us, notify, stats):
        self.sim = sim
        self.px4_version = px4_version
        self.for_us = for_us
        self.notify = notify
        self.stats = stats

    def reject(self, what: str, why: str) -> None:
        self.stats["rejected_setpoints"] += 1
        n = self.stats["rejected_setpoints"]
        if n <= 3 or n % 1000 == 0:
            log.warning("%s rejected (%d so far): %s", what, n, why)
            self.notify(4, f"{what} rejected: {why}")

    def _thrust_01(self, thrust: float) -> float:
        """PX4's fill_thrust(): the scalar thrust becomes -z body thrust only for multicopter MAV_TYPEs;
        for MAV_TYPE generic (0) nothing is written (0), for fixed wing it goes along +x (none here)."""
        if int(self.sim.autopilot.p("MAV_TYPE")) in px4.MULTICOPTER_MAV_TYPES:
            return float(thrust)
        self.stats["thrust_not_applied_mav_type"] += 1
        return 0.0

    def attitude_target(self, m) -> Setpoint | None:
        if int(self.sim.autopilot.p("MAV_FWDEXTSP")) != 1:  # PX4: dropped whole, not even proof of life
            self.stats["ignored_mav_fwdextsp_0"] += 1
            return None
        if not self.for_us(m.target_system, m.target_component):
            return None
        what = "SET_ATTITUDE_TARGET"
        tm = m.type_mask
        use_att = not tm & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        use_rates = not tm & (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                              | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
        if tm & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            return self.reject(what, "thrust ignored (type_mask 64) is not supported")
        if not _finite(m.thrust) or not 0.0 <= m.thrust <= 1.0:
            return self.reject(what, f"thrust {m.thrust} not in [0, 1]")
        if use_att:
            q = tuple(m.q)
            if not _finite(*q):
                return self.reject(what, "non-finite quaternion")
            n = math.sqrt(sum(v * v for v in q))
            if not 0.9 <= n <= 1.1:
                return self.reject(what, f"quaternion norm {n:.3f} is not ~1")
            e_paper = frames.euler_ned_to_paper(frames.euler_from_quat(q))
            return Setpoint("attitude", self.sim.t_s, thrust_01=self._thrust_01(m.thrust),
                            euler_paper_rad=tuple(e_paper))
        if use_rates:
            yaw_rate = 0.0 if tm & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else m.body_yaw_rate
            r = (m.body_roll_rate, m.body_pitch_rate, yaw_rate)
            if not _finite(*r) or max(abs(v) for v in r) > MAX_BODY_RATE_RAD_S:
                return self.reject(what, f"body rates {r} non-finite or out of range")
            return Setpoint("rates", self.sim.t_s, thrust_01=self._thrust_01(m.thrust),
                            rates_paper_rad_s=tuple(frames.body_frd_to_paper(r)))
        return self.reject(what, "neither attitude nor body rates used")

    def actuator_control_target(self, m) -> Setpoint | None:
        if px4.ignores_actuator_controls(self.px4_version):
            # PX4 v1.14+ has no handler for it (PR #20837): ignored, not proof of life, no answer
            self.stats["ignored_actuator_control_target"] += 1
            if self.stats["ignored_actuator_control_target"] == 1:
                log.warning("SET_ACTUATOR_CONTROL_TARGET ignored: PX4 %s does not accept it (only < 1.14; "
                            "sim-bridge --px4-version 1.13.3 does)", px4.version_text(self.px4_version))
            return None
        if int(self.sim.autopilot.p("MAV_FWDEXTSP")) != 1:  # PX4 <= 1.13 guards this handler with it too
            self.stats["ignored_mav_fwdextsp_0"] += 1
            return None
        if not self.for_us(m.target_system, m.target_component):
            return None
        if m.group_mlx != 0:  # only group 0 ([roll, pitch, yaw, thrust]) drives the rotors
            self.stats["ignored_actuator_groups"] += 1
            return None
        c = tuple(m.controls[0:4])
        if not _finite(*c):
            return self.reject("SET_ACTUATOR_CONTROL_TARGET", "non-finite control")
        if max(abs(v) for v in c[0:3]) > 1.0 + 1e-6 or not -1e-6 <= c[3] <= 1.0 + 1e-6:
            return self.reject("SET_ACTUATOR_CONTROL_TARGET", f"controls {c} out of range")
        rpy_paper = frames.body_frd_to_paper(c[0:3])
        u = mixer.u_from_normalized((rpy_paper[0], rpy_paper[1], rpy_paper[2], c[3]), self.sim.vehicle.params)
        return Setpoint("actuator", self.sim.t_s, u=tuple(u))

    def position_target_local_ned(self, m) -> Setpoint | None:
        if not self.for_us(m.target_system, m.target_component):
            return None
        what = "SET_POSITION_TARGET_LOCAL_NED"
        if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return self.reject(what, f"frame {m.coordinate_frame} unsupported")
        tm = m.type_mask
        groups = {"position": (_POS_BITS, (m.x, m.y, m.z), MAX_POSITION_M),
                  "velocity": (_VEL_BITS, (m.vx, m.vy, m.vz), MAX_VELOCITY_M_S),
                  "acceleration": (_ACC_BITS, (m.afx, m.afy, m.afz), MAX_ACCEL_M_S2)}
        used = {}
        for name, (bits, vals, lim) in groups.items():
            ign = tm & bits
            if ign == bits:
                continue
            if ign:
                return self.reject(what, f"partial {name} mask unsupported")
            if not _finite(*vals) or max(abs(v) for v in vals) > lim:
                return self.reject(what, f"{name} {vals} non-finite or out of range")
            used[name] = tuple(frames.world_ned_to_paper(vals))
        if "position" not in used and "velocity" not in used:
            return self.reject(what, "no position or velocity used")
        yaw = yaw_rate = None
        if not tm & _YAW_IGNORE:
            if not _finite(m.yaw):
                return self.reject(what, "non-finite yaw")
            yaw = float(frames.euler_ned_to_paper((0.0, 0.0, m.yaw))[2])
        if not tm & _YAW_RATE_IGNORE:
            if not _finite(m.yaw_rate) or abs(m.yaw_rate) > MAX_YAW_RATE_RAD_S:
                return self.reject(what, "yaw rate non-finite or out of range")
            yaw_rate = float(frames.euler_ned_to_paper((0.0, 0.0, m.yaw_rate))[2])
        return Setpoint("position", self.sim.t_s, position_paper_m=used.get("position"),
                        velocity_paper_m_s=used.get("velocity"), accel_paper_m_s2=used.get("acceleration"),
                        yaw_paper_rad=yaw, yaw_rate_paper_rad_s=yaw_rate)
