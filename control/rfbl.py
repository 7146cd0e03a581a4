"""Robust Feedback Linearization: PD plus super-twisting on each feedback-linearised axis.

For every axis (z, phi, theta, psi, x, y) with e = q - q^d, edot = qdot - qdot^d, eqs.
(12)-(14) and (22)-(23) give

    v = qddot^d - Kp e - Kd edot - k1 |s|^0.5 sign(s) - k2 int sign(s) dt,   s = c e + edot

which cascade.py turns into thrust and torques (eq. 11/22), subtracting the disturbance
estimate once (eq. 28/29). Table 18 gives the gains; ``pdfl`` is the law with k1 = k2 = 0.

Extension, off by default (``a_brake > 0``, control/tuned.py): the position error sets a
velocity command w(e), the speed from which the axis stops at the target braking with
a_brake + k_b |w| (|e| = D(|w|), D(u) = u / k_b - a_brake / k_b^2 ln(1 + k_b u / a_brake),
u^2 / (2 a_brake) for k_b = 0), blended C1 with w = -c e near zero; then s = edot - w(e) and

    v = qddot^d + w'(e) edot - Kp e - Kd s - k1 |s|^0.5 sign(s) - k2 int sign(s) dt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numba
import numpy as np

from quadsil.control.supertwisting import sign, super_twisting
from quadsil.model.paper_model import N_AXES

#: Gains per axis in D_* order (z, phi, theta, psi, x, y); packed as 7 blocks of 6.
G_KP, G_KD, G_K1, G_K2, G_C, G_AB, G_KB = 0, 6, 12, 18, 24, 30, 36
N_GAINS = 42
_GAIN_BLOCKS = ((G_KP, "kp"), (G_KD, "kd"), (G_K1, "k1"), (G_K2, "k2"), (G_C, "c"),
                (G_AB, "a_brake"), (G_KB, "brake_drag"))
_NEWTON_STEPS = 8


def _six(value: float) -> tuple[float, ...]:
    return (value,) * N_AXES


@dataclass(frozen=True)
class RfblGains:
    """Gains of eqs. (13), (14), (22), (23); defaults are Table 18 (axes z, phi, theta, psi,
    x, y)."""

    kp: tuple[float, ...] = _six(3.0)  # K_p*, Table 18
    kd: tuple[float, ...] = _six(6.0)  # K_d*, Table 18
    k1: tuple[float, ...] = (7.0, 4.0, 6.0, 6.0, 6.0, 6.0)  # k_1z, k_1phi, k_1theta, ...
    k2: tuple[float, ...] = (1.0, 1.1, 1.0, 1.0, 0.5, 0.6)  # k_2z, k_2phi, k_2theta, ...
    c: tuple[float, ...] = _six(10.0)  # c_1..c_6 (sliding surfaces, eqs. 14 and 23)
    # Extension (module docstring): braking deceleration (m/s^2 or rad/s^2) of the
    # time-optimal-like position term; 0 = the paper's law on that axis.
    a_brake: tuple[float, ...] = _six(0.0)
    # Extension: drag's share of braking per unit speed (1/s), k_b of the braking curve.
    brake_drag: tuple[float, ...] = _six(0.0)

    def to_array(self) -> np.ndarray:
        g = np.zeros(N_GAINS)
        for offset, name in _GAIN_BLOCKS:
            values = getattr(self, name)
            if len(values) != N_AXES:
                raise ValueError(f"RFBL gain {name} needs {N_AXES} values, got {len(values)}")
            g[offset : offset + N_AXES] = values
        return g

    def as_dict(self) -> dict:
        return {f.name: list(getattr(self, f.name)) for f in fields(self)}


def pdfl_gains(gains: RfblGains | None = None) -> RfblGains:
    """PD feedback linearisation: the RFBL gains without the super-twisting term."""
    return replace(gains or RfblGains(), k1=_six(0.0), k2=_six(0.0))


@numba.njit(cache=True, error_model="numpy")
def _stop_distance(u: float, a: float, kb: float) -> float:
    """D(u): distance covered while braking from speed u at deceleration a + kb u."""
    if kb <= 0.0:
        return 0.5 * u * u / a
    return u / kb - a / (kb * kb) * math.log1p(kb * u / a)


@numba.njit(cache=True, error_model="numpy")
def braking_velocity(e: float, c: float, a: float, kb: float) -> tuple[float, float]:
    """(w, dw/de): the velocity command of the time-optimal-like position term.

    Linear zone w = -c e for |e| <= e_j; beyond, w = -sign(e) U(|e| - delta) with
    D(U) = x (Newton from the sqrt law, which is a lower bound of U since drag only helps
    braking). The junction U* = a / (c - kb) is where U'(x) = (a + kb U) / U equals c,
    e_j = U* / c and delta = e_j - D(U*) make w and dw/de continuous. Needs c > 2 kb.
    """
    u_star = a / (c - kb)
    e_j = u_star / c
    ae = abs(e)
    if ae <= e_j:
        return -c * e, -c
    x = ae - (e_j - _stop_distance(u_star, a, kb))
    u = math.sqrt(2.0 * a * x)
    if kb > 0.0:
        for _ in range(_NEWTON_STEPS):
            u -= (_stop_distance(u, a, kb) - x) * (a + kb * u) / u
    return -sign(e) * u, -(a + kb * u) / u


@numba.njit(cache=True, error_model="numpy", inline="always")
def rfbl_core(
    e: float, edot: float, acc_ref: float, kp: float, kd: float, k1: float, k2: float,
    c: float, integral_of_sign: float,
) -> tuple[float, float]:
    """(v, d/dt int sign(s)) of eq. (13)/(22) for one axis, the paper's law (no braking
    term); scalars only, so loops over vehicles vectorise."""
    s = c * e + edot
    return acc_ref - kp * e - kd * edot + super_twisting(s, k1, k2, integral_of_sign), sign(s)


@numba.njit(cache=True, error_model="numpy", inline="always")
def rfbl_of(
    e: float, edot: float, acc_ref: float, kp: float, kd: float, k1: float, k2: float,
    c: float, a_brake: float, brake_drag: float, integral_of_sign: float,
) -> tuple[float, float]:
    """(v, d/dt int sign(s)) for one axis from scalars, with the time-optimal-like position
    term of the module docstring where ``a_brake > 0``."""
    if a_brake > 0.0:
        w, dw_de = braking_velocity(e, c, a_brake, brake_drag)
        s = edot - w
        return (acc_ref + dw_de * edot - kp * e - kd * s
                + super_twisting(s, k1, k2, integral_of_sign)), sign(s)
    return rfbl_core(e, edot, acc_ref, kp, kd, k1, k2, c, integral_of_sign)


@numba.njit(cache=True, error_model="numpy")
def rfbl_axis_law(
    axis: int, e: float, edot: float, acc_ref: float, gains: np.ndarray,
    cs: np.ndarray, csdot: np.ndarray,
) -> float:
    """v of eq. (13)/(22) for one axis (without the disturbance estimate).

    Controller state: ``cs[axis]`` = int sign(s) dt; its derivative goes to ``csdot[axis]``.
    With ``a_brake > 0`` on the axis, the time-optimal-like position term of the module
    docstring.
    """
    v, csdot[axis] = rfbl_of(
        e, edot, acc_ref, gains[G_KP + axis], gains[G_KD + axis], gains[G_K1 + axis],
        gains[G_K2 + axis], gains[G_C + axis], gains[G_AB + axis], gains[G_KB + axis],
        cs[axis],
    )
    return v
