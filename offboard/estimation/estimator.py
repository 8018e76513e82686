"""The disturbance estimator: an EKF on the model's state augmented with what the model lacks.

    est = DisturbanceEstimator(params, EstimationConfig(), sample_time_s=0.1)
    est.record_input(t_s, u)          # every input applied (sent), with its time
    est.update(x_meas, t_meas_s)      # every telemetry sample, with its time stamp
    est.predict(t_s)                  # the state at t_s (mean) under the inputs in flight
    est.estimates                     # named fields with units (Estimates)

Augmented state z = [x (12), f_ext (3, world N), t_ext (3, body N m), s (1), c (1, N s/m: a
linear drag force -c v in the world frame)] (``ekf``). The
disturbances are random walks; the filter's noise values come from the rules of
``estimation.config`` applied to this airframe. Two ways to treat the rotation:
``rotation="model"`` (the ``actuator`` interface: the rotors' torques are the model's, so t_ext is
estimated through the rate rows) and ``rotation="telemetry"`` (``attitude_rate``: the vehicle's own
rate loop turns the commanded body rates into torques, which the model's torque path does not
describe; the rotational states follow telemetry (angular-acceleration noise at the full rotor
authority), t_ext is frozen at 0, and f_ext and s are estimated through the translational rows
with the commanded collective thrust, which is what the vehicle applies).
Everything is preallocated: ``update`` and ``predict`` allocate no arrays.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from offboard.estimation import ekf
from offboard.estimation.config import EstimationConfig
from offboard.model import frames
from offboard.model.params import NU, NX, P_DRAG, P_FORCE, P_TORQUE, P_TSCALE, VehicleParams

RING_CAPACITY = 64
GROUP_NAMES = {1: "force", 2: "torque", 4: "thrust_scale", 8: "drag"}


def group_names(mask: int) -> list[str]:
    return [name for bit, name in GROUP_NAMES.items() if mask & bit]


@dataclass(frozen=True)
class Estimates:
    """The estimates at one instant, with their 1-sigma uncertainty. Paper frames: world x north,
    y west, z up; body forward-left-up (``frames`` converts; ``as_dict`` adds NED / FRD)."""
    force_world_n: tuple[float, float, float]
    torque_body_nm: tuple[float, float, float]
    thrust_scale: float
    drag_n_s_m: float             # linear drag coefficient: force -c v (world frame)
    force_std_n: tuple[float, float, float]
    torque_std_nm: tuple[float, float, float]
    thrust_scale_std: float
    drag_std_n_s_m: float
    hover_thrust_norm: float      # collective thrust (0-1) that hovers with these estimates
    actuation_delay_s: float      # in use (identified online unless configured fixed)
    t_s: float                    # time of the filtered state
    samples: int                  # telemetry samples fused
    rejected: int                 # samples outside the innovation gate
    refused: int                  # samples refused before the filter (non-finite, not newer)
    resets: int
    out_of_range: tuple[str, ...]  # groups clamped at their configured range by the last update

    def as_dict(self) -> dict:
        r = lambda v: [round(float(a), 6) for a in v]  # noqa: E731
        return {"force_world_paper_n": r(self.force_world_n),
                "force_ned_n": r(frames.world_paper_to_ned(self.force_world_n)),
                "torque_body_flu_nm": r(self.torque_body_nm),
                "torque_body_frd_nm": r(frames.body_paper_to_frd(self.torque_body_nm)),
                "thrust_scale": round(self.thrust_scale, 6), "drag_n_s_m": round(self.drag_n_s_m, 6),
                "force_std_n": r(self.force_std_n), "torque_std_nm": r(self.torque_std_nm),
                "thrust_scale_std": round(self.thrust_scale_std, 6),
                "drag_std_n_s_m": round(self.drag_std_n_s_m, 6),
                "hover_thrust_norm": round(self.hover_thrust_norm, 6),
                "actuation_delay_s": round(self.actuation_delay_s, 4),
                "samples": self.samples, "rejected": self.rejected, "refused": self.refused,
                "resets": self.resets, "out_of_range": list(self.out_of_range)}


def airframe_scales(params: VehicleParams) -> tuple[float, np.ndarray, np.ndarray]:
    """(weight m g in N, largest rotor moment per body axis M_max (3,) in N m, largest angular
    acceleration per axis M_max / I (3,) in rad/s^2) within 0 <= u <= u_max."""
    G = params.normalized_allocation()
    a, L, b = params.thrust_coeff_n, params.arm_length_m, params.drag_torque_coeff_nm
    scale = np.array([a * L, a * L, b])
    m_max = scale * params.u_max * np.abs(G[1:4]).sum(axis=1) / 2.0
    inertia = np.array([params.inertia_x_kg_m2, params.inertia_y_kg_m2, params.inertia_z_kg_m2])
    return params.mass_kg * params.gravity_m_s2, m_max, m_max / inertia


class DisturbanceEstimator:
    """EKF with preallocated workspace; the model parameters are frozen at construction."""

    def __init__(self, params: VehicleParams, config: EstimationConfig, sample_time_s: float,
                 rotation: str = "model"):
        if rotation not in ("model", "telemetry"):
            raise ValueError(f"rotation must be 'model' or 'telemetry', got {rotation!r}")
        self.params = params
        self.config = config
        self.rotation = rotation
        c = config
        weight, m_max, acc_max = airframe_scales(params)
        self.weight_n = weight
        self.torque_max_nm = m_max
        tel_rot = rotation == "telemetry"
        qc = np.zeros(ekf.NZ)
        qa = c.unmodelled_accel_m_s2 ** 2 * c.unmodelled_time_s
        kw = 1.0 if tel_rot else c.unmodelled_angular_fraction
        qc[3:6] = qa
        qc[9:12] = (kw * acc_max) ** 2 * c.unmodelled_time_s
        qc[ekf.IF:ekf.IT] = 2.0 * (c.force_change_fraction_of_weight * weight) ** 2 / c.force_change_time_s
        qc[ekf.IF + 2] *= c.force_vertical_fraction ** 2  # the split of a vertical error: s primarily
        qc[ekf.IT:ekf.IS] = 0.0 if tel_rot else (c.torque_change_fraction_of_max * m_max) ** 2 / c.torque_change_time_s
        qc[ekf.IS] = c.thrust_scale_change ** 2 / c.thrust_scale_change_time_s
        mass = params.mass_kg
        qc[ekf.IC] = (c.drag_change_per_kg_1_s * mass) ** 2 / c.drag_change_time_s
        prior = np.zeros(ekf.ND)
        prior[0:3] = (c.force_prior_fraction_of_weight * weight) ** 2
        prior[2] *= c.force_vertical_fraction ** 2
        prior[3:6] = 0.0 if tel_rot else (c.torque_prior_fraction_of_max * m_max) ** 2
        prior[6] = c.thrust_scale_prior_std ** 2
        prior[7] = (c.drag_prior_per_kg_1_s * mass) ** 2
        V = np.zeros((ekf.N_VEC, ekf.NZ))
        V[ekf.V_QC] = qc
        V[ekf.V_FLOOR, NX:] = prior * 1e-6          # (1e-3 of the prior std)^2: never certain
        V[ekf.V_CAP, :NX] = np.inf
        V[ekf.V_CAP, NX:] = prior                   # never less certain than before any data
        fr = c.force_range_fraction_of_weight * weight
        tr = 0.0 if tel_rot else 1.0
        V[ekf.V_LO, NX:] = [-fr, -fr, -fr, *(-tr * c.torque_range_fraction_of_max * m_max), c.thrust_scale_min,
                            0.0]  # drag is dissipative
        V[ekf.V_HI, NX:] = [fr, fr, fr, *(tr * c.torque_range_fraction_of_max * m_max), c.thrust_scale_max,
                            c.drag_max_per_kg_1_s * mass]
        V[ekf.V_PRIOR, :ekf.ND] = prior
        self._rdiag_default = self._rdiag_from(c.telemetry.position_m, c.telemetry.velocity_m_s,
                                               c.telemetry.attitude_rad, c.telemetry.rate_rad_s)
        V[ekf.V_R, :NX] = self._rdiag_default
        self.V = V
        self.SC = np.zeros(ekf.N_SC)
        self.SC[ekf.SC_DELAY] = c.actuation_delay_s
        self.SC[ekf.SC_HMAX] = min(float(sample_time_s), c.prediction_step_s)
        self.SC[ekf.SC_GATE] = c.innovation_gate_chi2
        self.SC[ekf.SC_RESET_AFTER] = c.reset_after_rejections
        self.SC[ekf.SC_ADAPT] = 1.0
        self.SC[ekf.SC_DECOUPLE] = 1.0 if c.decouple_rotation else 0.0
        self.SC[ekf.SC_NIS_TIME] = c.innovation_average_time_s
        self.SC[ekf.SC_ROT_MEAS] = 1.0 if c.solver_rotation == "telemetry" else 0.0
        # the identified delay drives the latency prediction of the rotor inputs the MPC sent; with
        # attitude_rate the vehicle's rate loop turns rate setpoints into torques (rate_lag leads them)
        identify = c.delay_identify and (not tel_rot or c.delay_identify_attitude_rate)
        if identify:
            nc = int(round(c.delay_max_s / c.delay_step_s)) + 1
            self.SC[ekf.SC_ID_N] = nc
            self.SC[ekf.SC_ID_MIN] = 0.0
            self.SC[ekf.SC_ID_STEP] = c.delay_step_s
            self.SC[ekf.SC_ID_TIME] = c.delay_average_time_s
            self.SC[ekf.SC_ID_HYST] = 0.1
            self.SC[ekf.SC_ID_ROT] = 0.0 if tel_rot else 1.0
        self._delay_start_index = int(round(c.actuation_delay_s / c.delay_step_s)) if identify else 0
        self.prm = params.as_array()
        self.z = np.zeros(ekf.NZ)
        self.P = np.zeros((ekf.NZ, ekf.NZ))
        self.ring_t = np.zeros(RING_CAPACITY)
        self.ring_u = np.zeros((RING_CAPACITY, NU))
        self.RI = np.zeros(3, dtype=np.int64)
        self.RI[ekf.RI_CAP] = RING_CAPACITY
        self.MW = np.zeros((ekf.N_MW, ekf.NZ, ekf.NZ))
        self.XW = np.zeros((ekf.N_XW, ekf.NZ))
        self.scratch = np.zeros((5, NX))
        self.jscratch = np.zeros((5, NX, NX + NU))
        self.stats = np.zeros(ekf.N_ESTATS)
        self._meas = np.zeros(NX)
        g0 = params.normalized_allocation()[0]
        self._thrust_full_n = params.thrust_coeff_n * params.u_max * float(g0.sum())
        self.refused = 0
        self.last_status = ekf.R_OK
        self.out_of_range_mask = 0
        self.update_s = 0.0           # wall time of the last update (perf_counter)
        self._pending_pdd = None
        self.reset()

    @staticmethod
    def _rdiag_from(pos, vel, att, rate) -> np.ndarray:
        return np.array([pos] * 3 + [vel] * 3 + [att] * 3 + [rate] * 3, dtype=float) ** 2

    # ---------------------------------------------------------------- lifecycle
    def set_thrust_scale_prior(self, s: float) -> float:
        """The thrust scale's prior mean (default 1: the model's rotors), e.g. from the vehicle's
        own hover thrust (PX4 MPC_THR_HOVER vs the model's); clamped to the configured range.
        Takes effect now if no sample was fused yet, and at every ``reset``. Returns the value."""
        if not math.isfinite(s) or s <= 0.0:
            raise ValueError(f"thrust scale prior must be > 0, got {s!r}")
        c = self.config
        s = min(max(float(s), c.thrust_scale_min), c.thrust_scale_max)
        self._thrust_scale_prior = s
        if not self.initialized:
            self.z[ekf.IS] = s
            self._sync_prm()
        return s

    def reset(self) -> None:
        """Forget everything: the next sample initializes x; disturbances neutral at their prior."""
        self.z[:] = 0.0
        self.z[ekf.IS] = getattr(self, "_thrust_scale_prior", 1.0)
        self.P[:] = 0.0
        self.SC[ekf.SC_INIT] = 0.0
        self.SC[ekf.SC_T] = -math.inf
        self.RI[ekf.RI_N] = 0
        self.RI[ekf.RI_HEAD] = 0
        self.stats[:] = 0.0
        self.refused = 0
        self.out_of_range_mask = 0
        self._pending_pdd = None
        self.XW[ekf.XW_DJ] = 0.0
        self.SC[ekf.SC_ID_AGE] = 0.0
        self.SC[ekf.SC_ID_W] = 0.0
        self.SC[ekf.SC_ID_W2] = 0.0
        self.SC[ekf.SC_ID_CUR] = self._delay_start_index
        self.SC[ekf.SC_DELAY] = self.config.actuation_delay_s
        self._sync_prm()

    def restart(self) -> None:
        """Time started over (a new time base): re-initialize x from the next sample and forget
        the inputs; keep the disturbance estimates and their covariance."""
        self.SC[ekf.SC_INIT] = 0.0
        self.SC[ekf.SC_T] = -math.inf
        self.RI[ekf.RI_N] = 0
        self.RI[ekf.RI_HEAD] = 0
        self._pending_pdd = self.P[NX:, NX:].copy()  # restored after the first sample (means kept in z)

    # ---------------------------------------------------------------- inputs and samples
    def record_input(self, t_s: float, u) -> None:
        """An input applied (sent) at t_s; acts from t_s + actuation_delay_s. Non-finite refused."""
        if not (isinstance(u, np.ndarray) and u.dtype == np.float64):
            u = np.asarray(u, dtype=float)
        if u.shape != (NU,) or not (math.isfinite(t_s) and math.isfinite(u[0] + u[1] + u[2] + u[3])):
            raise ValueError(f"applied input must be 4 finite values at a finite time, got {u!r} at {t_s!r}")
        ekf.ring_push(self.ring_t, self.ring_u, self.RI, float(t_s), u)

    def replace_last_input(self, u) -> None:
        """What was really sent for the last recorded input (e.g. the guard's hover command)."""
        if self.RI[ekf.RI_N] == 0:
            return
        u = np.asarray(u, dtype=float)
        if u.shape != (NU,) or not math.isfinite(u[0] + u[1] + u[2] + u[3]):
            raise ValueError(f"applied input must be 4 finite values, got {u!r}")
        self.ring_u[(self.RI[ekf.RI_HEAD] - 1) % RING_CAPACITY] = u

    def discard_last_input(self) -> None:
        """The last recorded input was never sent (the previous one keeps acting)."""
        if self.RI[ekf.RI_N] > 0:
            self.RI[ekf.RI_HEAD] = (self.RI[ekf.RI_HEAD] - 1) % RING_CAPACITY
            self.RI[ekf.RI_N] -= 1

    def set_prediction_step(self, h_s: float) -> None:
        """RK4 substep of the filter's predictions (config prediction_step_s, at most T). An
        in-process plant that is the model's own RK4 at T is predicted exactly with h = T."""
        if not (math.isfinite(h_s) and h_s > 0.0):
            raise ValueError(f"prediction step must be > 0, got {h_s!r}")
        self.SC[ekf.SC_HMAX] = float(h_s)

    @property
    def airborne(self) -> bool:
        return self.SC[ekf.SC_ADAPT] != 0.0

    @airborne.setter
    def airborne(self, value: bool) -> None:
        """False (on the ground: contact forces are no disturbance to learn) freezes the
        disturbances and takes x from every sample (the contact holds the vehicle where the model
        would climb or tilt under the rotors); back to True, the next sample restarts x (the frozen phase's state followed
        a model that ground contact contradicts), keeping the disturbances and their covariance."""
        if value and self.SC[ekf.SC_ADAPT] == 0.0 and self.initialized:
            self.SC[ekf.SC_RESTART_X] = 1.0
        self.SC[ekf.SC_ADAPT] = 1.0 if value else 0.0

    def set_telemetry_variance(self, rdiag) -> None:
        """R (12,) for the next samples, e.g. from the ODOMETRY covariance; None = configured."""
        if rdiag is None:
            self.V[ekf.V_R, :NX] = self._rdiag_default
        else:
            self.V[ekf.V_R, :NX] = rdiag

    def update(self, x_meas, t_s: float) -> int:
        """Fuse one telemetry sample (paper-frame state at time t_s). Returns the ekf status
        (R_OK, R_REJECTED, R_RESET, R_NONFINITE, R_BAD_INPUT); refused samples change nothing."""
        t0 = time.perf_counter()
        x = x_meas if isinstance(x_meas, np.ndarray) and x_meas.dtype == np.float64 else np.asarray(x_meas, float)
        if x.shape != (NX,):
            self.refused += 1
            return ekf.R_BAD_INPUT
        first = self.SC[ekf.SC_INIT] == 0.0
        status, mask = ekf.ekf_update(self.z, self.P, x, float(t_s), self.ring_t, self.ring_u, self.RI,
                                      self.prm, self.V, self.SC, self.MW, self.XW, self.scratch,
                                      self.jscratch, self.stats)
        if status == ekf.R_BAD_INPUT:
            self.refused += 1
        elif first and getattr(self, "_pending_pdd", None) is not None:
            self.P[NX:, NX:] = self._pending_pdd  # restart(): the disturbance covariance survives
            self._pending_pdd = None
        self.last_status = status
        self.out_of_range_mask = mask
        self._sync_prm()
        self.update_s = time.perf_counter() - t0
        return status

    def tick(self, x_meas: np.ndarray, t_meas_s: float, update: bool, t_now_s: float, lead: bool,
             out_prm: np.ndarray, write: bool) -> float:
        """The MPC's per-tick work in one compiled call: fuse the sample (``update``), predict
        the solver's state to t_now + the actuation delay (``lead``; else the sample itself) into
        ``x_solver``, write the estimates into ``out_prm`` (``write``). Returns the predicted time."""
        t0 = time.perf_counter()
        first = self.SC[ekf.SC_INIT] == 0.0
        status, mask, t_pred = ekf.tick(self.z, self.P, x_meas, t_meas_s, update, t_now_s, lead, self.ring_t,
                                        self.ring_u, self.RI, self.prm, self.V, self.SC, self.MW, self.XW,
                                        self.scratch, self.jscratch, self.stats, out_prm, write)
        if update:
            if status == ekf.R_BAD_INPUT:
                self.refused += 1
            elif first and self._pending_pdd is not None:
                self.P[NX:, NX:] = self._pending_pdd
                self._pending_pdd = None
                if write:
                    self.write_prm(out_prm)
            self.last_status = status
            self.out_of_range_mask = mask
            self.update_s = time.perf_counter() - t0
        return t_pred

    @property
    def x_solver(self) -> np.ndarray:
        """The state the last ``tick`` predicted for the solver (a view into the workspace)."""
        return self.XW[ekf.XW_OUT, :NX]

    def predict(self, t_s: float) -> np.ndarray:
        """The state at t_s predicted from the filtered state under the inputs in flight (a view
        into the workspace, valid until the next call: copy to keep)."""
        ekf.predict_mean(self.z, float(t_s), self.ring_t, self.ring_u, self.RI, self.prm, self.SC,
                         self.XW, self.scratch)
        return self.XW[ekf.XW_OUT, :NX]

    # ---------------------------------------------------------------- outputs
    def _sync_prm(self) -> None:
        self.write_prm(self.prm)

    def write_prm(self, prm: np.ndarray) -> None:
        """The current estimates into the disturbance slots of a packed parameter array, in place."""
        prm[P_FORCE:P_FORCE + 3] = self.z[ekf.IF:ekf.IT]
        prm[P_TORQUE:P_TORQUE + 3] = self.z[ekf.IT:ekf.IS]
        prm[P_TSCALE] = self.z[ekf.IS]
        prm[P_DRAG] = self.z[ekf.IC]

    @property
    def delay_identified(self) -> bool:
        """The actuation delay is chosen online (else it is start_s, fixed)."""
        return bool(self.SC[ekf.SC_ID_N] > 0)

    @property
    def actuation_delay_s(self) -> float:
        """The actuation delay in use (identified online unless configured fixed)."""
        return float(self.SC[ekf.SC_DELAY])

    @property
    def t_s(self) -> float:
        return float(self.SC[ekf.SC_T])

    @property
    def initialized(self) -> bool:
        return self.SC[ekf.SC_INIT] != 0.0

    @property
    def force_world_n(self) -> np.ndarray:
        return self.z[ekf.IF:ekf.IT]

    @property
    def torque_body_nm(self) -> np.ndarray:
        return self.z[ekf.IT:ekf.IS]

    @property
    def thrust_scale(self) -> float:
        return float(self.z[ekf.IS])

    @property
    def drag_n_s_m(self) -> float:
        return float(self.z[ekf.IC])

    @property
    def x(self) -> np.ndarray:
        """The filtered state at ``t_s``."""
        return self.z[:NX]

    def hover_thrust_norm(self) -> float:
        """Collective thrust 0-1 that balances weight and the vertical force estimate, level."""
        need = self.weight_n - float(self.z[ekf.IF + 2])
        return need / (self.thrust_scale * self._thrust_full_n)

    @property
    def counts(self) -> dict:
        st = self.stats
        return {"samples": int(st[ekf.E_ACCEPTED]), "rejected": int(st[ekf.E_REJECTED]),
                "refused": int(self.refused), "resets": int(st[ekf.E_RESETS]),
                "clamped": int(st[ekf.E_CLAMPED]), "nonfinite": int(st[ekf.E_NONFINITE])}

    @property
    def estimates(self) -> Estimates:
        d = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        c = self.counts
        return Estimates(
            force_world_n=tuple(float(v) for v in self.z[ekf.IF:ekf.IT]),
            torque_body_nm=tuple(float(v) for v in self.z[ekf.IT:ekf.IS]),
            thrust_scale=self.thrust_scale, drag_n_s_m=self.drag_n_s_m,
            force_std_n=tuple(float(v) for v in d[ekf.IF:ekf.IT]),
            torque_std_nm=tuple(float(v) for v in d[ekf.IT:ekf.IS]),
            thrust_scale_std=float(d[ekf.IS]), drag_std_n_s_m=float(d[ekf.IC]),
            hover_thrust_norm=self.hover_thrust_norm(), actuation_delay_s=self.actuation_delay_s, t_s=self.t_s,
            samples=c["samples"], rejected=c["rejected"], refused=c["refused"], resets=c["resets"],
            out_of_range=tuple(group_names(self.out_of_range_mask)))


__all__ = ["DisturbanceEstimator", "Estimates", "airframe_scales", "group_names", "RING_CAPACITY"]
