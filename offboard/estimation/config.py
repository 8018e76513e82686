"""The ``estimation:`` section of config/controller.yaml (strict, units in the names).

Every noise value is given as the input of a stated rule, so that it scales with the airframe
(docs/estimation.md "How each noise value is chosen"):
  force random walk     q_f = 2 (k m g)^2 / tau        N^2/s     the intensity of a gust force of std
                                                               k m g and correlation time tau
  torque random walk    q_t = (k M_max)^2 / tau        N^2 m^2/s M_max = largest rotor moment per axis
  thrust-scale walk     q_s = change^2 / tau           1/s
  drag walk             q_c = (k m)^2 / tau            N^2 s/m^2 k in 1/s (drag per kg)
  unmodelled accel.     q_a = (sigma_a)^2 tau_a        m^2/s^3   white acceleration on the velocity rows
  unmodelled ang. acc.  q_w = (k alpha_max)^2 tau_a    rad^2/s^3 alpha_max = M_max / I per axis
Priors and ranges are fractions of the same scales.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from offboard.config import Section, group, load_dataclass, setting


@dataclass(frozen=True)
class TelemetryNoise:
    """1-sigma noise of the telemetry state (R when ODOMETRY carries no usable covariance)."""
    position_m: float = setting(0.02, lo=0.0, lo_open=True)
    velocity_m_s: float = setting(0.05, lo=0.0, lo_open=True)
    attitude_rad: float = setting(0.01, lo=0.0, lo_open=True)
    rate_rad_s: float = setting(0.05, lo=0.0, lo_open=True)


_POS = dict(lo=0.0, lo_open=True)


@dataclass(frozen=True)
class EstimationConfig:
    """The ``estimation:`` section; keys relative to it."""
    enabled: bool = setting(True)
    # setpoint sent -> acting at the rotors (beyond the state age); the start value when identified
    actuation_delay_s: float = setting(0.0, "actuation_delay.start_s", lo=0.0, hi=0.5)
    delay_identify: bool = setting(True, "actuation_delay.identify")   # choose the delay online among ...
    # ... with attitude_rate too (the vehicle's rate loop; its lag is rate_lag's): off = start_s, fixed
    delay_identify_attitude_rate: bool = setting(False, "actuation_delay.identify_with_attitude_rate")
    delay_max_s: float = setting(0.08, "actuation_delay.max_s", lo=0.0, hi=0.5)  # ... 0, step, 2 step, ...
    delay_step_s: float = setting(0.01, "actuation_delay.step_s", lo=0.001, hi=0.5)
    delay_average_time_s: float = setting(2.0, "actuation_delay.average_time_s", lo=0.0, lo_open=True, hi=60.0)
    compensate_latency: bool = setting(True)   # predict the solver's state over state age + actuation delay
    prediction_step_s: float = setting(0.02, lo=0.001, hi=1.0)  # the filter's RK4 substeps (<= this, <= T)
    telemetry: TelemetryNoise = group(TelemetryNoise, "telemetry_std")
    use_odometry_covariance: bool = setting(True)  # R from the ODOMETRY covariance diagonal when given
    unmodelled_accel_m_s2: float = setting(0.1, "unmodelled.accel_m_s2", lo=0.0)  # white accel. (1 sigma) ...
    unmodelled_time_s: float = setting(0.02, "unmodelled.time_s", lo=0.0, lo_open=True, hi=1.0)  # ... over this
    unmodelled_angular_fraction: float = setting(0.05, "unmodelled.angular_fraction", lo=0.0, hi=10.0)
    # force (world frame): gust-like, std k m g over a correlation time
    force_change_fraction_of_weight: float = setting(0.025, "force.gust_fraction_of_weight", lo=0.0, hi=10.0)
    force_change_time_s: float = setting(2.0, "force.gust_time_s", **_POS)
    force_prior_fraction_of_weight: float = setting(0.2, "force.prior_fraction_of_weight", **_POS)
    force_range_fraction_of_weight: float = setting(0.5, "force.range_fraction_of_weight", **_POS)
    force_vertical_fraction: float = setting(0.0, "force.vertical_fraction", lo=0.0, hi=1.0)  # z vs x, y; 0: s only
    # torque (body frame)
    torque_change_fraction_of_max: float = setting(0.02, "torque.change_fraction_of_max", lo=0.0, hi=10.0)
    torque_change_time_s: float = setting(5.0, "torque.change_time_s", **_POS)
    torque_prior_fraction_of_max: float = setting(0.05, "torque.prior_fraction_of_max", **_POS)
    torque_range_fraction_of_max: float = setting(0.3, "torque.range_fraction_of_max", **_POS)
    # thrust scale
    thrust_scale_change: float = setting(0.02, "thrust_scale.change", lo=0.0, hi=10.0)
    thrust_scale_change_time_s: float = setting(10.0, "thrust_scale.change_time_s", **_POS)
    thrust_scale_prior_std: float = setting(0.3, "thrust_scale.prior_std", **_POS)
    thrust_scale_min: float = setting(0.4, "thrust_scale.min", **_POS)
    thrust_scale_max: float = setting(2.0, "thrust_scale.max", **_POS)
    # linear rotor drag (force -c (vx, vy, 0), world frame); per kg of mass, 1/s
    drag_change_per_kg_1_s: float = setting(0.05, "drag.change_per_kg_1_s", lo=0.0, hi=10.0)
    drag_change_time_s: float = setting(10.0, "drag.change_time_s", **_POS)
    drag_prior_per_kg_1_s: float = setting(0.3, "drag.prior_per_kg_1_s", **_POS)
    drag_max_per_kg_1_s: float = setting(1.5, "drag.max_per_kg_1_s", **_POS)
    # innovation gate
    innovation_gate_chi2: float = setting(50.8, lo=1.0)   # chi-square, 12 degrees of freedom: false alarm ~1e-6
    innovation_average_time_s: float = setting(1.0, lo=0.0, lo_open=True, hi=60.0)  # gate scales with recent NIS
    reset_after_rejections: int = setting(10, lo=1, hi=10000)
    decouple_rotation: bool = setting(True)   # no covariance between (p, v, f, s) and (angles, rates, t)
    solver_rotation: str = setting("telemetry", choices=("telemetry", "filter"))  # the solver's angles, rates

    def with_(self, **kw) -> "EstimationConfig":
        return replace(self, **kw)

    @staticmethod
    def config_checks(v: dict, fields) -> None:
        smin, smax = v["thrust_scale_min"], v["thrust_scale_max"]
        if not smin < 1.0 < smax:
            raise fields.error("thrust_scale_min" if smin >= 1.0 else "thrust_scale_max",
                               f"the range [{smin}, {smax}] must contain 1 (the model)")
        if v["delay_identify"]:
            n = int(round(v["delay_max_s"] / v["delay_step_s"])) + 1
            if n > 20:
                raise fields.error("delay_step_s", f"at most 20 candidates (max_s / step_s + 1), got {n}")
            if v["actuation_delay_s"] > v["delay_max_s"] + 1e-12:
                raise fields.error("actuation_delay_s",
                                   f"must lie within the candidates (<= max_s = {v['delay_max_s']})")

    @classmethod
    def from_section(cls, s: Section) -> "EstimationConfig":
        return load_dataclass(cls, s)


__all__ = ["EstimationConfig", "TelemetryNoise"]
