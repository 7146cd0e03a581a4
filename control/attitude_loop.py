"""The attitude loop the paper's model closes for a controller that gives no torques.

A :class:`~quadsil.control.plugin.Command` without torques names a desired attitude only;
on the paper's model (eq. 1), where torques are the inputs, this loop turns it into torques:
feedback linearisation of the rotational rows of eq. (11) (cascade.py ``torques_of``) around
a PD law on each Euler angle, v = -Kp e - Kd edot, with the attitude gains of the paper's
Table 18 (Kp = 3, Kd = 6: the PDFL controller's attitude loop, without feed-forward of the
desired angles' rates). On a real vehicle the autopilot's attitude loop does this instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from quadsil.control.cascade import torques_of
from quadsil.control.vector_math import vwrap_pi
from quadsil.model.airframe import P_IX, P_IY, P_IZ, P_XI_PHI, P_XI_PSI, P_XI_THETA
from quadsil.model.paper_model import S_PHI, S_PHID, S_PSI, S_PSID, S_THETA, S_THETAD


@dataclass(frozen=True)
class AttitudeLoopGains:
    """PD gains per Euler angle (roll, pitch, yaw); defaults are Table 18's."""

    kp: tuple[float, float, float] = (3.0, 3.0, 3.0)
    kd: tuple[float, float, float] = (6.0, 6.0, 6.0)


@numba.njit(cache=True, error_model="numpy")
def attitude_torques_of(
    x12: np.ndarray, phi_d: float, theta_d: float, psi_d: float, p: np.ndarray,
    kp: np.ndarray, kd: np.ndarray,
) -> tuple[float, float, float]:
    """(tau_phi, tau_theta, tau_psi) in N m flying state ``x12`` (S_* slots) to the desired
    roll, pitch, yaw (rad), for the packed airframe ``p`` (P_* slots), gains per angle."""
    e0, e1 = x12[S_PHI] - phi_d, x12[S_THETA] - theta_d
    e2 = vwrap_pi(x12[S_PSI] - psi_d)
    r0, r1, r2 = x12[S_PHID], x12[S_THETAD], x12[S_PSID]
    return torques_of(p[P_IX], p[P_IY], p[P_IZ], p[P_XI_PHI], p[P_XI_THETA], p[P_XI_PSI],
                      r0, r1, r2, -kp[0] * e0 - kd[0] * r0, -kp[1] * e1 - kd[1] * r1,
                      -kp[2] * e2 - kd[2] * r2)  # fmt: skip


def attitude_torques(x12, attitude_rad: tuple[float, float, float], p,
                     gains: AttitudeLoopGains = AttitudeLoopGains()) -> tuple[float, float, float]:
    """:func:`attitude_torques_of` for a desired ``attitude_rad`` and ``gains``."""
    return attitude_torques_of(np.asarray(x12, dtype=float), *map(float, attitude_rad),
                               np.asarray(p, dtype=float), np.array(gains.kp, dtype=float),
                               np.array(gains.kd, dtype=float))  # fmt: skip
