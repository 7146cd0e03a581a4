"""The paper's 12-state quadrotor model, eq. (1) and its state-space form eq. (2).

State (the paper's x1..x12, world z-up, ZYX Euler angles):
``[z, zdot, phi, phidot, theta, thetadot, psi, psidot, x, xdot, y, ydot]`` — named by the
``S_*`` slots below. Inputs: ``[Fz, tau_phi, tau_theta, tau_psi, Fx, Fy]`` (``U_*`` slots),
where Fx, Fy are the virtual inputs of eq. (22). Disturbances are accelerations per axis
``[d_z, d_phi, d_theta, d_psi, d_x, d_y]`` (``D_*`` slots), added as in eq. (1).

Two readings (docs/paper-reading.md):

* ``PHYSICAL`` — eq. (1): x and y accelerate through the actual attitude,
  ``xddot = (cos phi sin theta cos psi + sin phi sin psi) Fz/m - xi_x xdot/m + d_x``.
* ``PAPER`` — eq. (2) literally: ``xddot = Fz Fx/m - xi_x xdot/m + d_x`` with the controller's
  virtual inputs, so translation does not depend on the attitude. This reproduces the
  published tables.

The gyroscopic term follows eq. (1) (psi_dot in the theta row); it vanishes for I_r = 0.
"""

from __future__ import annotations

import enum
import math

import numba
import numpy as np

from quadsil.model.airframe import (
    P_G,
    P_IR,
    P_IX,
    P_IY,
    P_IZ,
    P_KF,
    P_KM,
    P_L,
    P_M,
    P_XI_PHI,
    P_XI_PSI,
    P_XI_THETA,
    P_XI_X,
    P_XI_Y,
    P_XI_Z,
)
from quadsil.model.mixer import rotor_speeds_squared_of

S_Z, S_ZD, S_PHI, S_PHID, S_THETA, S_THETAD, S_PSI, S_PSID, S_X, S_XD, S_Y, S_YD = range(12)
N_STATE = 12
U_FZ, U_TPHI, U_TTHETA, U_TPSI, U_FX, U_FY = range(6)
N_INPUT = 6
D_Z, D_PHI, D_THETA, D_PSI, D_X, D_Y = range(6)
N_AXES = 6
#: Name of each disturbance / observer axis, in D_* order.
AXIS_NAMES = ("z", "phi", "theta", "psi", "x", "y")
#: Position and velocity slot of each axis, in D_* order.
AXIS_POS_SLOT = np.array([S_Z, S_PHI, S_THETA, S_PSI, S_X, S_Y])
AXIS_VEL_SLOT = np.array([S_ZD, S_PHID, S_THETAD, S_PSID, S_XD, S_YD])


class ModelReading(enum.IntEnum):
    """How x and y are driven (see the module docstring)."""

    PAPER = 0
    PHYSICAL = 1


@numba.njit(cache=True, error_model="numpy", inline="always")
def residual_rotor_speed_of(
    fz: float, tau_phi: float, tau_theta: float, tau_psi: float, kf: float, km: float,
    arm_m: float,
) -> float:
    """omega_bar of eq. (1) from scalars (see :func:`residual_rotor_speed`)."""
    w0, w1, w2, w3 = rotor_speeds_squared_of(fz, tau_phi, tau_theta, tau_psi, kf, km, arm_m)
    w0, w1 = math.sqrt(max(w0, 0.0)), math.sqrt(max(w1, 0.0))
    w2, w3 = math.sqrt(max(w2, 0.0)), math.sqrt(max(w3, 0.0))
    return w0 - w1 + w2 - w3


@numba.njit(cache=True, error_model="numpy")
def residual_rotor_speed(u: np.ndarray, p: np.ndarray) -> float:
    """omega_bar of eq. (1) from the rotor speeds that produce ``u`` (proper mixer inverse).

    The paper writes omega_bar = w4 + w3 - w2 - w1, which does not match the spin pattern of
    its own k_M row (errata); the spin pattern of mixer.SPIN is used. Rotor speeds are
    clamped at zero where the demand is not reachable.
    """
    return residual_rotor_speed_of(u[U_FZ], u[U_TPHI], u[U_TTHETA], u[U_TPSI], p[P_KF],
                                   p[P_KM], p[P_L])


