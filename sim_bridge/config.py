"""Strict loader for config/sim.yaml (``SimConfig``); every error names the file and the key."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from offboard.config import ConfigError, Section, default_config_dir, group, load_yaml, read_fields, setting
from offboard.link import px4 as px4_conv
from offboard.model.params import VehicleParams

# Streams the endpoint knows, by MAVLink name (rates in config are Hz).
STREAM_NAMES = ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "ATTITUDE_QUATERNION",
                "LOCAL_POSITION_NED", "ODOMETRY", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "HOME_POSITION",
                "BATTERY_STATUS", "ALTITUDE", "HIGHRES_IMU", "ESTIMATOR_STATUS", "GPS_GLOBAL_ORIGIN")

# PX4 parameters served by the autopilot: name -> (type, lo, hi). "f" float, "i" int32.
PX4_PARAM_SPECS = {
    "COM_OF_LOSS_T": ("f", 0.0, 60.0),
    "COM_OBL_RC_ACT": ("i", 0, 7),
    "MIS_TAKEOFF_ALT": ("f", 0.0, 1000.0),
    "COM_DISARM_LAND": ("f", -1.0, 20.0),
    "COM_DISARM_PRFLT": ("f", -1.0, 120.0),
    "MPC_LAND_SPEED": ("f", 0.1, 10.0),
    "MPC_TKO_SPEED": ("f", 0.1, 10.0),
    "MAV_FWDEXTSP": ("i", 0, 1),        # 0: SET_ATTITUDE_TARGET dropped (not even proof of life)
    "MAV_TYPE": ("i", 0, 255),          # HEARTBEAT.type; 0 (generic): rate/attitude setpoint thrust not applied
    "MPC_THR_HOVER": ("f", 0.1, 0.8),   # served; default = the truth's real hover thrust (0-1)
    "RTL_RETURN_ALT": ("f", 0.0, 150.0),  # m above home, climbed to before flying home in AUTO.RTL
    "GF_ACTION": ("i", 0, 5),           # served only (PX4's default 2, Hold; GF_MAX_HOR/VER_DIST 0: no fence)
}

# PX4 parameters of the rate loop and control allocation, served and used only with
# physics.model: rigid_body: name -> (type, lo, hi, PX4 default). Sources: PX4-Autopilot
# src/modules/mc_rate_control/mc_rate_control_params.yaml (MC_*), control_allocator (MC_AIRMODE),
# mixer_module/motor_params.c (THR_MDL_FAC), sensors (IMU_DGYRO_CUTOFF).
RIGID_PARAM_SPECS = {
    "MC_ROLLRATE_P": ("f", 0.0, 5.0, 0.15), "MC_ROLLRATE_I": ("f", 0.0, 5.0, 0.2),
    "MC_ROLLRATE_D": ("f", 0.0, 0.1, 0.003), "MC_ROLLRATE_FF": ("f", 0.0, 5.0, 0.0),
    "MC_ROLLRATE_K": ("f", 0.01, 5.0, 1.0), "MC_RR_INT_LIM": ("f", 0.0, 1.0, 0.3),
    "MC_PITCHRATE_P": ("f", 0.0, 5.0, 0.15), "MC_PITCHRATE_I": ("f", 0.0, 5.0, 0.2),
    "MC_PITCHRATE_D": ("f", 0.0, 0.1, 0.003), "MC_PITCHRATE_FF": ("f", 0.0, 5.0, 0.0),
    "MC_PITCHRATE_K": ("f", 0.01, 5.0, 1.0), "MC_PR_INT_LIM": ("f", 0.0, 1.0, 0.3),
    "MC_YAWRATE_P": ("f", 0.0, 5.0, 0.2), "MC_YAWRATE_I": ("f", 0.0, 5.0, 0.1),
    "MC_YAWRATE_D": ("f", 0.0, 0.1, 0.0), "MC_YAWRATE_FF": ("f", 0.0, 5.0, 0.0),
    "MC_YAWRATE_K": ("f", 0.01, 5.0, 1.0), "MC_YR_INT_LIM": ("f", 0.0, 1.0, 0.3),
    "MC_YAW_TQ_CUTOFF": ("f", 0.0, 100.0, 2.0),    # Hz, low-pass on the yaw torque; 0 = off
    "IMU_DGYRO_CUTOFF": ("f", 0.0, 1000.0, 30.0),  # Hz, low-pass on the D term's angular acceleration
    "MC_AIRMODE": ("i", 0, 2, 0),                  # 0 off, 1 roll/pitch, 2 roll/pitch/yaw
    "MC_BAT_SCALE_EN": ("i", 0, 1, 0),             # thrust and torques x V_charged / V_cell in [1, 1.3]
    "THR_MDL_FAC": ("f", 0.0, 1.0, 0.0),           # rel_thrust = f cmd^2 + (1 - f) cmd
}
MODELS = ("paper", "rigid_body")


def param_specs(model: str) -> dict:
    """The configurable PX4 parameters of a truth model: name -> (type, lo, hi[, default])."""
    return {**PX4_PARAM_SPECS, **RIGID_PARAM_SPECS} if model == "rigid_body" else dict(PX4_PARAM_SPECS)


_PORT = dict(lo=0, hi=65535)
_POS = dict(lo=0.0, lo_open=True)


@dataclass(frozen=True)
class LinkConfig:
    bind_host: str = setting("127.0.0.1")
    listen_port: int = setting(14580, **_PORT)
    target_host: str = setting("127.0.0.1")
    target_port: int = setting(14540, **_PORT)
    system_id: int = setting(1, lo=1, hi=255)
    component_id: int = setting(1, lo=1, hi=255)
    gcs_enabled: bool = setting(False, "gcs.enabled")
    gcs_listen_port: int = setting(18570, "gcs.listen_port", **_PORT)
    gcs_target_port: int = setting(14550, "gcs.target_port", **_PORT)


@dataclass(frozen=True)
class WindConfig:
    steady_ned_m_s: tuple = setting((0.0, 0.0, 0.0))
    gust_std_m_s: float = setting(0.0, lo=0.0)
    gust_time_constant_s: float = setting(2.0, **_POS)
    drag_coeff_n_s_m: float = setting(0.0, lo=0.0)
    quadratic_drag_n_s2_m2: float = setting(0.0, lo=0.0)   # rigid_body only: F = -c2 |v_rel| v_rel


@dataclass(frozen=True)
class RigidBodyConfig:
    """Truth of physics.model: rigid_body beyond the vehicle file (docs/sim-bridge.md "Rigid body")."""
    max_rotor_speed_rad_s: float = setting(1000.0, lo=1.0, hi=1.0e5)  # rotor speed at command 1, full unloaded pack
    idle_rotor_speed_rad_s: float = setting(0.0, lo=0.0)               # lowest speed while armed
    motor_time_constant_up_s: float = setting(0.0, lo=0.0, hi=1.0)     # first-order rotor speed response, spinning up; 0 = instant
    motor_time_constant_down_s: float = setting(0.0, lo=0.0, hi=1.0)   # ... spinning down
    thrust_curve_factor: float = setting(0.0, lo=0.0, hi=1.0)  # truth: rel_thrust = f cmd^2 + (1 - f) cmd (THR_MDL_FAC form)
    inertia_products_frd_kg_m2: tuple = setting((0.0, 0.0, 0.0))  # tensor entries (Ixy, Ixz, Iyz), body FRD

    @staticmethod
    def config_checks(v: dict, fields) -> None:
        if v["idle_rotor_speed_rad_s"] >= v["max_rotor_speed_rad_s"]:
            raise fields.error("idle_rotor_speed_rad_s",
                               f"must be below max_rotor_speed_rad_s ({v['max_rotor_speed_rad_s']})")


@dataclass(frozen=True)
class NoiseConfig:
    position_std_m: float = setting(0.0, lo=0.0)
    velocity_std_m_s: float = setting(0.0, lo=0.0)
    attitude_std_rad: float = setting(0.0, lo=0.0)
    rate_std_rad_s: float = setting(0.0, lo=0.0)


@dataclass(frozen=True)
class PhysicsConfig:
    rate_hz: float = setting(250.0, lo=250.0, hi=5000.0)
    seed: int = setting(1, lo=0)
    motor_time_constant_s: float = setting(0.0, lo=0.0, hi=1.0)
    thrust_scale: float = setting(1.0, lo=0.0, lo_open=True, hi=2.0)  # truth thrust (and rotor drag torque) per unit command / the model's
    actuation_delay_s: float = setting(0.0, lo=0.0, hi=1.0)  # setpoints act this long after arrival (rounded up to a physics step)
    model: str = setting("paper", choices=MODELS)  # paper (the controller's RK4) | rigid_body (sim_bridge/rigidbody.py)
    start_heading_deg: float = setting(0.0, lo=-180.0, hi=180.0)  # the truth's heading at start (NED yaw, clockwise from north)
    rigid_body: RigidBodyConfig = group(RigidBodyConfig)
    wind: WindConfig = group(WindConfig)
    noise: NoiseConfig = group(NoiseConfig)

    @staticmethod
    def config_checks(v: dict, fields) -> None:
        # the other cross-field rules live in SimConfig.validate (also after CLI overrides)
        if fields.given("rigid_body") and v["model"] != "rigid_body":
            raise fields.error("rigid_body", "is used only with physics.model: rigid_body")


@dataclass(frozen=True)
class HomeConfig:
    lat_deg: float = setting(47.397742, lo=-89.0, hi=89.0)
    lon_deg: float = setting(8.545594, lo=-180.0, hi=180.0)
    alt_amsl_m: float = setting(488.0, lo=-500.0, hi=9000.0)


@dataclass(frozen=True)
class BatteryConfig:
    cells: int = setting(4, lo=1, hi=14)
    capacity_mah: float = setting(5000.0, **_POS)
    cell_full_v: float = setting(4.2, **_POS)
    cell_empty_v: float = setting(3.5, **_POS)
    internal_resistance_ohm: float = setting(0.0, lo=0.0, hi=1.0)  # whole pack; terminal V = open-circuit V - I R
    idle_current_a: float = setting(0.5, lo=0.0)            # current = idle + per-newton * total rotor thrust
    current_per_thrust_a_n: float = setting(1.5, lo=0.0)
    initial_charge_fraction: float = setting(1.0, lo=0.0, hi=1.0)
    sag: bool = setting(False)                     # thrust per command follows (V / V_full)^2 (sim_bridge/battery.py)

    @staticmethod
    def config_checks(v: dict, fields) -> None:
        if v["cell_empty_v"] >= v["cell_full_v"]:
            raise fields.error("cell_empty_v",
                               f"must be below cell_full_v ({v['cell_empty_v']} >= {v['cell_full_v']})")


@dataclass(frozen=True)
class GainsConfig:
    position_p: float = setting(1.0, **_POS)
    velocity_p: float = setting(3.0, **_POS)
    velocity_i: float = setting(0.5, **_POS)
    attitude_p: float = setting(6.0, **_POS)
    rate_p: float = setting(20.0, **_POS)
    max_velocity_xy_m_s: float = setting(5.0, **_POS)
    max_velocity_z_m_s: float = setting(2.0, **_POS)
    max_tilt_deg: float = setting(35.0, **_POS)


@dataclass(frozen=True)
class LockstepConfig:
    enabled: bool = setting(False)
    step_s: float = setting(0.02, lo=0.0, lo_open=True, hi=10.0)
    idle_after_s: float = setting(1.0, lo=0.0)
    idle_heartbeat_s: float = setting(1.0, **_POS)


INVALID_REPORTS = ("both", "flags", "variances")


@dataclass(frozen=True)
class EstimatorConfig:
    """What the simulated EKF2 reports on top of the truth (docs/sim-bridge.md "Estimator")."""
    start_local_ned_m: tuple = setting((0.0, 0.0, 0.0))  # the vehicle's start in the EKF's local frame: the EKF
                                                         # origin lies at minus this from the start
    reset_at_s: float | None = setting(None, kind=float, lo=0.0)   # sim time of one EKF reset (tests) ...
    reset_position_ned_m: tuple = setting((0.0, 0.0, 0.0))         # ... its jump of the reported position
    reset_yaw_rad: float = setting(0.0, lo=-3.2, hi=3.2)           # ... and of the reported heading
    invalid_at_s: float | None = setting(None, kind=float, lo=0.0)  # sim time from which the estimate is reported bad ...
    invalid_s: float = setting(0.0, lo=0.0)                         # ... for this long ...
    invalid_report: str = setting("both", choices=INVALID_REPORTS)  # ... in: flags and variances | flags | variances
    variances_unknown: bool = setting(False)  # ODOMETRY's covariance all NaN (MAVLink: unknown), whatever the state


@dataclass(frozen=True)
class SigningConfig:
    key_file: str = setting("")              # MAVLink 2 signing key file; "" = signing off (docs/sim-bridge.md)
    require: bool = setting(True)            # with a key: drop unsigned frames except HEARTBEAT/RADIO_STATUS
    future_window_s: float = setting(60.0, lo=1.0, hi=3600.0)  # refuse signing time stamps further ahead than this


@dataclass(frozen=True)
class SimConfig:
    vehicle: VehicleParams
    link: LinkConfig = group(LinkConfig)
    physics: PhysicsConfig = group(PhysicsConfig)
    home: HomeConfig = group(HomeConfig)
    battery: BatteryConfig = group(BatteryConfig)
    px4_params: dict = field(default_factory=lambda: {
        "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "MIS_TAKEOFF_ALT": 2.5, "COM_DISARM_LAND": 2.0,
        "COM_DISARM_PRFLT": 10.0, "MPC_LAND_SPEED": 0.7, "MPC_TKO_SPEED": 1.5, "MAV_FWDEXTSP": 1,
        "MAV_TYPE": 2, "RTL_RETURN_ALT": 60.0, "GF_ACTION": 2})  # PX4's defaults; MPC_THR_HOVER: see autopilot.Params
    # reported in AUTOPILOT_VERSION; < 1.14 accepts SET_ACTUATOR_CONTROL_TARGET
    px4_version: str = setting("1.15.0", "autopilot.px4_version")
    estimator: EstimatorConfig = group(EstimatorConfig)
    gains: GainsConfig = group(GainsConfig, "autopilot.gains")
    streams_hz: dict = field(default_factory=dict)
    lockstep: LockstepConfig = group(LockstepConfig)
    signing: SigningConfig = group(SigningConfig)
    source: str = "(defaults)"

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics.rate_hz

    @property
    def substeps_per_lockstep(self) -> int:
        return int(round(self.lockstep.step_s * self.physics.rate_hz))

    def with_changes(self, **kw) -> "SimConfig":
        cfg = replace(self, **kw)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Cross-field checks (also after CLI overrides)."""
        n = self.lockstep.step_s * self.physics.rate_hz
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ConfigError(self.source, "lockstep.step_s",
                              f"must be a whole number of physics steps (rate {self.physics.rate_hz} Hz), "
                              f"got {self.lockstep.step_s} s")
        ph = self.physics
        if ph.model not in MODELS:
            raise ConfigError(self.source, "physics.model", f"must be one of {', '.join(MODELS)}, got {ph.model!r}")
        if ph.model == "paper":
            if ph.wind.quadratic_drag_n_s2_m2 > 0.0:
                raise ConfigError(self.source, "physics.wind.quadratic_drag_n_s2_m2",
                                  "is used only with physics.model: rigid_body")
            extra = sorted(set(self.px4_params) & set(RIGID_PARAM_SPECS))
            if extra:
                raise ConfigError(self.source, f"autopilot.params.{extra[0]}",
                                  "is used only with physics.model: rigid_body")
        elif ph.motor_time_constant_s > 0.0:
            raise ConfigError(self.source, "physics.motor_time_constant_s",
                              "the rigid_body truth lags rotor speed: use physics.rigid_body.motor_time_constant_up_s/_down_s")
        for port_key in ("listen_port", "target_port", "gcs_listen_port", "gcs_target_port"):
            p = getattr(self.link, port_key)
            if not 0 <= p <= 65535:
                raise ConfigError(self.source, f"link.{port_key}", f"must be a UDP port, got {p}")
        try:
            px4_conv.parse_version(self.px4_version)
        except ValueError as exc:
            raise ConfigError(self.source, "autopilot.px4_version", str(exc)) from None

    @property
    def px4_version_tuple(self) -> tuple[int, int, int]:
        return px4_conv.parse_version(self.px4_version)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "SimConfig":
        path = Path(path) if path is not None else default_config_dir() / "sim.yaml"
        root = Section(load_yaml(path), str(path))
        src = str(path)

        s = root.section("vehicle")
        pfile = s.str("params_file", "")
        vpath = Path(pfile) if pfile else default_config_dir() / "vehicle.yaml"
        if pfile and not vpath.is_absolute():
            vpath = path.parent / vpath
        vdata = load_yaml(vpath)
        ov = s.section("overrides")
        for key in list(ov.data):
            if key not in vdata:
                raise ov.error(key, f"unknown vehicle parameter (not in {vpath})")
            vdata[key] = ov.float(key)
        vehicle = VehicleParams.from_section(Section(vdata, f"{vpath} (with overrides from {src})"))

        values = read_fields(cls, root)  # every declared section: link, physics, home, battery, ...
        model = values["physics"].model
        ps = root.section("autopilot").section("params")
        px4 = dict(cls.__dataclass_fields__["px4_params"].default_factory())
        specs = param_specs(model)  # the rigid_body defaults are filled in by the autopilot
        for name in list(ps.data):
            if name in RIGID_PARAM_SPECS and model != "rigid_body":
                raise ps.error(name, "is used only with physics.model: rigid_body (PX4-like rate loop)")
            if name not in specs:
                raise ps.error(name, f"unknown autopilot parameter (known: {', '.join(specs)})")
            kind, lo, hi = specs[name][:3]
            px4[name] = ps.int(name, lo=lo, hi=hi) if kind == "i" else ps.float(name, lo=lo, hi=hi)

        s = root.section("streams")
        streams = {}
        for name in list(s.data):
            if name not in STREAM_NAMES:
                raise s.error(name, f"unknown stream (known: {', '.join(STREAM_NAMES)})")
            streams[name] = s.float(name, lo=0.0, hi=1000.0)

        signing = values["signing"]
        if signing.key_file and not Path(signing.key_file).is_absolute():
            values["signing"] = replace(signing, key_file=str(path.parent / signing.key_file))
        root.finish_tree()
        cfg = cls(vehicle=vehicle, px4_params=px4, streams_hz=streams, source=src, **values)
        cfg.validate()
        return cfg


# PX4's defaults on an "onboard" link (mavlink_main.cpp configure_streams_to_default, MAVLINK_MODE_ONBOARD);
# HEARTBEAT is always 1 Hz. GPS_RAW_INT is "unlimited" there (as fast as the GPS driver publishes): 5 Hz here.
DEFAULT_STREAMS_HZ = {"HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "EXTENDED_SYS_STATE": 5.0, "ATTITUDE": 100.0,
                      "ATTITUDE_QUATERNION": 50.0, "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0,
                      "GLOBAL_POSITION_INT": 50.0, "GPS_RAW_INT": 5.0, "HOME_POSITION": 0.5,
                      "BATTERY_STATUS": 0.5, "ALTITUDE": 10.0, "HIGHRES_IMU": 50.0, "ESTIMATOR_STATUS": 1.0,
                      "GPS_GLOBAL_ORIGIN": 1.0}
