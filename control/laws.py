"""Which control law and observer run: the kinds, their state sizes, and the dispatch.

Every controller shares one cascade (cascade.py): feedback linearisation of thrust and
torques, the virtual inputs Fx, Fy, the desired roll/pitch; the controllers differ only in
the per-axis law that turns an error into a desired acceleration. Each law owns its slots
in the controller state ``cs[0:N_LAW_STATES]``; the cascade owns the rest.
"""

from __future__ import annotations

import enum

import numba
import numpy as np

from quadsil.control.ftdo import ftdo_derivative, ftdo_estimate
from quadsil.control.ftstc import ftstc_axis_law
from quadsil.control.ismc import ismc_axis_law
from quadsil.control.nhdo import nhdo_derivative, nhdo_estimate
from quadsil.control.rfbl import rfbl_axis_law
from quadsil.control.tsc import tsc_axis_law


class ControllerKind(enum.IntEnum):
    RFBL = 0
    PDFL = 1
    ISMC = 2
    TSC = 3
    FTSTC = 4


class ObserverKind(enum.IntEnum):
    NONE = 0
    NHDO = 1
    FTDO = 2


CONTROLLER_NAMES = tuple(k.name.lower() for k in ControllerKind)
# The kinds as plain ints, frozen by numba as constants in the dispatch below.
_ISMC, _TSC, _FTSTC = int(ControllerKind.ISMC), int(ControllerKind.TSC), int(ControllerKind.FTSTC)
_NHDO, _FTDO = int(ObserverKind.NHDO), int(ObserverKind.FTDO)
#: Controller-state slots the per-axis laws may use (3 per axis).
N_LAW_STATES = 18
#: Total controller-state size (laws + the cascade's attitude-reference filter).
N_CONTROLLER_STATES = 24
#: Observer-state size (3 per axis).
N_OBSERVER_STATES = 18
#: Largest packed gains array of any law.
N_GAINS_MAX = 64
#: Observer-state slots per axis (axis a owns ``ob[n*a : n*a + n]``): nhdo.py's (z, v) pair,
#: ftdo.py's (z0, z1, z2).
OBSERVER_STATES_PER_AXIS = {ObserverKind.NONE: 0, ObserverKind.NHDO: 2, ObserverKind.FTDO: 3}


def observer_slots(kind: ObserverKind, axis: int) -> slice:
    """The observer-state slots of one axis (D_* index) for an observer ``kind``."""
    n = OBSERVER_STATES_PER_AXIS[ObserverKind(kind)]
    return slice(n * axis, n * axis + n)


def controller_from_name(name: str) -> ControllerKind:
    try:
        return ControllerKind[name.strip().upper()]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r} (choose from {', '.join(CONTROLLER_NAMES)})"
        ) from None


@numba.njit(cache=True, error_model="numpy")
def axis_law(
    kind: int, axis: int, e: float, edot: float, acc_ref: float, gains: np.ndarray,
    cs: np.ndarray, csdot: np.ndarray,
) -> float:
    """Desired acceleration of one axis by the law of ``kind`` (before subtracting d_hat)."""
    if kind == _ISMC:  # ismc.py
        return ismc_axis_law(axis, e, edot, acc_ref, gains, cs, csdot)
    if kind == _TSC:  # tsc.py
        return tsc_axis_law(axis, e, edot, acc_ref, gains, cs, csdot)
    if kind == _FTSTC:  # the [20] baseline (ftstc.py)
        return ftstc_axis_law(axis, e, edot, acc_ref, gains, cs, csdot)
    # RFBL and PDFL (the same law with k1 = k2 = 0).
    return rfbl_axis_law(axis, e, edot, acc_ref, gains, cs, csdot)


@numba.njit(cache=True, error_model="numpy")
def observer_estimate(
    kind: int, x: np.ndarray, ob: np.ndarray, gains: np.ndarray, dhat: np.ndarray
) -> None:
    """The disturbance estimate (D_* order) from the observer state; zero without one."""
    if kind == _NHDO:
        nhdo_estimate(x, ob, gains, dhat)
    elif kind == _FTDO:  # the [20] baseline's observer (ftdo.py)
        ftdo_estimate(x, ob, gains, dhat)
    else:
        for k in range(dhat.shape[0]):
            dhat[k] = 0.0


@numba.njit(cache=True, error_model="numpy")
def observer_derivative(
    kind: int, x: np.ndarray, ob: np.ndarray, acc_model: np.ndarray, gains: np.ndarray,
    obdot: np.ndarray,
) -> None:
    """The observer-state derivative given the model accelerations a(x, u)."""
    for k in range(obdot.shape[0]):
        obdot[k] = 0.0
    if kind == _NHDO:
        nhdo_derivative(x, ob, acc_model, gains, obdot)
    elif kind == _FTDO:
        ftdo_derivative(x, ob, acc_model, gains, obdot)
