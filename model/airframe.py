"""Parameters of the paper's rigid-body model (eq. 1/2) and their packed form for kernels.

The compiled kernels take parameters as a flat float64 array; the index constants below
name its slots, so nothing else needs to know the order.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# Slots of the packed parameter array used by the compiled kernels.
P_M, P_G, P_IX, P_IY, P_IZ, P_IR = 0, 1, 2, 3, 4, 5
P_XI_X, P_XI_Y, P_XI_Z, P_XI_PHI, P_XI_THETA, P_XI_PSI = 6, 7, 8, 9, 10, 11
P_L, P_KF, P_KM = 12, 13, 14
N_PARAMS = 15


@dataclass(frozen=True)
class PaperParams:
    """Rigid-body parameters of the paper's model, eq. (1)/(2), SI units.

    Each airframe module documents the unit and source of every value.
    """

    name: str
    mass_kg: float
    gravity_m_s2: float
    ixx_kg_m2: float
    iyy_kg_m2: float
    izz_kg_m2: float
    rotor_inertia_kg_m2: float  # I_r of eq. (1)
    xi_x_n_s_m: float  # translational damping xi_x (N s/m)
    xi_y_n_s_m: float
    xi_z_n_s_m: float
    xi_phi_n_m_s: float  # rotational damping xi_phi (N m s/rad)
    xi_theta_n_m_s: float
    xi_psi_n_m_s: float
    arm_length_m: float
    k_f: float  # thrust coefficient of eq. (4), N/(rad/s)^2
    k_m: float  # drag-torque coefficient of eq. (4), N m/(rad/s)^2

    def to_array(self) -> np.ndarray:
        """The packed form the kernels use (see the P_* slots)."""
        p = np.zeros(N_PARAMS)
        p[P_M] = self.mass_kg
        p[P_G] = self.gravity_m_s2
        p[P_IX], p[P_IY], p[P_IZ] = self.ixx_kg_m2, self.iyy_kg_m2, self.izz_kg_m2
        p[P_IR] = self.rotor_inertia_kg_m2
        p[P_XI_X], p[P_XI_Y], p[P_XI_Z] = self.xi_x_n_s_m, self.xi_y_n_s_m, self.xi_z_n_s_m
        p[P_XI_PHI] = self.xi_phi_n_m_s
        p[P_XI_THETA] = self.xi_theta_n_m_s
        p[P_XI_PSI] = self.xi_psi_n_m_s
        p[P_L], p[P_KF], p[P_KM] = self.arm_length_m, self.k_f, self.k_m
        return p

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2