@numba.njit(cache=True, error_model="numpy", inline="always")
def rotational_accelerations_of(
    phid: float, thetad: float, psid: float, tau_phi: float, tau_theta: float, tau_psi: float,
    ix: float, iy: float, iz: float, ir: float, xi_phi: float, xi_theta: float, xi_psi: float,
    wbar: float,
) -> tuple[float, float, float]:
    """f + g u of the phi, theta, psi rows from scalars (see translational_accel_model)."""
    a_phi = (thetad * psid * (iy - iz) / ix - ir / ix * thetad * wbar - xi_phi / ix * phid
             + tau_phi / ix)
    a_theta = (phid * psid * (iz - ix) / iy - ir / iy * psid * wbar - xi_theta / iy * thetad
               + tau_theta / iy)
    a_psi = phid * thetad * (ix - iy) / iz - xi_psi / iz * psid + tau_psi / iz
    return a_phi, a_theta, a_psi


@numba.njit(cache=True, error_model="numpy", inline="always")
def translational_accelerations_of(
    cphi: float, sphi: float, cth: float, sth: float, cpsi: float, spsi: float, zd: float,
    xd: float, yd: float, fz: float, fx: float, fy: float, m: float, g: float, xi_x: float,
    xi_y: float, xi_z: float, reading: int,
) -> tuple[float, float, float]:
    """f + g u of the z, x, y rows from scalars (see translational_accel_model)."""
    a_z = cphi * cth * fz / m - g - xi_z * zd / m
    if reading == 0:  # ModelReading.PAPER: eq. (2)
        a_x = fz * fx / m - xi_x * xd / m
        a_y = fz * fy / m - xi_y * yd / m
    else:  # ModelReading.PHYSICAL: eq. (1)
        a_x = (cphi * sth * cpsi + sphi * spsi) * fz / m - xi_x * xd / m
        a_y = (cphi * sth * spsi - sphi * cpsi) * fz / m - xi_y * yd / m
    return a_z, a_x, a_y


@numba.njit(cache=True, error_model="numpy")
def translational_accel_model(
    x: np.ndarray, u: np.ndarray, p: np.ndarray, reading: int, out: np.ndarray
) -> None:
    """Model accelerations of all six axes without disturbance, in D_* order.

    This is ``f(x) + g(x) u`` of eqs. (6)-(9) and (21) — what the plant does when d = 0, and
    what the disturbance observer subtracts (eq. 24).
    """
    phi, theta, psi = x[S_PHI], x[S_THETA], x[S_PSI]
    ir = p[P_IR]
    wbar = residual_rotor_speed(u, p) if ir != 0.0 else 0.0
    out[D_PHI], out[D_THETA], out[D_PSI] = rotational_accelerations_of(
        x[S_PHID], x[S_THETAD], x[S_PSID], u[U_TPHI], u[U_TTHETA], u[U_TPSI], p[P_IX], p[P_IY],
        p[P_IZ], ir, p[P_XI_PHI], p[P_XI_THETA], p[P_XI_PSI], wbar,
    )
    out[D_Z], out[D_X], out[D_Y] = translational_accelerations_of(
        math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi),
        math.sin(psi), x[S_ZD], x[S_XD], x[S_YD], u[U_FZ], u[U_FX], u[U_FY], p[P_M], p[P_G],
        p[P_XI_X], p[P_XI_Y], p[P_XI_Z], reading,
    )


@numba.njit(cache=True)
def paper_derivatives(
    x: np.ndarray,
    u: np.ndarray,
    d: np.ndarray,
    p: np.ndarray,
    reading: int,
    acc_scratch: np.ndarray,
    xdot: np.ndarray,
) -> None:
    """xdot = f(x, u) + d of eq. (1)/(2) (reading chooses which), written into ``xdot``."""
    translational_accel_model(x, u, p, reading, acc_scratch)
    xdot[S_Z] = x[S_ZD]
    xdot[S_PHI] = x[S_PHID]
    xdot[S_THETA] = x[S_THETAD]
    xdot[S_PSI] = x[S_PSID]
    xdot[S_X] = x[S_XD]
    xdot[S_Y] = x[S_YD]
    xdot[S_ZD] = acc_scratch[D_Z] + d[D_Z]
    xdot[S_PHID] = acc_scratch[D_PHI] + d[D_PHI]
    xdot[S_THETAD] = acc_scratch[D_THETA] + d[D_THETA]
    xdot[S_PSID] = acc_scratch[D_PSI] + d[D_PSI]
    xdot[S_XD] = acc_scratch[D_X] + d[D_X]
    xdot[S_YD] = acc_scratch[D_Y] + d[D_Y]
