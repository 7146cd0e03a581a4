"""The structure every controller shares: feedback linearisation around a per-axis law.

1. Outer loops z, x, y (eqs. 11-14, 21-23): each law gives a desired acceleration v; the
   disturbance estimate is subtracted once.
2. Thrust by feedback linearisation of the z row, eq. (11):
   Fz = m / (cos phi cos theta) (g + xi_z zdot / m + v_z), clipped to the thrust limits.
3. Virtual inputs, eq. (22): Fx = m / Fz (xi_x xdot / m + v_x), likewise Fy.
4. Desired roll/pitch by exact inversion (attitude_setpoint.py, eq. 3 corrected), tilt
   clipped (and, as an option, the horizontal thrust acceleration: options.py). With
   feed-forward, a critically damped second-order filter gives the desired angles
   consistent rates and accelerations; in the paper reading they are taken as 0.
5. Attitude loops phi, theta, psi with the same law, torques by feedback linearisation of
   eq. (11) (roll row with (Iy - Iz)/Ix as the errata corrects). I_r terms are left out of
   the cancellation (I_r = 0 in every airframe the paper gives).

In the paper reading no reference derivatives are fed forward (docs/paper-reading.md).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadsil.control.attitude_setpoint import roll_pitch_of
from quadsil.control.laws import N_LAW_STATES, axis_law
from quadsil.control.options import (
    O_ACC_H_MAX,
    O_ANGLE_FILTER,
    O_FEEDFORWARD,
    O_THRUST_MAX,
    O_THRUST_MIN,
    O_TILT_MAX,
)
from quadsil.control.vector_math import vwrap_pi
from quadsil.model.airframe import (
    P_G,
    P_IX,
    P_IY,
    P_IZ,
    P_M,
    P_XI_PHI,
    P_XI_PSI,
    P_XI_THETA,
    P_XI_X,
    P_XI_Y,
    P_XI_Z,
)
from quadsil.model.paper_model import (
    D_PHI,
    D_PSI,
    D_THETA,
    D_X,
    D_Y,
    D_Z,
    S_PHI,
    S_PHID,
    S_PSI,
    S_PSID,
    S_THETA,
    S_THETAD,
    S_X,
    S_XD,
    S_Y,
    S_YD,
    S_Z,
    S_ZD,
    U_FX,
    U_FY,
    U_FZ,
    U_TPHI,
    U_TPSI,
    U_TTHETA,
)
from quadsil.model.reference_layout import (
    R_AX,
    R_AY,
    R_AZ,
    R_VX,
    R_VY,
    R_VZ,
    R_X,
    R_Y,
    R_YAW,
    R_YAWD,
    R_YAWDD,
    R_Z,
)

# Cascade-owned controller-state slots: the attitude-reference filter.
C_PHI_F, C_PHID_F, C_THETA_F, C_THETAD_F = (N_LAW_STATES + k for k in range(4))
_MIN_COS_TILT = math.cos(math.radians(89.0))
_MIN_THRUST_N = 1e-9


@numba.njit(cache=True)
def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True, error_model="numpy", inline="always")
def thrust_of(
    m: float, g: float, xi_z: float, zd: float, v_z: float, cos_phi_cos_theta: float,
    thrust_min: float, thrust_max: float,
) -> float:
    """Fz of eq. (11), clipped to the thrust limits (step 2 of the module docstring)."""
    cos_tilt = max(cos_phi_cos_theta, _MIN_COS_TILT)
    fz = m / cos_tilt * (g + xi_z * zd / m + v_z)
    return min(max(fz, thrust_min), thrust_max)


@numba.njit(cache=True, error_model="numpy", inline="always")
def virtual_inputs_of(
    m: float, fz: float, xi_x: float, xd: float, v_x: float, xi_y: float, yd: float,
    v_y: float, acc_h_max: float,
) -> tuple[float, float]:
    """(Fx, Fy) of eq. (22) with the optional horizontal-acceleration limit (step 3, 4)."""
    fz_div = fz if abs(fz) > _MIN_THRUST_N else math.copysign(_MIN_THRUST_N, fz)
    fx = m / fz_div * (xi_x * xd / m + v_x)
    fy = m / fz_div * (xi_y * yd / m + v_y)
    acc_h = abs(fz) / m * math.sqrt(fx * fx + fy * fy)
    if acc_h > acc_h_max:
        scale = acc_h_max / acc_h
        fx *= scale
        fy *= scale
    return fx, fy


@numba.njit(cache=True, error_model="numpy", inline="always")
def angle_filter_of(wn: float, desired: float, ref: float, rate_ref: float) -> float:
    """Acceleration of the critically damped attitude-reference filter (step 4)."""
    return wn * wn * (desired - ref) - 2.0 * wn * rate_ref


@numba.njit(cache=True, error_model="numpy", inline="always")
def torques_of(
    ix: float, iy: float, iz: float, xi_phi: float, xi_theta: float, xi_psi: float,
    phid: float, thetad: float, psid: float, v_phi: float, v_theta: float, v_psi: float,
) -> tuple[float, float, float]:
    """Torques by feedback linearisation of eq. (11) (step 5)."""
    return (
        ix * (-thetad * psid * (iy - iz) / ix + xi_phi / ix * phid + v_phi),
        iy * (-phid * psid * (iz - ix) / iy + xi_theta / iy * thetad + v_theta),
        iz * (-phid * thetad * (ix - iy) / iz + xi_psi / iz * psid + v_psi),
    )


@numba.njit(cache=True, error_model="numpy")
def cascade_eval(
    kind: int,
    x: np.ndarray,
    r: np.ndarray,
    cs: np.ndarray,
    dhat: np.ndarray,
    gains: np.ndarray,
    p: np.ndarray,
    opts: np.ndarray,
    angles_scratch: np.ndarray,
    u: np.ndarray,
    csdot: np.ndarray,
) -> None:
    """Thrust, torques and virtual inputs (``u``, U_* slots) and the controller-state
    derivative (``csdot``) for state ``x`` and reference ``r``; ``angles_scratch`` receives
    (phi_des, theta_des). The steps are the scalar functions above, which the batched
    offline loop (sim/offline_kernel.py) calls in the same order."""
    ff = opts[O_FEEDFORWARD] > 0.5
    m = p[P_M]
    for k in range(csdot.shape[0]):
        csdot[k] = 0.0

    # 1. outer loops
    vel_ref_z = r[R_VZ] if ff else 0.0
    vel_ref_x = r[R_VX] if ff else 0.0
    vel_ref_y = r[R_VY] if ff else 0.0
    acc_ref_z = r[R_AZ] if ff else 0.0
    acc_ref_x = r[R_AX] if ff else 0.0
    acc_ref_y = r[R_AY] if ff else 0.0
    v_z = axis_law(kind, D_Z, x[S_Z] - r[R_Z], x[S_ZD] - vel_ref_z, acc_ref_z, gains, cs, csdot)
    v_x = axis_law(kind, D_X, x[S_X] - r[R_X], x[S_XD] - vel_ref_x, acc_ref_x, gains, cs, csdot)
    v_y = axis_law(kind, D_Y, x[S_Y] - r[R_Y], x[S_YD] - vel_ref_y, acc_ref_y, gains, cs, csdot)
    v_z -= dhat[D_Z]
    v_x -= dhat[D_X]
    v_y -= dhat[D_Y]

    # 2. thrust, eq. (11); 3. virtual inputs, eq. (22)
    phi, theta, psi = x[S_PHI], x[S_THETA], x[S_PSI]
    fz = thrust_of(m, p[P_G], p[P_XI_Z], x[S_ZD], v_z, math.cos(phi) * math.cos(theta),
                   opts[O_THRUST_MIN], opts[O_THRUST_MAX])
    fx, fy = virtual_inputs_of(m, fz, p[P_XI_X], x[S_XD], v_x, p[P_XI_Y], x[S_YD], v_y,
                               opts[O_ACC_H_MAX])

    # 4. desired roll/pitch (eq. 3 corrected) and their rates
    phi_des, theta_des = roll_pitch_of(fx, fy, math.sin(psi), math.cos(psi),
                                       math.sin(opts[O_TILT_MAX]))
    angles_scratch[0], angles_scratch[1] = phi_des, theta_des
    if ff:
        wn = opts[O_ANGLE_FILTER]
        phi_ref, phid_ref = cs[C_PHI_F], cs[C_PHID_F]
        theta_ref, thetad_ref = cs[C_THETA_F], cs[C_THETAD_F]
        phidd_ref = angle_filter_of(wn, phi_des, phi_ref, phid_ref)
        thetadd_ref = angle_filter_of(wn, theta_des, theta_ref, thetad_ref)
        csdot[C_PHI_F], csdot[C_PHID_F] = phid_ref, phidd_ref
        csdot[C_THETA_F], csdot[C_THETAD_F] = thetad_ref, thetadd_ref
    else:
        phi_ref, phid_ref, phidd_ref = phi_des, 0.0, 0.0
        theta_ref, thetad_ref, thetadd_ref = theta_des, 0.0, 0.0
    yaw_rate_ref = r[R_YAWD] if ff else 0.0
    yaw_acc_ref = r[R_YAWDD] if ff else 0.0

    # 5. attitude loops and torques, eq. (11)
    phid, thetad, psid = x[S_PHID], x[S_THETAD], x[S_PSID]
    v_phi = axis_law(kind, D_PHI, phi - phi_ref, phid - phid_ref, phidd_ref, gains, cs, csdot)
    v_theta = axis_law(
        kind, D_THETA, theta - theta_ref, thetad - thetad_ref, thetadd_ref, gains, cs, csdot
    )
    v_psi = axis_law(
        kind, D_PSI, vwrap_pi(psi - r[R_YAW]), psid - yaw_rate_ref, yaw_acc_ref, gains, cs, csdot
    )
    v_phi -= dhat[D_PHI]
    v_theta -= dhat[D_THETA]
    v_psi -= dhat[D_PSI]
    u[U_FZ] = fz
    u[U_TPHI], u[U_TTHETA], u[U_TPSI] = torques_of(
        p[P_IX], p[P_IY], p[P_IZ], p[P_XI_PHI], p[P_XI_THETA], p[P_XI_PSI], phid, thetad, psid,
        v_phi, v_theta, v_psi,
    )
    u[U_FX] = fx
    u[U_FY] = fy
