"""The tuned RFBL+NHDO configuration for the physical model of eq. (1) (``--gains tuned``).

Everything the paper's structure offers, set with the limits of a real vehicle:

* feed-forward of the reference's velocity and acceleration in every law;
* desired angles by the exact inversion of attitude_setpoint.py (eq. 3 corrected), tilt
  clipped at 60 deg, then a critically damped filter (``ANGLE_FILTER``) whose rates and
  accelerations are fed forward;
* thrust in [0, ``THRUST_MAX_HOVER`` x hover]; horizontal thrust acceleration at most
  g tan 60 deg (options.py ``acc_h_max_m_s2``), the bound of quadsil/analysis/lower_bound.py;
* time-scale separation by pole placement (Kp = w^2, Kd = 2 w for a double pole at -w):
  ANGLE_FILTER > OMEGA_ATT > KV_POS (velocity) > C_POS (position) > OMEGA_OBSERVER (NHDO),
  yaw at OMEGA_YAW; Table 18's super-twisting k1, k2 on every axis;
* the time-optimal-like position term of control/rfbl.py on x, y, z, braking with the
  fraction ``BRAKE_MARGIN`` of the deceleration the vehicle has.

Why these poles, and what each choice costs, is in docs/paper-reading.md.
"""

from __future__ import annotations

import math

from quadsil.control.nhdo import NhdoGains
from quadsil.control.options import ControlOptions
from quadsil.control.rfbl import RfblGains
from quadsil.model.airframe import PaperParams
from quadsil.model.paper_model import D_PHI, D_PSI, D_THETA, D_X, D_Y, D_Z, ModelReading
from quadsil.model.reference_layout import Mission

TILT_MAX_RAD = math.radians(60.0)
THRUST_MAX_HOVER = 4.0
OMEGA_ATT = 200.0  # rad/s, roll/pitch double pole
OMEGA_YAW = 30.0  # rad/s, yaw double pole
ANGLE_FILTER = 300.0  # rad/s, desired roll/pitch filter
KV_POS = 50.0  # rad/s, velocity pole of x, y, z
C_POS = 15.0  # rad/s, position pole of x, y, z
BRAKE_MARGIN = 0.9  # share of the available braking deceleration the curve asks for
Z_BRAKE_MARGIN = 0.9  # the same on z (going up, gravity is the brake)
ACC_H_MAX_SCALE = 1.0  # horizontal thrust acceleration limit, in g tan(TILT_MAX)
OMEGA_OBSERVER = 10.0  # rad/s, NHDO poles (docs/paper-reading.md)


def tuned_gains(airframe: PaperParams) -> RfblGains:
    """The tuned RFBL gains (module docstring), axes in D_* order."""
    paper = RfblGains()
    kp = [0.0] * 6
    kd = [0.0] * 6
    c = list(paper.c)
    a_brake = [0.0] * 6
    brake_drag = [0.0] * 6
    for axis, w in ((D_PHI, OMEGA_ATT), (D_THETA, OMEGA_ATT), (D_PSI, OMEGA_YAW)):
        kp[axis], kd[axis] = w * w, 2.0 * w
        c[axis] = w
    a_max = airframe.gravity_m_s2 * math.tan(TILT_MAX_RAD)
    drags = {D_Z: airframe.xi_z_n_s_m, D_X: airframe.xi_x_n_s_m, D_Y: airframe.xi_y_n_s_m}
    for axis in (D_Z, D_X, D_Y):
        kd[axis] = KV_POS
        c[axis] = C_POS
        margin = Z_BRAKE_MARGIN if axis == D_Z else BRAKE_MARGIN
        a_brake[axis] = margin * (airframe.gravity_m_s2 if axis == D_Z else a_max)
        brake_drag[axis] = margin * drags[axis] / airframe.mass_kg
    return RfblGains(
        kp=tuple(kp), kd=tuple(kd), k1=paper.k1, k2=paper.k2, c=tuple(c),
        a_brake=tuple(a_brake), brake_drag=tuple(brake_drag),
    )


def tuned_options(airframe: PaperParams) -> ControlOptions:
    return ControlOptions(
        reading=int(ModelReading.PHYSICAL),
        feedforward=True,
        tilt_max_rad=TILT_MAX_RAD,
        thrust_min_n=0.0,
        thrust_max_n=THRUST_MAX_HOVER * airframe.hover_thrust_n,
        angle_filter_rad_s=ANGLE_FILTER,
        acc_h_max_m_s2=ACC_H_MAX_SCALE * airframe.gravity_m_s2 * math.tan(TILT_MAX_RAD),
    )


def tuned_config(
    mission: Mission, airframe: PaperParams
) -> tuple[RfblGains, ControlOptions, NhdoGains]:
    """(gains, options, observer gains) of the tuned configuration; the same for every
    mission (the argument is kept so a mission-specific set can be added)."""
    del mission
    return tuned_gains(airframe), tuned_options(airframe), NhdoGains(
        bandwidth_rad_s=OMEGA_OBSERVER
    )
