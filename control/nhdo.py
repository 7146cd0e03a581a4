"""Nonlinear Harmonic Disturbance Observer, eqs. (24)-(27), one per axis.

For an axis with velocity v and dynamics vdot = a(x, u) + d (a = f + g1 u, known), the
disturbance is modelled by a harmonic exosystem of known frequency w and unknown amplitude
and phase: xi' = A xi, d = C xi, A = [[0, w], [-w, 0]], C = [1, 0]. With p(x) = L v
(so l(x) = dp/dx = L on the velocity), eq. (24) becomes

    z' = (A - L C) z + A L v - L (C L v + a),      xi_hat = z + L v,   d_hat = C xi_hat

and the estimation error obeys e' = (A - L C) e (eq. 27). L places both eigenvalues of
A - L C at -lambda: L1 = 2 lambda, L2 = (lambda^2 - w^2) / w (docs/paper-reading.md: about
-10 rad/s for w = 2 rad/s, L = (20, 48)). The paper gives no observer gain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from quadsil.model.paper_model import AXIS_VEL_SLOT, N_AXES

#: Packed observer gains per axis: (w, L1, L2) at [3*axis .. 3*axis + 2].
N_NHDO_GAINS = 3 * N_AXES


@dataclass(frozen=True)
class NhdoGains:
    """Exosystem frequency and the observer's pole (bandwidth); the same on every axis
    unless per-axis tuples are given."""

    frequency_rad_s: float | tuple[float, ...] = 2.0  # the paper's disturbance, sin(2t)
    bandwidth_rad_s: float | tuple[float, ...] = 10.0  # errata: poles at about -10 rad/s

    def _per_axis(self, value: float | tuple[float, ...], name: str) -> tuple[float, ...]:
        values = (value,) * N_AXES if isinstance(value, (int, float)) else tuple(value)
        if len(values) != N_AXES or any(v <= 0 for v in values):
            raise ValueError(f"NHDO {name} needs {N_AXES} positive values, got {value!r}")
        return values

    def to_array(self) -> np.ndarray:
        g = np.zeros(N_NHDO_GAINS)
        freqs = self._per_axis(self.frequency_rad_s, "frequency")
        bands = self._per_axis(self.bandwidth_rad_s, "bandwidth")
        for axis, (w, lam) in enumerate(zip(freqs, bands)):
            g[3 * axis] = w
            g[3 * axis + 1] = 2.0 * lam
            g[3 * axis + 2] = (lam * lam - w * w) / w
        return g


@numba.njit(cache=True, error_model="numpy", inline="always")
def nhdo_axis_derivative(
    w: float, l1: float, l2: float, v: float, z0: float, z1: float, a: float
) -> tuple[float, float]:
    """z' of eq. (24) for one axis from scalars: velocity v, model acceleration a."""
    inner = l1 * v + a  # C L v + a
    return -l1 * z0 + w * z1 + w * l2 * v - l1 * inner, -(w + l2) * z0 - w * l1 * v - l2 * inner


@numba.njit(cache=True, error_model="numpy")
def nhdo_estimate(x: np.ndarray, ob: np.ndarray, gains: np.ndarray, dhat: np.ndarray) -> None:
    """d_hat = C (z + L v) for every axis (observer state: z at ob[2*axis], ob[2*axis+1])."""
    for axis in range(N_AXES):
        v = x[AXIS_VEL_SLOT[axis]]
        dhat[axis] = ob[2 * axis] + gains[3 * axis + 1] * v


@numba.njit(cache=True, error_model="numpy")
def nhdo_derivative(
    x: np.ndarray, ob: np.ndarray, acc_model: np.ndarray, gains: np.ndarray, obdot: np.ndarray
) -> None:
    """z' of eq. (24) for every axis, given the model accelerations a(x, u) (D_* order)."""
    for axis in range(N_AXES):
        obdot[2 * axis], obdot[2 * axis + 1] = nhdo_axis_derivative(
            gains[3 * axis], gains[3 * axis + 1], gains[3 * axis + 2], x[AXIS_VEL_SLOT[axis]],
            ob[2 * axis], ob[2 * axis + 1], acc_model[axis],
        )
