"""A small numpy controller for the campaign and comparison tests, importable by worker
processes (the local pool's and a Dask LocalCluster's, which get tests/ on their path).

:class:`PdAccel` is a sampled PD on position with acceleration feed-forward and, when its
``observer`` parameter is on, a per-axis extended-state observer (velocity and a constant
acceleration disturbance on x, y, z) whose estimate it cancels: the convention the
comparison report switches (a Params field named ``observer``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadsil.control.plugin import Command, Controller, Reference, State, VehicleModel


@dataclass(frozen=True)
class PdAccelParams:
    """``kp`` (1/s^2) and ``kd`` (1/s) per axis; ``observer``: estimate and cancel a
    disturbance; ``l1``, ``l2``: the observer's gains."""

    kp: float = 4.0
    kd: float = 3.0
    observer: bool = True
    l1: float = 20.0
    l2: float = 100.0


class PdAccel(Controller):
    """PD on position to a desired acceleration, thrust and attitude from it (module doc)."""

    name = "pdaccel"
    Params = PdAccelParams

    def reset(self, vehicle: VehicleModel) -> None:
        super().reset(vehicle)
        self.v_hat = np.zeros(3)
        self.d_hat = np.zeros(3)
        self.a_last = np.zeros(3)
        self.t_prev: float | None = None

    def update(self, t_s: float, state: State, ref: Reference) -> Command:
        p, g = self.params, self.vehicle.airframe.gravity_m_s2
        if p.observer:
            if self.t_prev is None:
                self.v_hat = state.vel_enu_m_s.copy()
            else:
                dt = t_s - self.t_prev
                err = state.vel_enu_m_s - self.v_hat
                self.v_hat += dt * (self.a_last + self.d_hat + p.l1 * err)
                self.d_hat += dt * p.l2 * err
        self.t_prev = t_s
        a = (ref.acc_enu_m_s2 + p.kp * (ref.pos_enu_m - state.pos_enu_m)
             + p.kd * (ref.vel_enu_m_s - state.vel_enu_m_s) - self.d_hat)
        self.a_last = a
        f = a + np.array([0.0, 0.0, g])
        norm = float(np.linalg.norm(f))
        psi = ref.yaw_rad
        fx = math.cos(psi) * f[0] + math.sin(psi) * f[1]
        fy = -math.sin(psi) * f[0] + math.cos(psi) * f[1]
        phi = math.asin(max(-1.0, min(1.0, -fy / norm)))
        theta = math.atan2(fx, f[2])
        return Command(self.vehicle.airframe.mass_kg * norm, (phi, theta, psi))

    def disturbance_estimate(self) -> np.ndarray | None:
        if not self.params.observer:
            return None
        out = np.zeros(6)  # D_* order: z, phi, theta, psi, x, y
        out[0], out[4], out[5] = self.d_hat[2], self.d_hat[0], self.d_hat[1]
        return out
