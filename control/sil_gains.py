"""RFBL+NHDO gains for a real inner loop (``--gains sil``): the position/altitude part of the
paper's controller flying through an autopilot's attitude loop (SIL, ``quadsil fly``; offline
on the flight model, ``quadsil sim --model flight``).

Why Table 18 does not fly there. In the paper the RFBL also closes the attitude loop, at
whatever bandwidth its torques give. Through MAVLink only the desired roll/pitch and the thrust
leave the node; PX4's (and the embedded autopilot's) attitude P (MC_ROLL_P = 6.5 1/s) and rate
PID make the tilt follow its setpoint like a lag of about 1/6.5 = 0.15 s, and the state arrives
at 125 Hz through an estimator. Table 18's x/y loop (Kp = 3, Kd = 6: poles at -0.55 and
-5.5 rad/s, the fast one at the attitude loop's own bandwidth; sliding surface c = 10 rad/s
above it) with the super-twisting term k1 |s|^0.5 sign(s) (k1 = 6, k2 = 0.5-0.6) cannot be
stabilised by a lagging tilt: the square-root term has unbounded gain near s = 0, so any lag
gives a limit cycle, whose amplitude the describing function of k1 |s|^0.5 sign(s)
(N(A) = 1.11 k1 / sqrt(A) for a sine of amplitude A in s) puts where N(A) equals the gain
margin K_m of the linear loop at its phase crossover: A = (1.11 k1 / K_m)^2. With k1 = 6 and
the lag above this is the +-1.5 m, ~4 rad/s cycle measured in SIL and reproduced offline on
the flight model (tests/test_flight_runner.py), i.e. a property of controller + inner loop,
not of the link.

The design (time-scale separation below the attitude loop, then the super-twisting term scaled
to what the lag allows):

* **feed-forward on** (the reference's velocity and acceleration in every law): on the smooth
  missions the feedback only corrects the residual, so the loops can be slow;
* **x, y**: a double pole at -OMEGA_XY = -1.5 rad/s (Kp = OMEGA_XY^2, Kd = 2 OMEGA_XY), four
  times below the attitude loop's ~6.5 rad/s, so the tilt lag costs about 10 deg of phase at
  the position loop's crossover; sliding surface c = OMEGA_XY (s = c e + edot has the loop's
  own time constant);
* **z**: thrust acts through the rotors' spin-up (iris: 12-25 ms) and the 125 Hz sample, not
  through the attitude loop, so z may be twice as fast: a double pole at -OMEGA_Z = -3 rad/s,
  c = OMEGA_Z;
* **super-twisting** k1 = K1_XY = 0.5 (x, y), K1_Z = 1 (z), k2 = k1 / 10: twelve times (x/y)
  and seven times (z) smaller than Table 18, so the limit-cycle amplitude of the describing
  function above shrinks by 12^2 and 7^2 (to millimetres: below the estimator's noise), while
  the term still removes the slowly varying residual the NHDO leaves (k2 integrates sign(s));
* **NHDO**: the errata's poles at -10 rad/s (the paper's sin 2t is what it is built for);
* **limits**: the node and the flight runner clip the tilt at 45 deg (MPC_TILTMAX_AIR) and the
  thrust to what the rotors give (control/flight_setpoint.py ``flight_options``): offline on
  the iris flight model the largest tilt over the five missions is 36 deg (the step and square
  corners), the smooth missions stay below 15 deg, and the thrust never saturates except in the
  first climb.

The attitude-axis gains (phi, theta, psi) are Table 18's: through an autopilot the torques stay
inside the node (the autopilot's own loops fly the attitude).

Measured (offline flight model vs SIL ``quadsil fly --gains sil --speed 2``, iris): with ideal
state (``--estimator truth``) SIL/offline is 1.00-1.39 on every axis of the five missions; with
the EKF, 1.0-1.2 wherever the offline error is well above the estimator's floor (about 1-2 cm
on x/y and 5-7 mm on z, mean |e|), up to 2-5 on the axes where the offline error is below it
(y on circle/eight/spiral, z on the spiral). Circle x IAE: 16.7 (Table 18) -> 1.26 offline,
15.9 -> 1.52 SIL. Since then (estimator work; ``quadsil bench estimator``), with seed 0:
every axis <= 1.18 except the spiral's y 1.96 and z 3.85, which do not move with these gains
(OMEGA_XY 1.5 -> 3.0: spiral y 1.96 -> 1.93). Over seeds 0-4 the axes whose offline error is
near or below the sensors' floor (circle and eight y, spiral y and z) spread further
(circle y 1.18-1.92); bench/README.md, "SIL/offline over seeds".
"""

from __future__ import annotations

from quadsil.control.laws import ControllerKind
from quadsil.control.nhdo import NhdoGains
from quadsil.control.options import ControlOptions
from quadsil.control.rfbl import RfblGains
from quadsil.model.paper_model import D_X, D_Y, D_Z

OMEGA_XY = 1.5  # rad/s, x/y double pole (attitude loop ~6.5 rad/s)
OMEGA_Z = 3.0  # rad/s, z double pole
K1_XY = 0.5  # super-twisting k1 on x, y (Table 18: 6)
K1_Z = 1.0  # super-twisting k1 on z (Table 18: 7)
K2_RATIO = 0.1  # k2 = K2_RATIO * k1
OMEGA_OBSERVER = 10.0  # rad/s, NHDO poles (paper-errata.md)


def sil_gains() -> RfblGains:
    """The SIL RFBL gains (module docstring), axes in D_* order."""
    paper = RfblGains()
    kp, kd, k1, k2, c = (list(v) for v in (paper.kp, paper.kd, paper.k1, paper.k2, paper.c))
    for axis, w, k in ((D_X, OMEGA_XY, K1_XY), (D_Y, OMEGA_XY, K1_XY), (D_Z, OMEGA_Z, K1_Z)):
        kp[axis], kd[axis], c[axis] = w * w, 2.0 * w, w
        k1[axis], k2[axis] = k, K2_RATIO * k
    return RfblGains(kp=tuple(kp), kd=tuple(kd), k1=tuple(k1), k2=tuple(k2), c=tuple(c))


def sil_options() -> ControlOptions:
    """Feed-forward on; the flight limits (tilt, thrust) are added by ``flight_options``."""
    return ControlOptions(feedforward=True)


def sil_config() -> tuple[RfblGains, ControlOptions, NhdoGains]:
    """(gains, options, observer gains) of the SIL configuration."""
    return sil_gains(), sil_options(), NhdoGains(bandwidth_rad_s=OMEGA_OBSERVER)


def auto_gains_name(controller: ControllerKind) -> str:
    """The gains a flight behind a real attitude loop uses when none are chosen (``quadsil
    fly --gains auto``, an offboard node given no gains): "sil" for RFBL, whose Table 18
    gains limit-cycle there (module doc), "paper" for the other controllers."""
    return "sil" if ControllerKind(controller) == ControllerKind.RFBL else "paper"
