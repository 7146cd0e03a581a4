"""The paper's controllers on sampled state: one update per new state sample.

:class:`DiscreteController` runs the compiled kernels the offline loop integrates by RK4
(sim/offline_kernel.py) in discrete time. At sample k (t_k, x_k, r_k):

* the controller and observer states are advanced from t_{k-1} to t_k by forward Euler with
  the derivatives of sample k-1 (eq. 24 for the NHDO, the integrals of eqs. 13/22);
* d_hat_k comes from the observer state (eq. 25), and ``cascade_eval`` gives Fz (eq. 11),
  Fx, Fy (eq. 22), the desired roll/pitch (eq. 3 corrected) and the torques;
* the derivatives for the next interval use the model accelerations a(x_k, u_k) of eqs.
  (6)-(9), (21) (``translational_accel_model``).

``estimated_axes`` limits the observer to the axes a flight uses (z, x, y: an autopilot
flies the attitude, so the torques are never applied); the others keep d_hat = 0. The
interval comes from the sample times: the same samples give the same outputs (no clock).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadsil.control.cascade import C_PHI_F, C_THETA_F, cascade_eval
from quadsil.control.laws import (
    N_CONTROLLER_STATES,
    N_GAINS_MAX,
    N_OBSERVER_STATES,
    ControllerKind,
    ObserverKind,
    observer_derivative,
    observer_estimate,
    observer_slots,
)
from quadsil.control.options import ControlOptions
from quadsil.control.plugin import MAX_STEP_S  # the longest interval one Euler step takes
from quadsil.model.paper_model import (
    D_X,
    D_Y,
    D_Z,
    N_AXES,
    N_INPUT,
    N_STATE,
    U_FZ,
    ModelReading,
    translational_accel_model,
)
from quadsil.model.reference_layout import (
    N_REF,
    R_YAW,
)

#: The D_* axes a flight controller's observer estimates (module doc).
FLIGHT_ESTIMATED_AXES = (D_Z, D_X, D_Y)



@numba.njit(cache=True, error_model="numpy")
def evaluate_law(kind: int, observer: int, reading: int, x12: np.ndarray, ref12: np.ndarray,
                 cs: np.ndarray, ob: np.ndarray, obs_gains: np.ndarray, gains: np.ndarray,
                 p: np.ndarray, opts: np.ndarray, frozen_axes: np.ndarray,
                 frozen_slots: np.ndarray, x: np.ndarray, r: np.ndarray, dhat: np.ndarray,
                 angles: np.ndarray, u: np.ndarray, csdot: np.ndarray, obdot: np.ndarray,
                 acc: np.ndarray) -> None:  # fmt: skip
    """One evaluation of law ``kind`` with its observer at state ``x12``, reference ``ref12``
    (copied into ``x``, ``r``): d_hat from the observer state (eq. 25; zero on the
    ``frozen_axes``), the cascade's inputs and desired roll/pitch (eqs. 11, 22, 3) with the
    controller-state derivatives, the model accelerations (eqs. 6-9, 21) and the observer's
    derivative (eq. 24; zero in the ``frozen_slots``). The kernels sim/offline_kernel.py
    integrates, in one call."""
    x[:] = x12
    r[:] = ref12
    observer_estimate(observer, x, ob, obs_gains, dhat)
    for a in frozen_axes:
        dhat[a] = 0.0
    cascade_eval(kind, x, r, cs, dhat, gains, p, opts, angles, u, csdot)
    translational_accel_model(x, u, p, reading, acc)
    observer_derivative(observer, x, ob, acc, obs_gains, obdot)
    for k in frozen_slots:
        obdot[k] = 0.0


@numba.njit(cache=True, error_model="numpy")
def euler_and_evaluate(h: float, kind: int, observer: int, reading: int, x12: np.ndarray,
                       ref12: np.ndarray, z: np.ndarray, zdot: np.ndarray, n_cs: int,
                       obs_gains: np.ndarray, gains: np.ndarray, p: np.ndarray,
                       opts: np.ndarray, frozen_axes: np.ndarray, frozen_slots: np.ndarray,
                       x: np.ndarray, r: np.ndarray, dhat: np.ndarray, angles: np.ndarray,
                       u: np.ndarray, csdot: np.ndarray, obdot: np.ndarray,
                       acc: np.ndarray) -> None:  # fmt: skip
    """One sample of the law in one call: ``z = [controller state, observer state]`` (the
    first ``n_cs`` its controller's) advanced by forward Euler ``z += h zdot`` when h > 0,
    :func:`evaluate_law` at the new ``z``, and ``zdot = [cs_dot, ob_dot]`` for the next
    interval (the derivatives of eqs. 13/22 and 24)."""
    if h > 0.0:
        for i in range(z.shape[0]):
            z[i] += h * zdot[i]
    evaluate_law(kind, observer, reading, x12, ref12, z[:n_cs], z[n_cs:], obs_gains, gains,
                 p, opts, frozen_axes, frozen_slots, x, r, dhat, angles, u, csdot, obdot, acc)
    zdot[:n_cs] = csdot
    zdot[n_cs:] = obdot


@dataclass
class DiscreteOutput:
    """What one update gives: the flight setpoint and everything worth logging."""

    t: float
    thrust_n: float  # Fz of eq. (11), N (body +z)
    phi_des_rad: float  # desired roll (ENU/FLU ZYX)
    theta_des_rad: float  # desired pitch
    psi_des_rad: float  # desired yaw (the reference's)
    d_hat: np.ndarray  # observer estimate, D_* order (copy)
    u: np.ndarray  # all inputs U_* (Fz, torques, Fx, Fy) (copy)
    controller_state: np.ndarray  # super-twisting integrals, attitude-filter states (copy)
    observer_state: np.ndarray  # (copy)


def _packed(values: np.ndarray, size: int) -> np.ndarray:
    out = np.zeros(size)
    values = np.asarray(values, dtype=float)
    out[: values.shape[0]] = values
    return out


class DiscreteController:
    """A control/ controller (``kind``) with its observer, updated once per state sample.

    ``gains``: the law's gains (dataclass with ``to_array()`` or a packed array);
    ``observer_gains``: packed observer gains (e.g. ``NhdoGains().to_array()``);
    ``params``: packed airframe parameters (``PaperParams.to_array()``, P_* slots);
    ``reading``: which model the observer subtracts (PHYSICAL for a real vehicle, where x and
    y accelerate through the actual attitude);
    ``estimated_axes``: the D_* axes whose disturbance is estimated (None: all six; for flight
    :data:`FLIGHT_ESTIMATED_AXES`, see the module doc).
    """

    def __init__(
        self,
        kind: ControllerKind,
        gains: object,
        options: ControlOptions,
        observer: ObserverKind,
        observer_gains: np.ndarray,
        params: np.ndarray,
        reading: ModelReading = ModelReading.PHYSICAL,
        estimated_axes: tuple[int, ...] | None = None,
    ) -> None:
        self.kind = ControllerKind(kind)
        self.observer = ObserverKind(observer)
        frozen = [a for a in range(N_AXES) if estimated_axes is not None
                  and a not in estimated_axes]  # fmt: skip
        self._frozen_index = np.array(frozen, dtype=np.int64)
        self._frozen_slot_index = np.array(
            [k for a in frozen for k in range(N_OBSERVER_STATES)[observer_slots(self.observer, a)]],
            dtype=np.int64)  # fmt: skip
        self.reading = ModelReading(reading)
        raw = gains.to_array() if hasattr(gains, "to_array") else np.asarray(gains, float)
        self._gains = _packed(raw, N_GAINS_MAX)
        self._opts = ControlOptions(**{**options.__dict__, "reading": int(reading)}).to_array()
        self._obs_gains = _packed(observer_gains, max(len(observer_gains), N_OBSERVER_STATES))
        self._p = np.asarray(params, dtype=float).copy()
        self.cs = np.zeros(N_CONTROLLER_STATES)
        self.ob = np.zeros(N_OBSERVER_STATES)
        self._csdot = np.zeros(N_CONTROLLER_STATES)
        self._obdot = np.zeros(N_OBSERVER_STATES)
        self._u = np.zeros(N_INPUT)
        self._dhat = np.zeros(N_AXES)
        self._acc = np.zeros(N_AXES)
        self._angles = np.zeros(2)
        self._x = np.zeros(N_STATE)
        self._r = np.zeros(N_REF)
        self._t_prev: float | None = None
        self.updates = 0

    def reset(self) -> None:
        """Back to zero controller and observer states (before a new flight)."""
        self.cs[:] = 0.0
        self.ob[:] = 0.0
        self._csdot[:] = 0.0
        self._obdot[:] = 0.0
        self._t_prev = None
        self.updates = 0

    def update(self, t: float, x12: np.ndarray, ref12: np.ndarray) -> DiscreteOutput:
        """One sample: state x12 (S_* slots, ENU, ZYX Euler) and reference ref12 (R_* slots)
        at time t (s); samples must come in increasing t (a repeated or older t is
        evaluated without integrating)."""
        if self._t_prev is not None:
            dt = t - self._t_prev
            if dt > 0.0:
                h = min(dt, MAX_STEP_S)
                self.cs += h * self._csdot
                self.ob += h * self._obdot
        if self._t_prev is None or t > self._t_prev:
            self._t_prev = t
        self.evaluate(x12, ref12, self.cs, self.ob)
        self.updates += 1
        r = self._r
        return DiscreteOutput(
            t=float(t),
            thrust_n=float(self._u[U_FZ]),
            phi_des_rad=float(self._angles[0]),
            theta_des_rad=float(self._angles[1]),
            psi_des_rad=float(r[R_YAW]),
            d_hat=self._dhat.copy(),
            u=self._u.copy(),
            controller_state=self.cs.copy(),
            observer_state=self.ob.copy(),
        )

    def evaluate(self, x12: np.ndarray, ref12: np.ndarray, cs: np.ndarray,
                 ob: np.ndarray) -> None:
        """The law at one instant for controller state ``cs`` and observer state ``ob``:
        leaves d_hat (eq. 25), the inputs U_* (eqs. 11, 22), the desired roll/pitch and the
        derivatives of ``cs`` and ``ob`` (eq. 24) in this object's buffers (``u``,
        ``d_hat``, ``desired_roll_pitch``, ``cs_dot``, ``ob_dot``); one compiled call
        (:func:`evaluate_law`)."""
        evaluate_law(int(self.kind), int(self.observer), int(self.reading), x12, ref12, cs, ob,
                     self._obs_gains, self._gains, self._p, self._opts, self._frozen_index,
                     self._frozen_slot_index, self._x, self._r, self._dhat, self._angles,
                     self._u, self._csdot, self._obdot, self._acc)  # fmt: skip

    def euler_and_evaluate(self, h: float, x12: np.ndarray, ref12: np.ndarray, z: np.ndarray,
                           zdot: np.ndarray) -> None:
        """:func:`euler_and_evaluate` on the state ``z`` (controller state, then observer
        state) with its derivative ``zdot``, both updated in place; the outputs in this
        object's buffers as :meth:`evaluate` leaves them."""
        euler_and_evaluate(h, int(self.kind), int(self.observer), int(self.reading), x12, ref12,
                           z, zdot, N_CONTROLLER_STATES, self._obs_gains, self._gains, self._p,
                           self._opts, self._frozen_index, self._frozen_slot_index, self._x,
                           self._r, self._dhat, self._angles, self._u, self._csdot,
                           self._obdot, self._acc)  # fmt: skip

    @property
    def u(self) -> np.ndarray:
        return self._u

    @property
    def d_hat(self) -> np.ndarray:
        return self._dhat

    @property
    def desired_roll_pitch(self) -> np.ndarray:
        return self._angles

    @property
    def cs_dot(self) -> np.ndarray:
        return self._csdot

    @property
    def ob_dot(self) -> np.ndarray:
        return self._obdot

    @property
    def filtered_angles(self) -> tuple[float, float]:
        """The attitude-reference filter's roll/pitch (used with feed-forward)."""
        return float(self.cs[C_PHI_F]), float(self.cs[C_THETA_F])


def finite_state(x12: np.ndarray) -> bool:
    """True when every state entry is finite (a sample worth feeding to the controller)."""
    return all(math.isfinite(float(v)) for v in x12)
