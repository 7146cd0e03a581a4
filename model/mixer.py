"""The X-configuration mixer of eq. (4), written z-up, and its proper inverse.

The paper prints eq. (4) with NED thrust (-k_F) while its model is z-up, and its eq. (5) is
not the inverse of (4) (docs/paper-reading.md). Here, in the model's z-up frame, with the paper's
rotor numbering (read off the signs of eq. 4: rotor 1 rear-right, 2 front-right,
3 front-left, 4 rear-left; rotors 1 and 3 spin one way, 2 and 4 the other) and a = l/sqrt 2:

    Fz       =  k_F (W1 + W2 + W3 + W4)
    tau_phi  = a k_F (-W1 - W2 + W3 + W4)
    tau_theta= a k_F ( W1 - W2 - W3 + W4)
    tau_psi  =  k_M ( W1 - W2 + W3 - W4)          with W_i = Omega_i^2.

The four sign rows are orthogonal, so the inverse is exact: W = S^T diag(...)^-1 u / 4.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadsil.model.airframe import P_KF, P_KM, P_L

#: Sign pattern of eq. (4) (rows Fz, tau_phi, tau_theta, tau_psi; columns rotors 1..4).
SIGNS = np.array(
    [[1.0, 1.0, 1.0, 1.0], [-1.0, -1.0, 1.0, 1.0], [1.0, -1.0, -1.0, 1.0], [1.0, -1.0, 1.0, -1.0]]
)
#: Spin direction of each rotor in the k_M row (+1 / -1); omega_bar = sum(SPIN * Omega).
SPIN = SIGNS[3]


def mixer_matrix(p: np.ndarray) -> np.ndarray:
    """The 4x4 matrix of eq. (4), z-up: [Fz, tau_phi, tau_theta, tau_psi] = M @ Omega^2."""
    a = p[P_L] / math.sqrt(2.0)
    scale = np.array([p[P_KF], a * p[P_KF], a * p[P_KF], p[P_KM]])
    return scale[:, None] * SIGNS


@numba.njit(cache=True, error_model="numpy", inline="always")
def rotor_speeds_squared_of(
    fz: float, tau_phi: float, tau_theta: float, tau_psi: float, kf: float, km: float,
    arm_m: float,
) -> tuple[float, float, float, float]:
    """Omega_i^2 (rad/s)^2 of rotors 1..4 from scalars (see :func:`rotor_speeds_squared`)."""
    a = arm_m / math.sqrt(2.0)
    f = fz / (4.0 * kf)
    r = tau_phi / (4.0 * a * kf)
    q = tau_theta / (4.0 * a * kf)
    y = tau_psi / (4.0 * km)
    return f - r + q + y, f - r - q - y, f + r - q + y, f + r + q - y


@numba.njit(cache=True, error_model="numpy")
def rotor_speeds_squared(
    fz: float, tau_phi: float, tau_theta: float, tau_psi: float, p: np.ndarray, out: np.ndarray
) -> None:
    """Omega_i^2 (rad/s)^2 of rotors 1..4 that produce the given thrust and torques."""
    out[0], out[1], out[2], out[3] = rotor_speeds_squared_of(
        fz, tau_phi, tau_theta, tau_psi, p[P_KF], p[P_KM], p[P_L]
    )


def rotor_speeds(u4: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rotor speeds Omega_i (rad/s) for [Fz, tau_phi, tau_theta, tau_psi].

    Raises ValueError when the demand needs a negative Omega^2 (not reachable).
    """
    w2 = np.empty(4)
    rotor_speeds_squared(float(u4[0]), float(u4[1]), float(u4[2]), float(u4[3]), p, w2)
    if np.any(w2 < 0.0):
        raise ValueError(f"demand {u4} needs negative rotor speed squared {w2}")
    return np.sqrt(w2)
