"""Vehicle parameters of the paper's model, Eq. (1)-(3), loaded strictly from YAML.

``VehicleParams.as_array()`` packs them for the compiled kernels in the order of the ``P_*`` indices.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from offboard.config import ConfigError, Section, default_config_dir, load_yaml

# Index of each parameter in the packed array handed to numba kernels.
P_MASS, P_G, P_IX, P_IY, P_IZ, P_L, P_ALPHA, P_BETA = range(8)
N_PARAMS = 8
NX = 12  # state x = [x, y, z, vx, vy, vz, phi, theta, psi, p, q, r] (paper frame, z up)
NU = 4   # input u = [w1^2, w2^2, w3^2, w4^2] (scaled)


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float
    gravity_m_s2: float
    inertia_x_kg_m2: float
    inertia_y_kg_m2: float
    inertia_z_kg_m2: float
    arm_length_m: float
    thrust_coeff_n: float        # alpha, Eq. (2)-(3)
    drag_torque_coeff_nm: float  # beta, Eq. (2)
    u_min: float
    u_max: float

    @property
    def u_hover(self) -> float:
        """Per-rotor input that balances gravity: alpha * 4 u = m g (Eq. 3)."""
        return self.mass_kg * self.gravity_m_s2 / (4.0 * self.thrust_coeff_n)

    def as_array(self) -> np.ndarray:
        return np.array([self.mass_kg, self.gravity_m_s2, self.inertia_x_kg_m2, self.inertia_y_kg_m2,
                         self.inertia_z_kg_m2, self.arm_length_m, self.thrust_coeff_n,
                         self.drag_torque_coeff_nm], dtype=np.float64)

    def u_min_vec(self) -> np.ndarray:
        return np.full(NU, self.u_min)

    def u_max_vec(self) -> np.ndarray:
        return np.full(NU, self.u_max)

    @classmethod
    def from_section(cls, s: Section) -> "VehicleParams":
        p = cls(
            mass_kg=s.float("mass_kg", lo=0.0, lo_open=True),
            gravity_m_s2=s.float("gravity_m_s2", lo=0.0, lo_open=True),
            inertia_x_kg_m2=s.float("inertia_x_kg_m2", lo=0.0, lo_open=True),
            inertia_y_kg_m2=s.float("inertia_y_kg_m2", lo=0.0, lo_open=True),
            inertia_z_kg_m2=s.float("inertia_z_kg_m2", lo=0.0, lo_open=True),
            arm_length_m=s.float("arm_length_m", lo=0.0, lo_open=True),
            thrust_coeff_n=s.float("thrust_coeff_n", lo=0.0, lo_open=True),
            drag_torque_coeff_nm=s.float("drag_torque_coeff_nm", lo=0.0, lo_open=True),
            u_min=s.float("u_min", lo=0.0),
            u_max=s.float("u_max", lo=0.0, lo_open=True),
        )
        s.finish()
        if p.u_min >= p.u_max:
            raise s.error("u_min", f"must be below u_max ({p.u_min} >= {p.u_max})")
        if p.u_hover >= p.u_max:
            raise s.error("u_max", f"cannot lift the vehicle: hover needs u = {p.u_hover:.3f} per rotor")
        if p.u_hover <= p.u_min:
            raise s.error("u_min", f"must be below the hover input {p.u_hover:.3f}")
        return p

    @classmethod
    def load(cls, path: str | Path | None = None) -> "VehicleParams":
        path = Path(path) if path is not None else default_config_dir() / "vehicle.yaml"
        return cls.from_section(Section(load_yaml(path), str(path)))


__all__ = ["VehicleParams", "ConfigError", "NX", "NU", "N_PARAMS"]
