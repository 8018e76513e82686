"""The telemetry the simulated vehicle sends: one builder per MAVLink message, from the simulation's
measured state at its sim time (docs/sim-bridge.md "Telemetry"). Builders only encode; when and to
whom a message goes is the streams' and the endpoint's business.
"""
from __future__ import annotations

import math

import numpy as np

from offboard.link import px4
from offboard.model import frames
from sim_bridge.autopilot import Mode
from sim_bridge.mavlink import mavlink

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
EARTH_FIELD_NED_GAUSS = (0.21, 0.01, 0.43)  # HIGHRES_IMU magnetometer: a mid-latitude field, rotated to body
# every streamed message (name -> builder method); AUTOPILOT_VERSION is sent on request only
STREAMED = ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT",
            "HOME_POSITION", "BATTERY_STATUS", "ALTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY",
            "HIGHRES_IMU", "ESTIMATOR_STATUS", "GPS_GLOBAL_ORIGIN")


class Telemetry:
    """Message builders over a ``Simulation``; ``mav`` is the encoder (sysid/compid of the vehicle)."""

    def __init__(self, sim, cfg, mav):
        self.sim = sim
        self.cfg = cfg
        self.mav = mav
        self.px4_version = cfg.px4_version_tuple
        self.truth_log = None  # sim_bridge.truthlog.TruthLog: a truth row at every ODOMETRY instant

    def builder(self, name: str):
        """The builder of a message by its MAVLink name ("ODOMETRY")."""
        return getattr(self, name.lower())

    def _ms(self) -> int:
        return int(round(self.sim.t_s * 1000.0)) & 0xFFFFFFFF

    def _us(self) -> int:
        return int(round(self.sim.t_s * 1e6))

    def heartbeat(self):
        A = self.sim.autopilot
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if A.mode == Mode.POSCTL:
            base |= (mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                     | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
        else:
            base |= (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                     | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
        if A.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = (mavlink.MAV_STATE_FLIGHT_TERMINATION if A.terminated
                  else mavlink.MAV_STATE_ACTIVE if A.armed else mavlink.MAV_STATE_STANDBY)
        return self.mav.heartbeat_encode(int(A.p("MAV_TYPE")), mavlink.MAV_AUTOPILOT_PX4, base,
                                         int(A.mode), status, 3)

    def sys_status(self):
        b = self.sim.vehicle.battery  # the truth's pack (sim_bridge/battery.py)
        return self.mav.sys_status_encode(SENSORS, SENSORS, SENSORS, 100, int(b.voltage_v * 1000),
                                          int(b.current_a * 100), int(b.charge_fraction * 100), 0, 0, 0, 0, 0, 0)

    def battery_status(self):
        b = self.sim.vehicle.battery
        n = self.cfg.battery.cells
        cells = [int(b.cell_v * 1000)] * n + [65535] * (10 - n)
        return self.mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                              32767, cells[:10], int(b.current_a * 100),
                                              int(b.consumed_mah), -1, int(b.charge_fraction * 100))

    def extended_sys_state(self):
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, self.sim.autopilot.landed_state())

    def attitude(self):
        o = self.sim.obs()
        e, w = o["euler_ned_rad"], o["body_rate_frd_rad_s"]
        return self.mav.attitude_encode(self._ms(), e[0], e[1], e[2], w[0], w[1], w[2])

    def attitude_quaternion(self):
        o = self.sim.obs()
        q, w = o["quat_ned"], o["body_rate_frd_rad_s"]
        return self.mav.attitude_quaternion_encode(self._ms(), q[0], q[1], q[2], q[3], w[0], w[1], w[2])

    def local_position_ned(self):
        o = self.sim.obs()
        p, v = o["position_ned_m"], o["velocity_ned_m_s"]
        return self.mav.local_position_ned_encode(self._ms(), p[0], p[1], p[2], v[0], v[1], v[2])

    def odometry(self):
        """As PX4 v1.14+ (streams/ODOMETRY.hpp): frame and child frame LOCAL_NED (velocity in NED),
        q body->NED, body rates FRD; covariances NaN except the diagonal of the pose (x, y, z, roll,
        pitch, yaw) and the linear-velocity part of the velocity one; the EKF's reset_counter; quality 0."""
        o = self.sim.obs()
        p, q, w, v = o["position_ned_m"], o["quat_ned"], o["body_rate_frd_rad_s"], o["velocity_ned_m_s"]
        var = self.sim.estimator.variances(self.sim.t_s)
        pc = [math.nan] * 21
        vc = [math.nan] * 21
        for i, value in zip((0, 6, 11, 15, 18, 20), var["position"] + var["orientation"]):
            pc[i] = value
        for i, value in zip((0, 6, 11), var["velocity"]):
            vc[i] = value
        if self.truth_log is not None:
            self.truth_log.record(self.sim, self._us())
        return self.mav.odometry_encode(self._us(), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED,
                                        p[0], p[1], p[2], list(q), v[0], v[1], v[2], w[0], w[1], w[2], pc, vc,
                                        self.sim.estimator.reset_counter, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0)

    def estimator_status(self):
        t = self.sim.t_s
        n = self.cfg.physics.noise
        good = self.sim.estimator.flags_valid(t)
        ratio = 0.1 if good else 2.0  # innovation test ratios (> 1 = rejected)
        return self.mav.estimator_status_encode(self._us(), self.sim.estimator.flags(t), ratio, ratio, ratio, 0.1, 0.0,
                                                0.0, max(n.position_std_m, 0.01) if good else 10.0,
                                                max(n.position_std_m, 0.01) if good else 10.0)

    def highres_imu(self):
        """Specific force (rotor thrust along -z FRD in the air, the ground's reaction on it), gyro,
        magnetometer (a fixed earth field rotated into the body), baro from the altitude."""
        o, _lat, _lon, alt = self._global()
        e, w = o["euler_ned_rad"], o["body_rate_frd_rad_s"]
        prm = self.sim.vehicle.params
        if self.sim.vehicle.on_ground:
            f = frames.world_ned_to_body_frd(e, (0.0, 0.0, -prm.gravity_m_s2))
        else:
            f = (0.0, 0.0, -self.sim.vehicle.thrust_n() / prm.mass_kg)
        mag = frames.world_ned_to_body_frd(e, EARTH_FIELD_NED_GAUSS)
        p_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return self.mav.highres_imu_encode(self._us(), f[0], f[1], f[2], w[0], w[1], w[2], mag[0], mag[1], mag[2],
                                           p_hpa, 0.0, alt, 25.0, 0x1FFF, 0)

    def _ekf_origin(self):
        h = self.cfg.home  # where the truth starts; the EKF's local origin may lie elsewhere
        return self.sim.estimator.origin_geodetic(h.lat_deg, h.lon_deg, h.alt_amsl_m)

    def _global(self):
        """Global position as PX4 derives it: the EKF origin plus the local (estimated) position."""
        o = self.sim.obs()
        lat0, lon0, alt0 = self._ekf_origin()
        lat, lon = frames.geodetic_from_ned(lat0, lon0, o["position_ned_m"])
        alt = alt0 - o["position_ned_m"][2]
        return o, lat, lon, alt

    def global_position_int(self):
        o, lat, lon, alt = self._global()
        v = o["velocity_ned_m_s"]
        hdg = int(round(math.degrees(o["euler_ned_rad"][2]) * 100)) % 36000
        return self.mav.global_position_int_encode(self._ms(), int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                   int(round(alt * 1000)), int(round(self._above_home_m(o) * 1000)),
                                                   int(round(v[0] * 100)), int(round(v[1] * 100)),
                                                   int(round(v[2] * 100)), hdg)

    def gps_raw_int(self):
        o, lat, lon, alt = self._global()
        v = o["velocity_ned_m_s"]
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) * 100)) % 36000
        return self.mav.gps_raw_int_encode(self._us(), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
                                           int(round(lon * 1e7)), int(round(alt * 1000)), 80, 120,
                                           int(round(math.hypot(v[0], v[1]) * 100)), cog, 12)

    def _home_local_ned_m(self) -> np.ndarray:
        return frames.world_paper_to_ned(self.sim.autopilot.home_paper_m) + self.sim.estimator.offset_ned_m

    def _above_home_m(self, o) -> float:
        return float(self._home_local_ned_m()[2] - o["position_ned_m"][2])

    def home_position(self):
        """Home = where the vehicle last armed (boot: its start), in the EKF's local frame and global."""
        local = self._home_local_ned_m()
        lat0, lon0, alt0 = self._ekf_origin()
        lat, lon = frames.geodetic_from_ned(lat0, lon0, local)
        return self.mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                             int(round((alt0 - local[2]) * 1000)), float(local[0]), float(local[1]),
                                             float(local[2]), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._us())

    def gps_global_origin(self):
        lat0, lon0, alt0 = self._ekf_origin()
        return self.mav.gps_global_origin_encode(int(round(lat0 * 1e7)), int(round(lon0 * 1e7)),
                                                 int(round(alt0 * 1000)), self._us())

    def altitude(self):
        o, _lat, _lon, alt = self._global()
        rel = self._above_home_m(o)
        return self.mav.altitude_encode(self._us(), alt, alt, rel, rel, alt - rel, rel)

    def autopilot_version(self):
        return self.mav.autopilot_version_encode(CAPABILITIES, px4.encode_flight_sw_version(self.px4_version), 0, 0, 0,
                                                 [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x51B000000001)
