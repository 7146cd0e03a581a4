"""Control allocation for the quad-X, as PX4's control_allocator with the pseudo-inverse and
sequential desaturation (src/modules/control_allocator/ControlAllocation/
ControlAllocationPseudoInverse.cpp, ControlAllocationSequentialDesaturation.cpp).

Effectiveness (CA_ROTORn_PX/PY/KM, CT) for rotor i with thrust axis -z (FRD):
roll = -CT*py, pitch = CT*px, yaw = CT*KM, thrust_z = -CT. The mix matrix is its
pseudo-inverse, normalised like PX4: the roll and pitch columns by a common scale
sqrt(|col|^2 / (n/2)), the yaw column by its largest entry, and thrust so that a collective
thrust of 1 puts every motor at 1. Saturation (MC_AIRMODE 0): roll/pitch have priority over
thrust, which is lowered when a motor would exceed 1; if motors would still go below 0,
roll/pitch authority is reduced (never raising thrust); yaw is then added with whatever
margin is left. Outputs are motor commands 1..4 in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from quadsil.autopilot.flight.jit import JIT
from quadsil.model.quaternion import Vec3


@dataclass(frozen=True)
class RotorGeometry:
    """PX4 CA_ROTOR* parameters (FRD metres); defaults: airframe 10015/10016 iris."""

    px: tuple[float, float, float, float] = (0.1515, -0.1515, 0.1515, -0.1515)
    py: tuple[float, float, float, float] = (0.245, -0.1875, -0.245, 0.1875)
    km: tuple[float, float, float, float] = (0.05, 0.05, -0.05, -0.05)
    ct: float = 6.5


def mix_matrix(geom: RotorGeometry) -> np.ndarray:
    """Normalised 4x4 mix: motors = mix @ (roll, pitch, yaw, thrust_up)."""
    n = len(geom.px)
    eff = np.zeros((4, n))
    for i in range(n):
        eff[0, i] = -geom.ct * geom.py[i]
        eff[1, i] = geom.ct * geom.px[i]
        eff[2, i] = geom.ct * geom.km[i]
        eff[3, i] = -geom.ct  # thrust along body z (FRD), negative = up
    mix = np.linalg.pinv(eff)
    nz_r = int(np.sum(np.abs(mix[:, 0]) > 1e-3))
    nz_p = int(np.sum(np.abs(mix[:, 1]) > 1e-3))
    sr = np.sqrt(np.sum(mix[:, 0] ** 2) / (nz_r / 2.0)) if nz_r else 1.0
    sp = np.sqrt(np.sum(mix[:, 1] ** 2) / (nz_p / 2.0)) if nz_p else 1.0
    s_rp = max(sr, sp)
    s_yaw = float(np.max(mix[:, 2]))
    s_thr = float(np.mean(np.abs(mix[:, 3])))
    out = mix.copy()
    out[:, 0] /= s_rp
    out[:, 1] /= s_rp
    out[:, 2] /= s_yaw
    out[:, 3] /= -s_thr  # express in upward thrust (positive)
    out[np.abs(out) < 1e-3] = 0.0
    return out


def _allocate(m: np.ndarray, r: float, p: float, y: float, thrust: float) -> tuple:
    """Motor commands for normalised torques (FRD) r, p, y and collective thrust with the
    4 x 4 mix ``m`` (module doc); compiled as :func:`allocate` (fastmath off, :mod:`.jit`).
    Returns (motor 1..4, saturated positive roll, pitch, yaw, saturated negative roll, pitch,
    yaw)."""
    thrust = 0.0 if thrust < 0.0 else 1.0 if thrust > 1.0 else thrust
    rp = [m[i, 0] * r + m[i, 1] * p for i in range(4)]
    yw = [m[i, 2] * y for i in range(4)]
    th = [m[i, 3] * thrust for i in range(4)]
    sat_rp = False
    # 1) roll/pitch range above the full motor range: scale them down.
    lo, hi = min(rp), max(rp)
    if hi - lo > 1.0:
        k = 1.0 / (hi - lo)
        rp = [v * k for v in rp]
        sat_rp = True
    u = [th[i] + rp[i] for i in range(4)]
    # 2) too high: lower the thrust.
    hi = max(u)
    if hi > 1.0:
        d = hi - 1.0
        u = [v - d for v in u]
        th = [t - d for t in th]
    # 3) below zero: reduce roll/pitch (airmode off: thrust is not raised).
    lo = min(u)
    if lo < 0.0:
        k = 1.0
        for i in range(4):
            t, v = th[i], rp[i]
            if v < 0.0 and t + v < 0.0:
                k = min(k, max(0.0, t) / -v)
        rp = [v * k for v in rp]
        u = [max(0.0, th[i]) + rp[i] for i in range(4)]
        sat_rp = True
    # 4) yaw with the margin left.
    k = 1.0
    for i in range(4):
        ui, yi = u[i], yw[i]
        if yi > 0.0 and ui + yi > 1.0:
            k = min(k, max(0.0, 1.0 - ui) / yi)
        elif yi < 0.0 and ui + yi < 0.0:
            k = min(k, max(0.0, ui) / -yi)
    sat_y = k < 1.0
    out = [min(1.0, max(0.0, u[i] + k * yw[i])) for i in range(4)]
    return (out[0], out[1], out[2], out[3],
            sat_rp and r > 0, sat_rp and p > 0, sat_y and y > 0,
            sat_rp and r < 0, sat_rp and p < 0, sat_y and y < 0)  # fmt: skip


allocate = numba.njit(**JIT)(_allocate)


class Allocation:
    def __init__(self, geom: RotorGeometry | None = None) -> None:
        self.geom = geom or RotorGeometry()
        self._m = np.ascontiguousarray(mix_matrix(self.geom), dtype=np.float64)
        self.sat_pos = (False, False, False)
        self.sat_neg = (False, False, False)

    def allocate(self, torque: Vec3, thrust: float) -> tuple[float, float, float, float]:
        """Motor commands for normalised torques (FRD) and collective thrust 0..1."""
        m0, m1, m2, m3, sp0, sp1, sp2, sn0, sn1, sn2 = allocate(
            self._m, torque[0], torque[1], torque[2], float(thrust))
        self.sat_pos = (sp0, sp1, sp2)
        self.sat_neg = (sn0, sn1, sn2)
        return (m0, m1, m2, m3)
