"""RFBL+NHDO gains for a real inner loop (``--gains sil``): the position/altitude part of the
paper's controller flying through an autopilot's attitude loop (``quadsil fly``, and offline
``quadsil sim --model flight``).

Through MAVLink only the desired roll/pitch and the thrust leave the node, so the tilt follows
its setpoint with the attitude loop's lag (MC_ROLL_P); Table 18's super-twisting term
k1 |s|^0.5 sign(s) (eqs. 13-14) then limit-cycles. These gains separate the time scales below
the attitude loop and scale the super-twisting term to what the lag allows:

* feed-forward on (the reference's velocity and acceleration in every law);
* x, y: a double pole at -OMEGA_XY (Kp = OMEGA_XY^2, Kd = 2 OMEGA_XY), c = OMEGA_XY;
* z: a double pole at -OMEGA_Z, c = OMEGA_Z (thrust does not pass through the attitude loop);
* super-twisting k1 = K1_XY (x, y), K1_Z (z), k2 = k1 / 10; NHDO poles at -OMEGA_OBSERVER;
* attitude axes: Table 18's (the autopilot flies the attitude; the torques stay inside).

The derivation (describing function, pole choices) is in docs/paper-reading.md.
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
OMEGA_OBSERVER = 10.0  # rad/s, NHDO poles (docs/paper-reading.md)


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
