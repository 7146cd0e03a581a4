"""The tuned RFBL+NHDO configuration for the physical model (``--gains tuned``).

Everything the paper's structure offers, set for the physically coupled model of eq. (1)
(translation through the actual attitude) with the limits of a real vehicle:

* **feed-forward** of the reference's velocity and acceleration (errors against q^d, qdot^d,
  qddot^d in every law);
* **desired angles from the commanded thrust direction**: the exact inversion of
  attitude_setpoint.py (eq. 3 corrected), tilt clipped at 60 deg from vertical (the clip
  keeps the direction of the horizontal request), then a critically damped second-order
  filter (``angle_filter_rad_s``) that gives the attitude loops consistent desired rates
  and accelerations, fed forward;
* **thrust never negative** (thrust_min_n = 0) and at most ``THRUST_MAX_HOVER`` x hover;
* **time-scale separation** (pole placement on the feedback-linearised double integrators,
  every loop with real poles; Kp = w^2, Kd = 2 w for a double pole at -w):

  ==================  ==============================  ===========
  loop                poles                           rad/s
  ==================  ==============================  ===========
  desired-angle filt  double pole at -ANGLE_FILTER    300
  attitude phi/theta  double pole at -OMEGA_ATT       200
  yaw                 double pole at -OMEGA_YAW       30
  x/y/z velocity      -KV_POS (Kd of the axis)        50
  x/y/z position      -C_POS (c of the axis)          15
  NHDO                double pole at -OMEGA_OBSERVER  10
  ==================  ==============================  ===========

  In the linear zone of the position term (control/rfbl.py) each translational axis is
  (p + C_POS)(p + KV_POS) with Kp = 0. The attitude loop is four times faster than the
  velocity loop it serves and 13 times faster than the position loop; from a request to
  the tilt the filter and the loop add about 2/300 + 2/200 = 17 ms, which is what a step
  of D metres pays as about D x 17 ms of IAE. The velocity loop is 3.3 times faster than
  the position loop: each inner loop looks like a unit gain to the loop around it. A high
  position pole keeps the linear zone small (e_j = a_brake / ((c - k_b) c), 7 cm on x/y),
  so the approach is braking-limited, not exponential. The super-twisting terms keep Table
  18's k1, k2 on every axis (they act on s, which the feedback keeps near zero); the NHDO
  (paper-errata.md: poles at -10 rad/s) removes the harmonic disturbance after ~0.4 s.
* **horizontal acceleration limit** (options.py, ``acc_h_max_m_s2`` = g tan 60 deg): the
  horizontal thrust acceleration never exceeds what the lower bound allows, so the x/y
  indices are comparable with quadsil/analysis/lower_bound.py, and the vertical axis keeps the
  thrust the horizontal request does not use (altitude priority when the thrust limit
  binds, e.g. climbing to z^d while moving in x/y at t = 0).
* **time-optimal-like position term** on x, y (and z), the extension documented in
  control/rfbl.py: outside a linear zone the position error sets the velocity from which
  the axis can still stop with the braking deceleration a_brake + k_b |v|. The braking
  budget is a fraction (``BRAKE_MARGIN``) of what the vehicle has: a_max = g tan 60 deg on
  x and y (holding altitude), g on z going up (thrust >= 0: gravity is the only brake), and
  the drag, xi/m, which helps braking. Far from the target the request saturates at the
  tilt limit; the clip keeps its direction, so x and y share the budget in proportion to
  their velocity errors (about sqrt(D_x) : sqrt(D_y) at the start of a move), close to the
  optimum of quadsil/analysis/lower_bound.py.

On smooth references (circle, eight, spiral) the errors stay in the linear zone, so the
law there is PD + super-twisting with the poles above plus feed-forward.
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
OMEGA_OBSERVER = 10.0  # rad/s, NHDO poles (paper-errata.md)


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
